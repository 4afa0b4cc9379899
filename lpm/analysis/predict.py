"""Predictions of every pulse metric at any impact speed, with 95 % bands.

The prediction is the exact simulation of the model (effects included), its metrics those of
:func:`lpm.signal.metrics.pulse_metrics`. The band is the delta method: the covariance of the
parameters from :func:`lpm.analysis.sensitivity.analyse` (the sandwich estimate for integrated
acceleration noise, its level from the displacement residuals) carried through each metric's
gradient, times Student's t quantile for the level's degrees of freedom. The gradient of a
metric is the derivative of that metric's function of the pulse along the exact sensitivities of
the trajectory (CasADi, smooth form on the exact crash's grid): the pulse is moved by a small
multiple of d(x, v, a)/d parameter, both ways, and the metric's central difference taken. The
metric functions are piecewise linear in the samples, so for a small move this is the derivative
of the metric at the sample where its extremum or crossing lies. Parameters without a standard
error (fixed, on a bound, or not identifiable) are held at their values: the band does not
include their uncertainty, and the notes say which they are.

The band also holds the scheme's discretisation error, estimated by the model itself: each
metric is simulated again at half the model's step, and Richardson's estimate of the continuous
crash's metric, m(dt) + (m(dt/2) - m(dt)) 2^p / (2^p - 1) for a scheme of order p, extends the
band on its side (the band spans the prediction at the step and that estimate, each widened by
the delta method's half width). The fit absorbs the step's error where the objective sees it
(the displacement, so the crush) but not in every metric: the time of maximum crush is read off
the velocity, which forward Euler's step lags by about a step.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from lpm.analysis.sensitivity import (
    SensitivityResult,
    Trajectories,
    analyse,
    band_quantile,
)
from lpm.model.dynamics import SCHEME_ORDER
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel
from lpm.signal.metrics import (
    FREE_FLIGHT_M,
    METRIC_NAMES,
    RESTRAINT_M,
    PulseMetrics,
    pulse_metrics,
)
from lpm.signal.pulse import Pulse

WIDE_PEAK_SHARE = 0.25  # a peak band whose half width exceeds this share of the peak gets a note
RELATIVE_MOVE = 1e-6  # the pulse moves by this fraction of its largest crush, speed, deceleration


@dataclass(frozen=True)
class Prediction:
    """The metrics of one crash and their 95 % band.

    Attributes
    ----------
    impact_speed_kmh : float
        The impact speed [km/h].
    metrics : PulseMetrics
        Of the exact simulation.
    std : dict of str to float
        Delta-method standard deviation of each metric.
    gradients : dict of str to numpy.ndarray
        Each metric's derivative with respect to every parameter of the model.
    pulse : Pulse
        The exact simulation.
    warning : str or None
        The model's extrapolation warning at this speed.
    quantile : float
        The delta method's part of the band is the metric plus or minus ``quantile`` times its
        standard deviation.
    step_error : dict of str to float
        Each metric's discretisation error at the model's step, (continuous crash - at the
        step), Richardson's estimate from the step and its half (0 where a metric is undefined
        at either); the band extends by it on its side.
    """

    impact_speed_kmh: float
    metrics: PulseMetrics
    std: dict[str, float]
    gradients: dict[str, np.ndarray]
    pulse: Pulse
    warning: str | None
    quantile: float
    step_error: dict[str, float]

    def low(self, name: str) -> float:
        """Lower end of the 95 % band of a metric."""
        return (
            getattr(self.metrics, name)
            + min(self.step_error[name], 0.0)
            - self.quantile * self.std[name]
        )

    def high(self, name: str) -> float:
        """Upper end of the 95 % band of a metric."""
        return (
            getattr(self.metrics, name)
            + max(self.step_error[name], 0.0)
            + self.quantile * self.std[name]
        )

    def row(self) -> dict[str, float]:
        """One row of predictions.csv: every metric, ``<metric>_low``, ``<metric>_high``."""
        row = {}
        for name in METRIC_NAMES:
            row[name] = getattr(self.metrics, name)
            row[f"{name}_low"] = self.low(name)
            row[f"{name}_high"] = self.high(name)
        return row


@dataclass
class PredictionResult:
    """What :func:`predict` found."""

    model: VehicleModel
    tests: list[tuple[str, float]]
    predictions: list[Prediction]
    sensitivity: SensitivityResult
    notes: list[str] = field(default_factory=list)


def metric_gradients(
    exact: Pulse,
    t: Trajectories,
    n_parameters: int,
    free_flight_m: float = FREE_FLIGHT_M,
    restraint_m: float = RESTRAINT_M,
) -> dict[str, np.ndarray]:
    """Each metric's gradient with respect to the first ``n_parameters`` columns of the
    trajectory sensitivities ``t`` (computed on the grid of ``exact``)."""
    n = exact.time_s.size
    scales = (
        max(float(np.max(np.abs(exact.displacement_m))), 1e-3),
        max(float(np.max(np.abs(exact.velocity_mps))), 1e-3),
        max(float(np.max(np.abs(exact.acceleration_mps2))), 1e-3),
    )
    gradients = {name: np.zeros(n_parameters) for name in METRIC_NAMES}
    for k in range(n_parameters):
        columns = (t.dx[:n, k], t.dv[:n, k], t.da[:n, k])
        size = max(np.max(np.abs(c)) / s for c, s in zip(columns, scales, strict=True))
        if size == 0:
            continue
        h = RELATIVE_MOVE / size

        def moved(sign: float, columns=columns, h=h) -> dict[str, float]:
            dx, dv, da = columns
            pulse = Pulse(
                exact.time_s,
                exact.acceleration_mps2 + sign * h * da,
                exact.velocity_mps + sign * h * dv,
                exact.displacement_m + sign * h * dx,
            )
            return pulse_metrics(pulse, free_flight_m, restraint_m).to_dict()

        up, down = moved(1.0), moved(-1.0)
        for name in METRIC_NAMES:
            if up[name] is not None and down[name] is not None:
                gradients[name][k] = (up[name] - down[name]) / (2 * h)
    return gradients


def step_errors(
    model: VehicleModel,
    impact_speed_kmh: float,
    at_step: PulseMetrics,
    free_flight_m: float = FREE_FLIGHT_M,
    restraint_m: float = RESTRAINT_M,
) -> dict[str, float]:
    """Richardson's estimate of each metric's discretisation error (continuous crash minus
    ``at_step``, the metrics at the model's step): the crash simulated again at half the step,
    (m(dt/2) - m(dt)) 2^p / (2^p - 1) for the model's scheme of order p; 0 for a metric that
    is undefined at either step."""
    half = pulse_metrics(
        simulate(replace(model, dt_s=model.dt_s / 2), impact_speed_kmh), free_flight_m, restraint_m
    )
    gain = 2.0 ** SCHEME_ORDER[model.integrator]
    errors = {}
    for name in METRIC_NAMES:
        change = getattr(half, name) - getattr(at_step, name)
        errors[name] = float(change * gain / (gain - 1)) if np.isfinite(change) else 0.0
    return errors


def predict(
    model: VehicleModel,
    speeds_kmh: Sequence[float],
    measured: Sequence[tuple[str, float, np.ndarray]] = (),
    free_flight_m: float = FREE_FLIGHT_M,
    restraint_m: float = RESTRAINT_M,
    noise: str = "integrated",
    covariance: np.ndarray | None = None,
    known: Sequence[str] = (),
    level_dof: float = np.inf,
) -> PredictionResult:
    """Predict every metric at each speed, with its 95 % band.

    Parameters
    ----------
    model : VehicleModel
        The identified model (its effects, step and scheme are used).
    speeds_kmh : sequence of float
        Impact speeds [km/h] to predict at.
    measured : sequence of (name, impact speed [km/h], displacement on the model grid)
        The measurements the covariance is estimated from (usually the model's own tests).
        Without them the band has zero width, which the notes say.
    free_flight_m, restraint_m : float
        The OLC's two distances [m].
    noise : {"integrated", "ar1", "white"}
        The covariance estimate (:func:`lpm.analysis.sensitivity.analyse`).
    covariance : numpy.ndarray, optional
        A covariance of every parameter to use instead of estimating one from ``measured``:
        for a design variant, the covariance of the model it was made from (NaN entries are
        taken as 0).
    known : sequence of str
        Parameters whose values are chosen, not estimated (a design's varied parameters):
        their uncertainty is removed from the covariance.
    level_dof : float
        With ``covariance``: the degrees of freedom of its noise level
        (:attr:`lpm.analysis.sensitivity.Statistics.level_dof` of the model it came from);
        the band's quantile is Student's t with them. Estimated from ``measured``, they are
        the estimate's.
    """
    sensitivity = analyse(
        model, () if covariance is not None else measured, speeds_kmh, noise=noise
    )
    names = model.parameter_names
    n_all = len(names)
    stats = sensitivity.statistics
    notes = []
    if covariance is not None:
        covariance = np.nan_to_num(np.asarray(covariance, dtype=float))
        if covariance.shape != (n_all, n_all):
            raise ValueError(f"covariance must be {n_all} x {n_all}, one row per parameter")
        notes.append("the covariance was given (not estimated from the tests)")
    elif stats is None:
        covariance = np.zeros((n_all, n_all))
        notes.append("no measurements: the bands have zero width (no parameter uncertainty)")
    else:
        covariance = np.nan_to_num(stats.covariance)
        level_dof = stats.level_dof
        names, free = model.parameter_names, model.free
        held = [n for n, e, f in zip(names, stats.estimable, free, strict=True) if f and not e]
        if held:
            notes.append("held at their values in the band (no standard error): " + ", ".join(held))
    if known:
        index = [names.index(name) for name in known]
        covariance = covariance.copy()
        covariance[index, :] = 0.0
        covariance[:, index] = 0.0
        notes.append("chosen, without uncertainty: " + ", ".join(known))
    quantile = band_quantile(level_dof)
    predictions = []
    for given, analysis in zip(speeds_kmh, sensitivity.speeds, strict=True):
        speed = float(given)
        exact = simulate(model, speed)
        gradients = metric_gradients(
            exact, analysis.trajectories, n_all, free_flight_m, restraint_m
        )
        std = {name: float(np.sqrt(max(g @ covariance @ g, 0.0))) for name, g in gradients.items()}
        metrics = pulse_metrics(exact, free_flight_m, restraint_m)
        predictions.append(
            Prediction(
                speed,
                # the speed as given, not v0 * 3.6 / 3.6 (which may differ in the last digit)
                replace(metrics, impact_speed_kmh=speed),
                std,
                gradients,
                exact,
                model.extrapolation_warning(speed),
                quantile,
                step_errors(model, speed, metrics, free_flight_m, restraint_m),
            )
        )
    notes.extend(
        note
        for p in predictions
        if (note := wide_peak_note(p, covariance, model.parameter_names, model.values)) is not None
    )
    notes.extend(below_zero_notes(predictions))
    return PredictionResult(
        model, [(name, speed) for name, speed, _ in measured], predictions, sensitivity, notes
    )


def below_zero_notes(predictions: Sequence[Prediction]) -> list[str]:
    """A note for every band that reaches below zero: every metric is non-negative, so there
    the linear propagation of the covariance does not hold and the band says only that the
    metric is not determined."""
    notes = []
    for name in METRIC_NAMES:
        speeds = [p for p in predictions if name in p.std and p.low(name) < 0]
        if speeds:
            notes.append(
                f"the 95 % band of {name} reaches below zero at "
                + ", ".join(f"{p.impact_speed_kmh:g} km/h (low {p.low(name):.3g})" for p in speeds)
                + ": the linear propagation does not hold there; the metric is not determined"
            )
    return notes


def wide_peak_note(
    prediction: Prediction, covariance: np.ndarray, names: Sequence[str], values: np.ndarray
) -> str | None:
    """Why the peak deceleration's band is wide, when its half width exceeds
    ``WIDE_PEAK_SHARE`` of the peak: where the peak lies, and the parameter whose value, were
    it known, would narrow the band most (the variance given it, g^T C g - (C g)_k^2 / C_kk)."""
    name = "peak_deceleration_g"
    peak = getattr(prediction.metrics, name)
    half = prediction.high(name) - peak
    if not half > WIDE_PEAK_SHARE * abs(peak):
        return None
    g = prediction.gradients[name]
    spread = covariance @ g
    diagonal = np.diag(covariance)
    known_gain = np.where(diagonal > 0, spread**2 / np.where(diagonal > 0, diagonal, 1.0), 0.0)
    top = int(np.argmax(known_gain))
    rest = max(float(g @ spread) - known_gain[top], 0.0)
    narrowed = prediction.quantile * np.sqrt(rest) + max(prediction.step_error[name], 0.0)
    i = prediction.pulse.peak_index
    where = (
        "at the impact instant (the damper's force at zero crush)"
        if i == 0
        else f"at {1e3 * prediction.pulse.time_s[i]:.1f} ms"
    )
    return (
        f"peak deceleration at {prediction.impact_speed_kmh:g} km/h: band +-"
        f"{100 * half / peak:.0f} % of the peak, which lies {where}; with {names[top]} known "
        f"(standard error {100 * np.sqrt(diagonal[top]) / abs(values[top]):.0f} % of its value)"
        f" it would be +-{100 * narrowed / peak:.0f} %"
    )
