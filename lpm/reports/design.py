"""What ``lpm design`` writes: design.json, model.json (the variant) and the figure."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from lpm.analysis.design import DesignResult
from lpm.io.atomic import atomic_write_json
from lpm.reports.plots import save_figure


def plot_design(result: DesignResult, path: Path) -> None:
    """Acceleration and displacement of the base model (dashed) and the design (solid) at every
    speed, with the crush limit."""
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for k, speed in enumerate(result.speeds_kmh):
        color = f"C{k}"
        for pulse, style, label in (
            (result.pulses_before[k], "--", "base"),
            (result.pulses_after[k], "-", "design"),
        ):
            t_ms = pulse.time_s * 1e3
            top.plot(
                t_ms, pulse.acceleration_g, style, color=color, label=f"{speed:g} km/h {label}"
            )
            bottom.plot(t_ms, pulse.displacement_m * 1e3, style, color=color)
    # Up to three times the latest maximum crush: a design that stops without rebounding rests
    # at its crush for the rest of the record.
    # (A crash that never stops has no time of maximum crush: then its whole record is shown.)
    times = [m.time_of_max_crush_s for m in result.before + result.after]
    if all(np.isfinite(times)):
        bottom.set_xlim(0, 3e3 * max(times))
    bottom.axhline(result.max_crush_m * 1e3, color="k", lw=1, ls=":", label="crush limit")
    if result.max_peak_g is not None:
        top.axhline(-result.max_peak_g, color="k", lw=1, ls=":", label="peak cap")
    top.set_ylabel("acceleration [g]")
    bottom.set_ylabel("displacement [mm]")
    bottom.set_xlabel("time after impact [ms]")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    changed = ", ".join(c.name for c in result.changes)
    cap = "" if result.max_peak_g is None else f", peak at most {result.max_peak_g:g} g"
    top.set_title(
        f"{result.base.name}: minimise the {result.objective}, varying {changed}{cap}",
        fontsize=10,
    )
    save_figure(fig, path)


def write_outputs(result: DesignResult, out: Path) -> dict[str, Any]:
    """Write design.json, model.json and design.png into ``out``; returns design.json's
    content."""
    out = Path(out)
    document = result.to_dict()
    atomic_write_json(out / "design.json", document)
    result.variant.save(out / "model.json")
    plot_design(result, out / "design.png")
    return document
