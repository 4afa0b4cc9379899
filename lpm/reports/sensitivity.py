"""What ``lpm sensitivity`` writes: sensitivity.json, report.md and the figures."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from lpm.analysis.sensitivity import OUTPUT_NAMES, SensitivityResult, correlation
from lpm.io.atomic import atomic_write_json, atomic_write_text
from lpm.reports.plots import save_figure
from lpm.signal.metrics import METRIC_LABELS
from lpm.units import STANDARD_GRAVITY


def plot_correlation(result: SensitivityResult, path: Path) -> None:
    """Heat map of the parameter correlations (blank where undefined)."""
    corr = correlation(result.statistics.covariance)
    names = result.model.parameter_names
    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    image = ax.imshow(np.ma.masked_invalid(corr), cmap="RdBu_r", vmin=-1, vmax=1)
    ax.set_xticks(range(len(names)), names, rotation=90)
    ax.set_yticks(range(len(names)), names)
    ax.set_title("correlation of the identified parameters (blank: no standard error)")
    fig.colorbar(image, ax=ax, shrink=0.8)
    fig.tight_layout()
    save_figure(fig, path)


def plot_sensitivity_trajectories(result: SensitivityResult, path: Path, count: int = 6) -> None:
    """dx/dp over time, scaled by each parameter's value, for the most influential ones."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    first = result.speeds[0]
    t = first.trajectories
    scaled = t.dx[:, :-1] * result.model.values
    strongest = np.argsort(-np.linalg.norm(scaled, axis=0))[:count]
    for i in strongest:
        ax.plot(t.time_s * 1e3, scaled[:, i] * 1e3, label=result.model.parameter_names[i])
    ax.set(
        xlabel="time after impact [ms]",
        ylabel="change of the displacement for a 100 % change\nof the parameter, p dx/dp [mm]",
        title=f"displacement sensitivity to the most influential parameters at "
        f"{first.impact_speed_kmh:g} km/h",
    )
    ax.grid(alpha=0.3)
    ax.legend()
    save_figure(fig, path)


def plot_tornado(result: SensitivityResult, path: Path) -> None:
    """Elasticities of every output at each speed, largest first."""
    names = [_what(n, result) for n in result.model.parameter_names] + ["impact speed"]
    fig, axes = plt.subplots(1, len(OUTPUT_NAMES), figsize=(18, 6), sharey=False)
    for ax, output in zip(axes, OUTPUT_NAMES, strict=True):
        values = np.mean([np.abs(s.elasticities[output]) for s in result.speeds], axis=0)
        order = np.argsort(values)[-10:]
        for k, s in enumerate(result.speeds):
            e = s.elasticities[output][order]
            ax.barh(
                np.arange(order.size) + 0.8 * k / len(result.speeds),
                e,
                height=0.8 / len(result.speeds),
                label=f"{s.impact_speed_kmh:g} km/h",
            )
        ax.set_yticks(np.arange(order.size), [names[i] for i in order])
        ax.axvline(0, color="k", lw=0.8)
        ax.set_title(METRIC_LABELS[output].split(" [")[0])
        ax.set_xlabel("% change of the output per\n% change of the parameter")
    axes[0].legend()
    fig.tight_layout()
    save_figure(fig, path)


def plot_band(result: SensitivityResult, index: int, path: Path) -> None:
    """The 95 % prediction band (Student's t standard deviations) at one speed."""
    s = result.speeds[index]
    z = result.band_quantile
    t = s.trajectories
    fig, (ax_x, ax_a) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    ms = t.time_s * 1e3
    ax_x.plot(ms, t.x * 1e3, "C0")
    ax_x.fill_between(
        ms,
        (t.x - z * s.band_x_m) * 1e3,
        (t.x + z * s.band_x_m) * 1e3,
        color="C0",
        alpha=0.3,
        label=f"95 % band (± {z:.2f} standard deviations)",
    )
    ax_a.plot(ms, t.a / STANDARD_GRAVITY, "C1")
    ax_a.fill_between(
        ms,
        (t.a - z * s.band_a_mps2) / STANDARD_GRAVITY,
        (t.a + z * s.band_a_mps2) / STANDARD_GRAVITY,
        color="C1",
        alpha=0.3,
    )
    ax_x.set(
        ylabel="displacement [mm]",
        title=f"the model's crash at {s.impact_speed_kmh:g} km/h with its 95 % prediction band",
    )
    ax_a.set(xlabel="time after impact [ms]", ylabel="acceleration [g]")
    for ax in (ax_x, ax_a):
        ax.grid(alpha=0.3)
    ax_x.legend()
    save_figure(fig, path)


WELL_DETERMINED = 0.1  # relative standard error below this: the data determine it well
POORLY_DETERMINED = 0.5  # above this: the data barely say anything about it


def _what(name: str, result: SensitivityResult) -> str:
    """A parameter in a crash engineer's words."""
    words = {"k": "spring height", "c": "damper height", "p": "breakpoint"}
    if name[0] in words and name.endswith("_s"):
        return f"{name} ({words[name[0]]})"
    if name.startswith("h") and name[-2:] in ("_k", "_d"):
        return f"{name} ({'spring' if name.endswith('_k') else 'damper'} speed scaling)"
    for effect in result.model.effects:
        for parameter in effect.parameters:
            if parameter.name == name:
                return f"{name} ({parameter.meaning}, {effect.name})"
    return name


