"""What ``lpm predict`` writes: predictions.csv, predictions.json and the figure."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from lpm.analysis.predict import PredictionResult
from lpm.analysis.sensitivity import LEVEL
from lpm.io.atomic import atomic_write_json, atomic_write_text
from lpm.reports.plots import save_figure
from lpm.signal.metrics import METRIC_LABELS, METRIC_NAMES

PLOTTED = tuple(name for name in METRIC_NAMES if name != "impact_speed_kmh")


def predictions_frame(result: PredictionResult) -> pd.DataFrame:
    """One row per speed: every metric, ``<metric>_low`` and ``<metric>_high``."""
    return pd.DataFrame([p.row() for p in result.predictions])


def plot_predictions(result: PredictionResult, path: Path) -> None:
    """Each metric against impact speed with its 95 % band; the speeds of the tests the band
    was estimated from marked, and the speeds outside the model's scaling shaded."""
    speeds = np.array([p.impact_speed_kmh for p in result.predictions])
    order = np.argsort(speeds)
    fig, axes = plt.subplots(2, 4, figsize=(15, 7), sharex=True)
    low, _, high = result.model.scaling_speeds_kmh
    for ax, name in zip(axes.flat, PLOTTED, strict=True):
        value = np.array([getattr(result.predictions[i].metrics, name) for i in order])
        lower = np.array([result.predictions[i].low(name) for i in order])
        upper = np.array([result.predictions[i].high(name) for i in order])
        ax.fill_between(speeds[order], lower, upper, alpha=0.3, label="95 % band")
        ax.plot(speeds[order], value, "o-", ms=3, label="prediction")
        for _, speed in result.tests:
            ax.axvline(speed, color="k", lw=0.8, ls=":")
        ax.set_title(METRIC_LABELS[name], fontsize=10)
        ax.grid(alpha=0.3)
        # Every metric is non-negative: a band beyond 0 or past twice the largest prediction
        # is cut at the axes (and says so), so that the others stay readable.
        top = 2 * float(np.max(value)) if np.max(value) > 0 else float(np.max(upper))
        if np.min(lower) < 0 or np.max(upper) > top:
            ax.set_ylim(max(float(np.min(lower)), 0.0), min(float(np.max(upper)), top))
            ax.text(
                0.02, 0.96, "band cut at the axes", transform=ax.transAxes, fontsize=8, va="top"
            )
    span = (min(speeds.min(), low) - 1, max(speeds.max(), high) + 1)
    for ax in axes.flat:
        ax.axvspan(span[0], low, color="0.85", zorder=0)
        ax.axvspan(high, span[1], color="0.85", zorder=0)
        ax.set_xlim(*span)
    for ax in axes[-1]:
        ax.set_xlabel("impact speed [km/h]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(
        f"{result.model.name}: predictions with 95 % bands (dotted: test speeds; grey: "
        "extrapolation)"
    )
    fig.tight_layout()
    save_figure(fig, path)


def write_outputs(result: PredictionResult, out: Path) -> dict[str, Any]:
    """Write predictions.csv, predictions.json and predictions.png into ``out``."""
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
    plot_predictions(result, out / "predictions.png")
    return document
