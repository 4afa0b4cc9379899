"""Figures in the paper's style, written atomically as PNG files."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from lpm.io.atomic import atomic_write  # noqa: E402
from lpm.signal.pulse import Pulse  # noqa: E402


def save_figure(fig: plt.Figure, path: Path) -> None:
    """Save a figure as PNG atomically and close it."""
    try:
        atomic_write(Path(path), lambda tmp: fig.savefig(tmp, format="png", dpi=120))
    finally:
        plt.close(fig)


def plot_pulse(pulse: Pulse, title: str, path: Path) -> None:
    """The paper's Figure 1: acceleration [g], velocity [km/h] and displacement [cm] over time
    [ms] on one axis."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    t_ms = pulse.time_s * 1e3
    ax.plot(t_ms, pulse.acceleration_g, label="acceleration [g]")
    ax.plot(t_ms, pulse.velocity_mps * 3.6, label="velocity [km/h]")
    ax.plot(t_ms, pulse.displacement_m * 100, label="displacement [cm]")
    ax.axhline(0, color="0.6", lw=0.8)
    ax.set_xlabel("time after impact [ms]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    save_figure(fig, path)


def plot_comparison(
    measured: Pulse,
    simulated: Sequence[tuple[str, Pulse]],
    title: str,
    path: Path,
    band: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> None:
    """The paper's Figure 3: simulated against measured displacement [cm], velocity [km/h] and
    acceleration [g]; ``band`` (time [s], lower and upper displacement [m]) is shaded on the
    displacement."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    rows = (
        (lambda p: p.displacement_m * 100, "displacement [cm]"),
        (lambda p: p.velocity_mps * 3.6, "velocity [km/h]"),
        (lambda p: p.acceleration_g, "acceleration [g]"),
    )
    for ax, (signal, label) in zip(axes, rows, strict=True):
        ax.plot(measured.time_s * 1e3, signal(measured), "k", lw=1.5, label="measured")
        for name, pulse in simulated:
            ax.plot(pulse.time_s * 1e3, signal(pulse), lw=1.2, label=name)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    if band is not None:
        time_s, lower_m, upper_m = band
        axes[0].fill_between(
            time_s * 1e3,
            lower_m * 100,
            upper_m * 100,
            color="C0",
            alpha=0.25,
            label="prediction band, ± 2 standard deviations",
        )
    axes[0].set_title(title)
    axes[0].legend()
    axes[-1].set_xlabel("time after impact [ms]")
    save_figure(fig, path)