def verdict_lines(result: SensitivityResult, document: dict) -> list[str]:
    """The plain verdict the report opens with: which parameters the data determine well,
    which poorly, and which not at all, and why."""
    if result.statistics is None:
        return ["No measurements were given: derivatives only, no uncertainty.", ""]
    well, poor, middling = [], [], []
    undetermined: dict[str, list[str]] = {}  # reason -> parameters
    for name in document["parameters"]:
        value, se = document["values"][name], document["std_error"][name]
        if se is None:
            undetermined.setdefault(document["std_error_reason"][name], []).append(name)
            continue
        relative = se / abs(value) if value else float("inf")
        entry = f"{_what(name, result)} ±{100 * relative:.2g} %"
        (
            well
            if relative < WELL_DETERMINED
            else poor
            if relative > POORLY_DETERMINED
            else middling
        ).append(entry)
    lines = ["## Verdict", ""]
    lines.append(
        f"Determined well (standard error under {100 * WELL_DETERMINED:.0f} % of the value): "
        + (", ".join(well) or "none")
        + "."
    )
    if middling:
        lines.append("")
        lines.append("Determined roughly: " + ", ".join(middling) + ".")
    lines.append("")
    lines.append(
        f"Determined poorly (over {100 * POORLY_DETERMINED:.0f} %): "
        + (", ".join(poor) or "none")
        + "."
    )
    if undetermined:
        lines += ["", "Not determined by these tests:", ""]
        lines += [
            f"- {', '.join(_what(n, result) for n in names)}: {reason}"
            for reason, names in undetermined.items()
        ]
    return [*lines, ""]


def report_markdown(result: SensitivityResult, document: dict) -> str:
    """report.md of the analysis: the verdict first, then the statistics."""
    effects = ", ".join(result.model.effect_names) or "none (the paper's model)"
    lines = ["# Sensitivity report", "", f"Model: {result.model.name}; effects: {effects}.", ""]
    lines += verdict_lines(result, document)
    stats = result.statistics
    if stats is not None:
        lines += [
            f"Measurements: {', '.join(result.tests)}; {stats.n_samples} samples, "
            f"effective {stats.n_effective:.1f} (lag-1 autocorrelation of each test's "
            f"residuals); sigma = {stats.sigma_m * 1e3:.3g} mm.",
            "",
            "Integrated-noise residuals are strongly correlated, so the plain Gauss-Newton "
            "standard errors (independent residuals) are optimistic. The reported ones treat "
            "the displacement noise as white acceleration noise integrated twice, with the "
            "sandwich covariance of the weighted least squares, its level from the displacement "
            "residuals (a misfit counts as noise; worth "
            f"{stats.level_dof:.1f} degrees of freedom, Satterthwaite). Linearised: for poorly "
            "determined parameters the true spread can be wider.",
            "",
        ]
    lines += [
        "## Parameters",
        "",
        "| parameter | value | unit | std error | plain std error | note |",
        "|---|---|---|---|---|---|",
    ]
    std, plain, reasons = (
        document["std_error"],
        document["std_error_uncorrected"],
        document["std_error_reason"],
    )
    for name in document["parameters"]:
        se = "n/a" if std[name] is None else f"{std[name]:.4g}"
        pe = "n/a" if plain[name] is None else f"{plain[name]:.4g}"
        lines.append(
            f"| {name} | {document['values'][name]:.6g} | {document['units'][name]} | "
            f"{se} | {pe} | {reasons.get(name, '')} |"
        )
    if stats is not None:
        lines += [
            "",
            "## Identifiability",
            "",
            "Singular values of the Jacobian scaled by the "
            "parameter ranges: " + ", ".join(f"{s:.3g}" for s in stats.singular_values),
            "",
            "Weakest combinations:",
            "",
        ]
        lines += [f"- {text}" for text in stats.weak_combinations]
    lines += ["", "## Outputs and elasticities", ""]
    for s in result.speeds:
        lines += [
            f"### {s.impact_speed_kmh:g} km/h",
            "",
            "| output | value | three largest elasticities |",
            "|---|---|---|",
        ]
        names = [*document["parameters"], "impact_speed_kmh"]
        for output in OUTPUT_NAMES:
            e = s.elasticities[output]
            top = np.argsort(-np.abs(e))[:3]
            lines.append(
                f"| {output} | {s.outputs[output]:.5g} | "
                + ", ".join(f"{names[i]} {e[i]:+.3g}" for i in top)
                + " |"
            )
        lines.append("")
    lines += [
        "Figures: correlation.png, sensitivity_trajectories.png, tornado.png, "
        "band_<speed>.png (the band covers estimable parameters only)."
    ]
    return "\n".join(lines) + "\n"


def write_outputs(result: SensitivityResult, out: Path) -> dict:
    """Write sensitivity.json, report.md and the figures into ``out``."""
    out = Path(out)
    document = result.to_dict()
    if result.statistics is not None:
        plot_correlation(result, out / "correlation.png")
    plot_sensitivity_trajectories(result, out / "sensitivity_trajectories.png")
    plot_tornado(result, out / "tornado.png")
    for index, s in enumerate(result.speeds):
        plot_band(result, index, out / f"band_{s.impact_speed_kmh:g}.png")
    atomic_write_text(out / "report.md", report_markdown(result, document))
    atomic_write_json(out / "sensitivity.json", document)
    return document
