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
    """The paper's Figure 1 in three panels sharing the time axis [ms]: acceleration [g],
    velocity [km/h] and displacement [mm], each with its own labelled axis."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    t_ms = pulse.time_s * 1e3
    rows = (
        (pulse.acceleration_g, "acceleration [g]", "C0"),
        (pulse.velocity_mps * 3.6, "velocity [km/h]", "C1"),
        (pulse.displacement_m * 1e3, "displacement [mm]", "C2"),
    )
    for ax, (values, label, color) in zip(axes, rows, strict=True):
        ax.plot(t_ms, values, color=color)
        ax.axhline(0, color="0.6", lw=0.8)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_title(title)
    axes[-1].set_xlabel("time after impact [ms]")
    fig.tight_layout()
    save_figure(fig, path)


def plot_overlay(
    pulses: Sequence[tuple[str, Pulse]],
    title: str,
    path: Path,
    band: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    note: str = "",
) -> None:
    """Several pulses on the paper's Figure 3 axes: displacement [mm], velocity [km/h] and
    acceleration [g]; the first is drawn in black (the measured one, or the base model);
    ``band`` (time [s], lower and upper displacement [m]) is shaded on the displacement;
    ``note`` is written on the acceleration's axes."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    rows = (
        (lambda p: p.displacement_m * 1e3, "displacement [mm]"),
        (lambda p: p.velocity_mps * 3.6, "velocity [km/h]"),
        (lambda p: p.acceleration_g, "acceleration [g]"),
    )
    for ax, (signal, label) in zip(axes, rows, strict=True):
        for k, (name, pulse) in enumerate(pulses):
            style = {"color": "k", "lw": 1.5} if k == 0 else {"lw": 1.2}
            ax.plot(pulse.time_s * 1e3, signal(pulse), label=name, **style)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    if band is not None:
        time_s, lower_m, upper_m = band
        axes[0].fill_between(
            time_s * 1e3,
            lower_m * 1e3,
            upper_m * 1e3,
            color="C0",
            alpha=0.25,
            label="95 % prediction band",
        )
    if note:
        axes[-1].text(0.99, 0.04, note, transform=axes[-1].transAxes, ha="right", fontsize=8)
    axes[0].set_title(title)
    axes[0].legend()
    axes[-1].set_xlabel("time after impact [ms]")
    save_figure(fig, path)


def plot_comparison(
    measured: Pulse,
    simulated: Sequence[tuple[str, Pulse]],
    title: str,
    path: Path,
    band: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    note: str = "",
) -> None:
    """The paper's Figure 3: simulated against measured displacement [mm], velocity [km/h] and
    acceleration [g]; ``band`` (time [s], lower and upper displacement [m]) is shaded on the
    displacement; ``note`` is written on the acceleration's axes."""
    plot_overlay([("measured", measured), *simulated], title, path, band, note)
