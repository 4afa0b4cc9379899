"""What ``lpm predict`` writes: predictions.csv, predictions.json and the figure."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from lpm.analysis.predict import PredictionResult
from lpm.analysis.sensitivity import LEVEL
from lpm.io.atomic import atomic_write_json, atomic_write_text
from lpm.reports.plots import save_figure
from lpm.signal.metrics import METRIC_LABELS, METRIC_NAMES, PulseMetrics

PLOTTED = tuple(name for name in METRIC_NAMES if name != "impact_speed_kmh")


def predictions_frame(result: PredictionResult) -> pd.DataFrame:
    """One row per speed: every metric, ``<metric>_low`` and ``<metric>_high``."""
    return pd.DataFrame([p.row() for p in result.predictions])


def predictions_figure(
    result: PredictionResult, measured: Sequence[PulseMetrics] = ()
) -> plt.Figure:
    """Each metric at each requested speed with its band, and the measured tests.

    The band is drawn as an error bar at each speed (nothing is drawn between speeds: the
    model was not evaluated there), cut at 0 where it reaches below (every metric is
    non-negative). ``measured`` holds the metrics of ``result.tests`` in their order; the
    speeds beyond the model's scaling are shaded. The title says what the band is: an envelope
    of the model's uncertainties, and with fewer than three test speeds conditional on the
    identified speed scaling.
    """
    speeds = np.array([p.impact_speed_kmh for p in result.predictions])
    test_speeds = [speed for _, speed in result.tests]
    fig, axes = plt.subplots(2, 4, figsize=(15, 7.5), sharex=True)
    low, _, high = result.model.scaling_speeds_kmh
    for ax, name in zip(axes.flat, PLOTTED, strict=True):
        value = np.array([getattr(p.metrics, name) for p in result.predictions])
        lower = np.array([p.low(name) for p in result.predictions])
        upper = np.array([p.high(name) for p in result.predictions])
        shown = np.isfinite(value)
        ax.errorbar(
            speeds[shown],
            value[shown],
            yerr=[value[shown] - np.maximum(lower[shown], 0.0), upper[shown] - value[shown]],
            fmt="o",
            ms=5,
            capsize=4,
            label="prediction and its band",
        )
        for metrics, speed in zip(measured, test_speeds, strict=True):
            ax.plot(speed, getattr(metrics, name), "kx", ms=8, mew=1.5, label="measured test")
        for speed in test_speeds:
            ax.axvline(speed, color="k", lw=0.8, ls=":")
        ax.set_title(METRIC_LABELS[name], fontsize=10)
        ax.grid(alpha=0.3)
        if np.any(lower[shown] < 0):
            ax.text(0.02, 0.96, "band cut at 0", transform=ax.transAxes, fontsize=8, va="top")
    span = (min(speeds.min(), low, *test_speeds) - 2, max(speeds.max(), high, *test_speeds) + 2)
    for ax in axes.flat:
        ax.axvspan(span[0], low, color="0.85", zorder=0)
        ax.axvspan(high, span[1], color="0.85", zorder=0)
        ax.set_xlim(*span)
    for ax in axes[-1]:
        ax.set_xlabel("impact speed [km/h]")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    axes[0, 0].legend(unique.values(), unique.keys(), fontsize=8)
    n_speeds = len(set(test_speeds))
    conditional = (
        f"; with {n_speeds} test speed{'s' if n_speeds != 1 else ''}, conditional on the "
        "identified speed scaling"
        if n_speeds < 3
        else ""
    )
    fig.suptitle(
        f"{result.model.name}: predicted metrics against impact speed\n"
        "band: an envelope of the model's uncertainties (parameters, step, Cest, scaling, "
        f"misfit), not a calibrated 95 % interval{conditional}\n"
        "dotted: test speeds; grey: beyond the speeds the scaling was identified at",
        fontsize=10,
    )
    fig.tight_layout()
    return fig


def write_outputs(
    result: PredictionResult, out: Path, measured: Sequence[PulseMetrics] = ()
) -> dict[str, Any]:
    """Write predictions.csv, predictions.json and predictions.png into ``out`` (``measured``:
    the metrics of ``result.tests``, drawn in the figure)."""
    out = Path(out)
    frame = predictions_frame(result)
    atomic_write_text(out / "predictions.csv", frame.to_csv(index=False))
    document = {
        "model": result.model.name,
        "level": LEVEL,
        "z": result.predictions[0].quantile if result.predictions else None,
        "tests": [{"test": name, "impact_speed_kmh": speed} for name, speed in result.tests],
        "predictions": [
            {
                "impact_speed_kmh": p.impact_speed_kmh,
                "metrics": p.metrics.to_dict(),
                "std": p.std,
                "step_error": p.step_error,
                "cest_error": {name: list(pair) for name, pair in p.cest_error.items()},
                "extrapolation_error": {
                    name: list(pair) for name, pair in p.extrapolation_error.items()
                },
                "misfit": p.misfit,
                "warning": p.warning,
            }
            for p in result.predictions
        ],
        "notes": result.notes,
    }
    atomic_write_json(out / "predictions.json", document)
    save_figure(predictions_figure(result, measured), out / "predictions.png")
    return document
