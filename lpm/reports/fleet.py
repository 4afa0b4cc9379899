"""The fleet's report: report.md with the distributions, crush against speed, worst fits."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from lpm.io.atomic import atomic_write_text
from lpm.model.parameters import PARAMETER_NAMES, PARAMETER_UNITS
from lpm.reports.plots import save_figure

WORST_LISTED = 10
LABELLED_VEHICLES = 10


def _bins(values: np.ndarray) -> int:
    return int(np.clip(np.sqrt(values.size) * 2, 5, 50))


def plot_parameters(ok: pd.DataFrame, path: Path) -> None:
    """A histogram per parameter over the vehicles that were identified."""
    fig, axes = plt.subplots(3, 6, figsize=(16, 8))
    for ax, name in zip(axes.ravel(), PARAMETER_NAMES, strict=True):
        values = ok[name].to_numpy(dtype=float)
        ax.hist(values, bins=_bins(values), color="C0")
        ax.set_title(f"{name} [{PARAMETER_UNITS[name]}]", fontsize=9)
        ax.tick_params(labelsize=7)
        ax.locator_params(axis="x", nbins=4)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4), useOffset=False)
    for ax in axes[:, 0]:
        ax.set_ylabel("vehicles")
    fig.suptitle(f"parameters of {len(ok)} vehicles")
    # Fixed margins: tight_layout measured every one of the 18 axes' labels (2 s a report).
    fig.subplots_adjust(left=0.05, right=0.985, bottom=0.05, top=0.9, wspace=0.32, hspace=0.42)
    save_figure(fig, path)


def plot_errors(ok: pd.DataFrame, path: Path) -> None:
    """Histograms of Etot and of the verification E (log scale when every value is positive)."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, column, title in (
        (axes[0], "Etot", "identification Etot"),
        (axes[1], "verification_E", "verification E"),
    ):
        values = ok[column].to_numpy(dtype=float)
        values = values[np.isfinite(values)]
        if values.size and np.all(values > 0):
            edges = np.geomspace(values.min() * 0.9, values.max() * 1.1, _bins(values) + 1)
            ax.set_xscale("log")
        else:
            edges = _bins(values)
        if values.size:
            ax.hist(values, bins=edges, color="C1")
        ax.set(xlabel=column, ylabel="vehicles", title=f"{title} ({values.size} vehicles)")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)


def plot_crush(tests: pd.DataFrame, path: Path) -> None:
    """Maximum crush against impact speed per vehicle: measured (dots), model (crosses)."""
    fig, ax = plt.subplots(figsize=(8, 5))
    vehicles = list(dict.fromkeys(tests["vehicle"])) if len(tests) else []
    labelled = len(vehicles) <= LABELLED_VEHICLES
    for k, vehicle in enumerate(vehicles):
        rows = tests[tests["vehicle"] == vehicle].sort_values("impact_speed_kmh")
        color = f"C{k % 10}"
        ax.plot(
            rows["impact_speed_kmh"],
            rows["max_crush_m"] * 1e3,
            "o-",
            color=color,
            alpha=0.8,
            label=vehicle if labelled else None,
        )
        ax.plot(rows["impact_speed_kmh"], rows["model_max_crush_m"] * 1e3, "x", color=color)
    ax.set(
        xlabel="impact speed [km/h]",
        ylabel="maximum crush [mm]",
        title="maximum crush per vehicle: measured (o), model (x)",
    )
    ax.grid(alpha=0.3)
    if labelled and vehicles:
        ax.legend(fontsize=8)
    save_figure(fig, path)


def _cell(text: object) -> str:
    return str(text).replace("|", "\\|")


def report_markdown(table: pd.DataFrame) -> str:
    """report.md of the fleet: counts, figures, the worst fits and the failures."""
    ok = table[table["status"] == "ok"]
    failed = table[table["status"] != "ok"]
    not_converged = int((ok["converged"] == False).sum())  # noqa: E712 - a nullable column
    lines = [
        "# Fleet report",
        "",
        f"{len(table)} vehicles: {len(ok)} identified, {len(failed)} failed; "
        f"{not_converged} of the identified without a converged local stage. One row per "
        "vehicle in fleet.csv, one per test in fleet-tests.csv; each vehicle's own report is "
        "in its folder.",
        "",
    ]
    if len(ok):
        etot = ok["Etot"].to_numpy(dtype=float)
        lines += [
            f"Etot: median {np.median(etot):.4g}, range {etot.min():.4g} to {etot.max():.4g}.",
            "",
            "![parameters](fleet_parameters.png)",
            "",
            "![Etot and verification E](fleet_errors.png)",
            "",
            "![maximum crush against impact speed](fleet_crush.png)",
            "",
            f"## Worst fits (largest Etot, at most {WORST_LISTED})",
            "",
            "| vehicle | Etot | verification E | converged | impact speeds [km/h] | report |",
            "|---|---|---|---|---|---|",
        ]
        for _, row in ok.sort_values("Etot", ascending=False).head(WORST_LISTED).iterrows():
            lines.append(
                f"| {_cell(row['vehicle'])} | {row['Etot']:.5g} | {row['verification_E']:.5g} "
                f"| {row['converged']} | {row['impact_speeds_kmh']} "
                f"| [report]({row['vehicle'].replace(' ', '%20')}/report.md) |"
            )
    if len(failed):
        lines += ["", "## Failures", "", "| vehicle | error |", "|---|---|"]
        lines += [f"| {_cell(r['vehicle'])} | {_cell(r['error'])} |" for _, r in failed.iterrows()]
    return "\n".join(lines) + "\n"


def write_report(table: pd.DataFrame, tests: pd.DataFrame, out: Path) -> None:
    """Write report.md and its figures into ``out``.

    Parameters
    ----------
    table : pandas.DataFrame
        One row per vehicle (the content of fleet.csv).
    tests : pandas.DataFrame
        One row per test of the identified vehicles: ``vehicle``, ``impact_speed_kmh``,
        ``max_crush_m`` (measured), ``model_max_crush_m``.
    out : Path
        The fleet's output folder.
    """
    out = Path(out)
    ok = table[table["status"] == "ok"]
    if len(ok):
        plot_parameters(ok, out / "fleet_parameters.png")
        plot_errors(ok, out / "fleet_errors.png")
        plot_crush(tests, out / "fleet_crush.png")
    atomic_write_text(out / "report.md", report_markdown(table))
