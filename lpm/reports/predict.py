"""What ``lpm predict`` writes: predictions.csv, predictions.json and the figure."""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from lpm.analysis.predict import RULES, PredictionResult
from lpm.analysis.sensitivity import LEVEL
from lpm.io.atomic import atomic_write_json, atomic_write_text
from lpm.reports.plots import save_figure
from lpm.signal.metrics import METRIC_LABELS, METRIC_NAMES, in_label_unit

PLOTTED = tuple(name for name in METRIC_NAMES if name != "impact_speed_kmh")
RULE_MARKERS = "oD^v<>"  # one marker for each way the predictions were made (RULES)


def predictions_frame(result: PredictionResult) -> pd.DataFrame:
    """One row per speed: every metric, ``<metric>_low`` and ``<metric>_high``, and the
    ``rule`` the prediction was made by (a key of ``RULES``)."""
    return pd.DataFrame([{**p.row(), "rule": p.rule} for p in result.predictions])


def band_label(result: PredictionResult) -> str:
    """What the band is, in words: the envelope of its terms, conditional on the speed scaling
    where one or two speeds cannot determine it."""
    label = "envelope: 95 % parameter band, step, Cest, scaling and misfit"
    distinct = len({speed for _, speed in result.tests})
    if result.convention is not None:
        return f"{label}, conventions and spring/damper split"
    if distinct in (1, 2):
        return f"{label}; conditional on the speed scaling ({distinct} test speeds)"
    return label


def predictions_figure(result: PredictionResult) -> plt.Figure:
    """Each metric against impact speed: the prediction at each requested speed as a point
    with its band as a bar (no line drawn between speeds: the model is not evaluated there),
    one marker for each way the predictions were made (``RULES``: the model itself or a
    speed convention), the tests' measured values, and the speeds outside the model's scaling
    shaded; the title says which speed convention a one- or two-speed model predicted by."""
    speeds = np.array([p.impact_speed_kmh for p in result.predictions])
    fig, axes = plt.subplots(2, 4, figsize=(15, 7.5), sharex=True)
    low, _, high = result.model.scaling_speeds_kmh
    label = band_label(result)
    rules = list(dict.fromkeys(p.rule for p in result.predictions))
    for ax, name in zip(axes.flat, PLOTTED, strict=True):
        value = np.array([getattr(p.metrics, name) for p in result.predictions])
        value = in_label_unit(name, value)
        lower = in_label_unit(name, np.array([p.low(name) for p in result.predictions]))
        upper = in_label_unit(name, np.array([p.high(name) for p in result.predictions]))
        shown = np.isfinite(value)
        for i, (rule, marker) in enumerate(zip(rules, RULE_MARKERS, strict=False)):
            by = shown & np.array([p.rule == rule for p in result.predictions])
            ax.errorbar(
                speeds[by],
                value[by],
                yerr=[(value - lower)[by], (upper - value)[by]],
                fmt=marker,
                ms=4,
                capsize=3,
                label=f"prediction by {RULES[rule]}" + (f"; bar: {label}" if i == 0 else ""),
            )
        measured = [(s, in_label_unit(name, getattr(m, name))) for _, s, m in result.measured]
        measured = [(s, v) for s, v in measured if np.isfinite(v)]
        if measured:
            ax.plot(*zip(*measured, strict=True), "ks", ms=5, mfc="none", label="measured test")
        for _, speed in result.tests:
            ax.axvline(speed, color="k", lw=0.8, ls=":")
        ax.set_title(METRIC_LABELS[name], fontsize=10)
        ax.grid(alpha=0.3)
        # A band past twice the largest prediction is cut at the axes (and says so), so that
        # the others stay readable; the bands themselves end at the physical limits.
        if shown.any():
            top = 2 * float(np.max(value[shown])) if np.max(value[shown]) > 0 else None
            if top is not None and np.max(upper[shown]) > top:
                ax.set_ylim(0.0, top)
                ax.text(
                    0.02, 0.96, "band cut at the axes", transform=ax.transAxes, fontsize=8,
                    va="top",
                )
    span = (min(speeds.min(), low) - 2, max(speeds.max(), high) + 2)
    for ax in axes.flat:
        ax.axvspan(span[0], low, color="0.85", zorder=0)
        ax.axvspan(high, span[1], color="0.85", zorder=0)
        ax.set_xlim(*span)
    for ax in axes[-1]:
        ax.set_xlabel("impact speed [km/h]")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=1, fontsize=8, frameon=False)
    title = f"{result.model.name}: predictions (dotted: test speeds; grey: extrapolation)"
    if result.convention is not None:
        title += "\n" + textwrap.fill(result.convention, 170)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.02 + 0.025 * len(labels), 1, 1))
    return fig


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
        "convention": result.convention,
        "band": band_label(result),
        "measured": [
            {"test": name, "impact_speed_kmh": speed, "metrics": metrics.to_dict()}
            for name, speed, metrics in result.measured
        ],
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
                "convention_error": {
                    name: list(pair) for name, pair in p.convention_error.items()
                },
                "warning": p.warning,
                "rule": p.rule,
                "convention": RULES[p.rule],
            }
            for p in result.predictions
        ],
        "warnings": result.warnings,
        "notes": result.notes,
    }
    atomic_write_json(out / "predictions.json", document)
    save_figure(predictions_figure(result), out / "predictions.png")
    return document
