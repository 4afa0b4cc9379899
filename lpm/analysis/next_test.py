"""The next barrier test to run when the data cannot tell candidate models apart: the impact
speed at which their predicted crashes differ most relative to their 95 % bands, among the
speeds every candidate may be used at without extrapolating its speed scaling."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from lpm.analysis.predict import predict
from lpm.model.vehicle import VehicleModel
from lpm.signal.metrics import PulseMetrics

# The metrics compared: what a barrier test measures directly (crush, rebound, pulse).
METRICS = ("max_crush_m", "rebound_speed_kmh", "peak_deceleration_g", "time_of_max_crush_s")
BAND_QUANTILE = 1.959963984540054  # a 95 % band's half width in standard deviations
GRID_STEP_KMH = 2.0  # the speeds tried, this far apart


def candidate_speeds(models: Sequence[VehicleModel], step_kmh: float = GRID_STEP_KMH) -> np.ndarray:
    """Speeds [km/h] from the lowest to the highest speed every model's scaling passes through
    (:meth:`lpm.model.vehicle.VehicleModel.extrapolation_warning` is None for each), every
    ``step_kmh``; the one identified speed for single-speed models."""
    low = max(min(model.scaling_speeds_kmh) for model in models)
    high = min(max(model.scaling_speeds_kmh) for model in models)
    speeds = np.arange(low, high + 1e-9, step_kmh) if high > low else np.array([low])
    return np.array([s for s in speeds if all(m.extrapolation_warning(s) is None for m in models)])


def next_test(
    models: Mapping[str, VehicleModel],
    measured: Sequence[tuple[str, float, np.ndarray]],
    measured_metrics: Sequence[PulseMetrics] = (),
    speeds_kmh: Sequence[float] | None = None,
) -> dict | None:
    """The impact speed of one more barrier test that best separates two or more models.

    For each speed and metric of :data:`METRICS`, the largest difference between two models'
    predictions over the root sum of squares of their standard deviations (each band's half
    width over :data:`BAND_QUANTILE`, bands from :func:`lpm.analysis.predict.predict` on the
    ``measured`` tests): the expected separation in standard deviations (a metric without a
    band at a speed is not compared there). Returned: the speed and metric where it is
    largest, with both predictions and that separation; None with fewer than two models or no
    speed and metric to compare.
    """
    if len(models) < 2:
        return None
    speeds = np.asarray(
        candidate_speeds(list(models.values())) if speeds_kmh is None else speeds_kmh, float
    )
    if speeds.size == 0:
        return None
    predicted = {
        name: predict(model, list(speeds), measured, measured_metrics=measured_metrics).predictions
        for name, model in models.items()
    }
    names = list(models)
    best = None
    for i, first in enumerate(names):
        for second in names[i + 1 :]:
            for k, speed in enumerate(speeds):
                a, b = predicted[first][k], predicted[second][k]
                for metric in METRICS:
                    value_a = getattr(a.metrics, metric)
                    value_b = getattr(b.metrics, metric)
                    sd = np.hypot(*(_half_width(p, metric) for p in (a, b))) / BAND_QUANTILE
                    difference = abs(value_a - value_b)
                    if not (np.isfinite(difference) and sd > 0):
                        continue  # without a band a difference has no scale
                    separation = difference / sd
                    if best is None or separation > best["separation_sd"]:
                        best = {
                            "impact_speed_kmh": float(speed),
                            "metric": metric,
                            "models": [first, second],
                            "predicted": [float(value_a), float(value_b)],
                            "expected_difference": float(difference),
                            "separation_sd": float(separation),
                        }
    return best


def _half_width(prediction, metric: str) -> float:
    """Half the width of a prediction's 95 % band of a metric (0 where not finite)."""
    width = (prediction.high(metric) - prediction.low(metric)) / 2
    return float(width) if np.isfinite(width) else 0.0
