"""What ``lpm identify`` writes: result.json, model.json, report.md and the figures."""

from __future__ import annotations

import platform
from importlib import metadata
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from lpm.analysis.sensitivity import analyse
from lpm.fit.identify import IdentificationResult, simulate_like
from lpm.fit.local_stage import ipopt_version
from lpm.fit.recorded import recorded_pulse
from lpm.io.atomic import atomic_write_json, atomic_write_text
from lpm.model.equations import constants_function
from lpm.model.parameters import PARAMETER_NAMES, PARAMETER_UNITS
from lpm.model.vehicle import VehicleModel
from lpm.reports.plots import plot_comparison, save_figure
from lpm.signal.barrier import BARRIER_CFC, barrier_force, compare_force, model_force
from lpm.signal.filters import cfc_filter, check_rate
from lpm.signal.metrics import METRIC_LABELS, METRIC_NAMES, in_label_unit, pulse_metrics
from lpm.signal.pulse import Pulse
from lpm.units import STANDARD_GRAVITY


def package_versions() -> dict[str, str]:
    """Versions of Python and of the packages the result depends on."""
    versions = {"python": platform.python_version()}
    for name in ("lpm", "casadi", "numpy", "scipy", "pandas", "matplotlib"):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "unknown"
    versions["ipopt"] = ipopt_version()
    return versions


def barrier_comparisons(result: IdentificationResult) -> dict[str, tuple]:
    """Model force against the summed barrier Fx, per test that has load cells.

    Every force is filtered with CFC60 (the barrier's class) when the model step allows it,
    so that like is compared with like.
    """
    found = {}
    dt = result.model.dt_s
    for data in result.identification + result.verification:
        pulse = data.done.pulse
        measured = barrier_force(data.done.test, pulse.time_s)
        if measured is None:
            continue
        simulated = model_force(simulate_like(result.model, data), result.model.mass_kg)
        accelerometer = -result.model.mass_kg * pulse.acceleration_mps2
        if check_rate(BARRIER_CFC, dt) is None:
            simulated = cfc_filter(simulated, dt, BARRIER_CFC)
            accelerometer = cfc_filter(accelerometer, dt, BARRIER_CFC)
        comparison = compare_force(measured, simulated, accelerometer)
        found[data.name] = (comparison, pulse.time_s, measured, simulated, accelerometer)
    return found


def metrics_comparison(result: IdentificationResult) -> dict[str, dict[str, Any]]:
    """Per test, the pulse metrics measured (at the export's rate) and of the model's crash at
    the same speed recorded and filtered as the test was, over the test's span
    (:func:`lpm.fit.recorded.recorded_pulse`)."""
    compared = {}
    for data in result.identification + result.verification:
        native = data.done.native
        recorded = recorded_pulse(result.model, data.done, float(native.time_s[-1]))
        compared[data.name] = {
            "role": "identification" if data in result.identification else "verification",
            "measured": pulse_metrics(native).to_dict(),
            "model": pulse_metrics(recorded).to_dict(),
        }
    return compared


def result_document(result: IdentificationResult, barrier: dict) -> dict[str, Any]:
    """The content of result.json: the result's JSON form
    (:meth:`lpm.fit.identify.IdentificationResult.to_dict`), then the model's force against
    the barrier's, the engineering quantities at each test speed, the pulse metrics measured
    and modelled with their sanity warnings, and the packages' versions."""
    metrics = metrics_comparison(result)
    return {
        **result.to_dict(),
        "barrier_force": {name: vars(found[0]) for name, found in barrier.items()},
        "engineering": [engineering_quantities(result.model, v) for v in _speeds(result)],
        "metrics": metrics,
        "warnings": [*result.warnings, *_implausible(metrics)],
        "versions": package_versions(),
    }


def _speeds(result: IdentificationResult) -> list[float]:
    """The distinct impact speeds of the identification and verification tests, ascending."""
    tests = result.identification + result.verification
    return sorted({d.done.test.impact_speed_kmh for d in tests})


def _implausible(metrics: dict[str, dict[str, Any]]) -> list[str]:
    """The warnings of each test's measured pulse and of the model's crash at its speed
    (:func:`lpm.signal.metrics.pulse_warnings`, :mod:`lpm.signal.sanity`), naming the test."""
    return [
        f"{name} ({side}): {warning}"
        for name, compared in metrics.items()
        for side in ("measured", "model")
        for warning in compared[side]["warnings"]
    ]


def curves(model: VehicleModel, impact_speed_kmh: float, crush_m: np.ndarray):
    """Spring [N/m] and damper [N s/m] characteristics at an impact speed (exact form)."""
    q = _coefficients(model, impact_speed_kmh)
    spring = np.interp(crush_m, [0, q[8], q[9], q[12]], q[0:4])
    damper = np.interp(crush_m, [0, q[10], q[11], q[12]], q[4:8])
    return spring, damper


def _coefficients(model: VehicleModel, impact_speed_kmh: float) -> np.ndarray:
    """The 13 per-crash constants of Eq. 4-7 (:func:`lpm.model.equations.crash_coefficients`)."""
    return np.asarray(
        constants_function("smooth")(
            model.theta, impact_speed_kmh, model.cest.as_array(), np.array(model.scaling_speeds_kmh)
        )
    ).ravel()


def engineering_quantities(model: VehicleModel, impact_speed_kmh: float) -> dict[str, Any]:
    """The model at one impact speed in a crash engineer's units: the spring's crush
    breakpoints [mm], its stiffness [kN/m] and force k(|x|) x [kN] at each, the damper's
    breakpoints [mm] and coefficient [kN s/m] at each, and the deceleration the damper gives at
    the impact instant, c(0) v0 / m [g] (the force of a damper struck at the impact speed)."""
    q = _coefficients(model, impact_speed_kmh)
    spring_m, damper_m = np.array([0, q[8], q[9], q[12]]), np.array([0, q[10], q[11], q[12]])
    v0 = impact_speed_kmh / 3.6
    return {
        "impact_speed_kmh": float(impact_speed_kmh),
        "spring_crush_mm": [float(x) for x in 1e3 * spring_m],
        "stiffness_kn_per_m": [float(k) for k in q[0:4] / 1e3],
        "spring_force_kn": [float(f) for f in q[0:4] * spring_m / 1e3],
        "damper_crush_mm": [float(x) for x in 1e3 * damper_m],
        "damping_kn_s_per_m": [float(c) for c in q[4:8] / 1e3],
        "impact_deceleration_g": float(q[4] * v0 / (model.mass_kg * STANDARD_GRAVITY)),
    }


def impact_note(model: VehicleModel, pulse: Pulse, in_kn: bool = False) -> str:
    """What the model's deceleration at t = 0 is (in g, or ``in_kn`` as the force on the
    barrier): the damper struck at the impact speed, c(0) v0 / m at zero crush."""
    speed = pulse.velocity_mps[0] * 3.6
    at_zero = engineering_quantities(model, speed)["impact_deceleration_g"]
    first = -float(pulse.acceleration_g[0])
    scale, unit = (model.mass_kg * STANDARD_GRAVITY / 1e3, "kN") if in_kn else (1.0, "g")
    formula = "c(0) v0" if in_kn else "c(0) v0 / m"
    text = (
        f"model at t = 0: {first * scale:.1f} {unit}, its damper struck at {speed:.1f} km/h\n"
        f"({formula} = {at_zero * scale:.1f} {unit} at zero crush"
    )
    if model.integrator == "averaged":
        travel_mm = 1e3 * pulse.velocity_mps[0] * model.dt_s
        text += f"; averaged over the first step's {travel_mm:.0f} mm"
    return text + ")"


def plot_characteristics(
    model: VehicleModel,
    speeds_kmh: list[float],
    path: Path,
    crashes: dict[float, tuple[np.ndarray, ...]] | None = None,
) -> None:
    """Figure 2b in an engineer's terms: the spring's force-crush curve k(|x|) x [kN] against
    crush [mm] at each speed and the damper coefficient against crush. Where a test has load
    cells (``crashes``: speed -> measured crush [m], barrier force [N], the model's crush [m]
    and force c x' + k x [N] along its crash), the barrier's force-crush is overlaid with the
    model's, spring and damper together, as the barrier sees it."""
    crashes = crashes or {}
    fig, (ax_f, ax_c) = plt.subplots(1, 2, figsize=(11, 4.5))
    top = max(float(model.cest(s)) for s in speeds_kmh) * 1.1
    crush = np.linspace(0, top, 400)
    for k, speed in enumerate(speeds_kmh):
        spring, damper = curves(model, speed, crush)
        color = f"C{k}"
        ax_f.plot(crush * 1e3, spring * crush / 1e3, color=color, lw=2, label=f"{speed:g} km/h")
        ax_c.plot(crush * 1e3, damper / 1e3, color=color, label=f"{speed:g} km/h")
        if speed in crashes:
            measured_m, measured_n, model_m, model_n = crashes[speed]
            ax_f.plot(measured_m * 1e3, measured_n / 1e3, ":", color=color, lw=1.2)
            ax_f.plot(model_m * 1e3, model_n / 1e3, "--", color=color, lw=0.8)
    ax_f.plot([], [], "k-", lw=2, label="model spring k(|x|) x")
    if crashes:
        ax_f.plot([], [], "k--", lw=0.8, label="model crash c x' + k x (CFC60)")
        ax_f.plot([], [], "k:", lw=1.2, label="barrier load cells (CFC60)")
    ax_f.set(xlabel="crush [mm]", ylabel="force on the barrier [kN]", title="force-crush")
    ax_c.set(xlabel="crush [mm]", ylabel="damping coefficient [kN s/m]", title="damper c(|x|)")
    ax_f.set_ylim(bottom=0)
    ax_c.set_ylim(bottom=0)
    for ax in (ax_f, ax_c):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)


def plot_scaling(model: VehicleModel, path: Path) -> None:
    """Figure 2c: the scaling functions Sk(v0), Sc(v0), through their knots; a model whose
    scaling is fixed (a single identification speed) shows that speed alone."""
    speeds = np.array(model.scaling_speeds_kmh)
    theta = model.theta
    fig, ax = plt.subplots(figsize=(6, 4))
    if not model.free[12:18].any():
        ax.plot([speeds[1]], [theta[15]], "o", color="C0", label="Sk (spring), fixed")
        ax.plot(
            [speeds[1]], [theta[12]], "s", color="C1", mfc="none", ms=10, label="Sc (damper), fixed"
        )
        title = f"scaling fixed at 1: identified at {speeds[1]:g} km/h only"
    else:
        v = np.linspace(speeds[0] * 0.8, speeds[-1] * 1.1, 200)
        ax.plot(v, np.interp(v, speeds, theta[15:18]), label="Sk (spring)")
        ax.plot(v, np.interp(v, speeds, theta[12:15]), label="Sc (damper)")
        ax.plot(speeds, theta[15:18], "o", color="C0")
        ax.plot(speeds, theta[12:15], "s", color="C1")
        title = "scaling functions"
    ax.set(xlabel="impact speed [km/h]", ylabel="scaling [-]", title=title)
    ax.grid(alpha=0.3)
    ax.legend()
    save_figure(fig, path)


def plot_barrier(
    name: str, time_s, measured, modelled, accelerometer, path: Path, note: str = ""
) -> None:
    """Model force against the barrier's load cells; ``note`` explains the model's force at
    the impact instant."""
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(time_s * 1e3, measured / 1e3, "k", label="barrier load cells, sum Fx (CFC60)")
    ax.plot(time_s * 1e3, accelerometer / 1e3, color="0.6", lw=1, label="-m a, accelerometers")
    ax.plot(time_s * 1e3, modelled / 1e3, "C3", label="model c x' + k x")
    ax.text(0.99, 0.02, "all CFC60", transform=ax.transAxes, ha="right", va="bottom")
    if note:
        ax.text(0.99, 0.55, note, transform=ax.transAxes, ha="right", va="top", fontsize=8)
    ax.set(
        xlabel="time after impact [ms]",
        ylabel="force on the barrier [kN]",
        title=f"{name}: barrier force, measured and modelled",
    )
    ax.set_ylim(bottom=min(0.0, float(np.min(measured)) / 1e3))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)


def report_markdown(result: IdentificationResult, document: dict[str, Any]) -> str:
    """report.md: Table 2-style parameters, Etot and shares, stages, verification, barrier."""
    lines = ["# Identification report", ""]
    lines += [
        f"Tests: {', '.join(d.name for d in result.identification)}; verification: "
        f"{', '.join(d.name for d in result.verification) or 'none'}. Mass "
        f"{result.model.mass_kg:g} kg, step {result.model.dt_s * 1e3:g} ms "
        f"({result.model.integrator} scheme), seed "
        f"{result.seed}. Answer from the {result.chosen_stage} stage.",
        "",
    ]
    lines += [
        "## Parameters (Table 2)",
        "",
        "| parameter | value | unit | lower | upper | note |",
        "|---|---|---|---|---|---|",
    ]
    problem = result.problem
    for i, name in enumerate(PARAMETER_NAMES):
        value = result.model.theta[i]
        note = (
            "fixed"
            if not problem.free[i]
            else (
                "at lower bound"
                if value <= problem.lower[i] + 1e-9 * (problem.upper[i] or 1)
                else "at upper bound"
                if value >= problem.upper[i] * (1 - 1e-9)
                else ""
            )
        )
        lines.append(
            f"| {name} | {value:.6g} | {PARAMETER_UNITS[name]} | {problem.lower[i]:g} "
            f"| {problem.upper[i]:g} | {note} |"
        )
    lines += [
        "",
        "k_s, c_s are the heights of the curves and h_k, h_d their speed scaling: the stiffness "
        "and damping at a speed are their products. In engineering units at each test speed:",
        "",
        "| impact speed | crush [mm] | stiffness [kN/m] | spring force [kN] "
        "| damper crush [mm] | damping [kN s/m] | damper at impact c(0) v0 / m |",
        "|---|---|---|---|---|---|---|",
    ]

    def row(values: list[float]) -> str:
        return " / ".join(f"{v:.0f}" if abs(v) >= 10 else f"{v:.3g}" for v in values)

    for e in document["engineering"]:
        lines.append(
            f"| {e['impact_speed_kmh']:g} km/h | {row(e['spring_crush_mm'])} "
            f"| {row(e['stiffness_kn_per_m'])} | {row(e['spring_force_kn'])} "
            f"| {row(e['damper_crush_mm'])} | {row(e['damping_kn_s_per_m'])} "
            f"| {e['impact_deceleration_g']:.1f} g |"
        )
    lines += [
        "",
        "Each column lists the curve's four nodes: zero crush, the two breakpoints p Cest and "
        "Cest; the spring force is k(|x|) x, the force-crush curve of Figure 2b. The damper "
        "struck at the impact speed gives the model its deceleration at t = 0.",
    ]
    cest = document["cest"]
    if cest["a"] == 0.0:
        cest_line = (
            f"Cest = {cest['c']:.5g} m at every speed: {cest['note']} (a single speed "
            "determines no speed dependence)."
        )
    else:
        through = "the identified values" if cest["identified_at_kmh"] else "the crushes"
        fit = f", R^2 = {cest['r2']:.4g} through {through}" if cest["r2"] is not None else ""
        cest_line = (
            f"Cest(v0) [m] = {cest['a']:.5g} exp({cest['b']:.5g} v0) + {cest['c']:.5g} "
            f"(v0 in m/s){fit} ({cest['note']})."
        )
    lines += ["", cest_line, ""]
    objective = document["objective"]
    lines += [
        "## Objective",
        "",
        "Etot (Eq. 8) is the sum over the tests of E_n (Eq. 9): 1000 times the mean squared "
        "displacement error in m^2, so E = 0.001 is an RMS error of 1 mm.",
        "",
        f"Etot = {objective['total']:.6g}",
        "",
        "| test | v0 [km/h] | E | share |",
        "|---|---|---|---|",
    ]
    for row in objective["per_test"]:
        lines.append(
            f"| {row['test']} | {row['impact_speed_kmh']:g} | {row['E']:.6g} | "
            f"{row['share_percent']:.2f} % |"
        )
    lines += ["", "## Verification", ""]
    if document["verification"]:
        lines += ["| test | v0 [km/h] | E |", "|---|---|---|"]
        lines += [
            f"| {r['test']} | {r['impact_speed_kmh']:g} | {r['E']:.6g} |"
            for r in document["verification"]
        ]
        lines += [
            "",
            "The verification figures shade the prediction band of the sensitivity analysis "
            "(the displacement's 95 % band, Student's t standard deviations, from the "
            "identification tests).",
        ]
    else:
        lines.append("No verification test given.")
    lines += [
        "",
        "## Stages",
        "",
        "| stage | objective | work | seconds | status |",
        "|---|---|---|---|---|",
    ]
    for stage in document["stages"]:
        work = (
            f"{stage['evaluations']} evaluations, {stage['epochs']} epochs"
            if stage["name"] == "global"
            else f"{stage['iterations']} iterations"
        )
        used = "used" if stage["used"] else "not used"
        lines.append(
            f"| {stage['name']} | {stage['objective']:.6g} | {work} | "
            f"{stage['seconds']:.2f} | {stage['status']}; best feasible: "
            f"{stage['best_feasible']}, {used} ({stage['why']}) |"
        )
        for k, run in enumerate(stage.get("runs", [])):
            lines.append(
                f"| start {k} | {run['start_objective']:.4g} -> {run['objective']:.4g} "
                f"| {run['iterations']} iterations | {run['seconds']:.2f} | "
                f"{', '.join(run['ipopt_status'])} |"
            )
    lines += ["", "## Pulse metrics, measured against model", ""]
    names = list(document["metrics"])
    lines.append("| metric | " + " | ".join(f"{n} measured | {n} model" for n in names) + " |")
    lines.append("|---|" + "---|---|" * len(names))

    def number(metric: str, value: float | None) -> str:
        return "n/a" if value is None else f"{in_label_unit(metric, value):.4g}"

    for metric in METRIC_NAMES:
        cells = [
            f"{number(metric, document['metrics'][n]['measured'][metric])} | "
            f"{number(metric, document['metrics'][n]['model'][metric])}"
            for n in names
        ]
        lines.append(f"| {METRIC_LABELS[metric]} | " + " | ".join(cells) + " |")
    if document["barrier_force"]:
        lines += [
            "",
            "## Barrier force (a measurement the model never saw)",
            "",
            "| test | barrier peak [kN] | model peak [kN] | peak error | NRMSE | NRMSE of -m a |",
            "|---|---|---|---|---|---|",
        ]
        for name, c in document["barrier_force"].items():
            lines.append(
                f"| {name} | {c['peak_measured_n'] / 1e3:.1f} | "
                f"{c['peak_model_n'] / 1e3:.1f} | {100 * c['peak_error']:+.1f} % | "
                f"{c['nrmse']:.3f} | {c['accelerometer_nrmse']:.3f} |"
            )
        lines += [
            "",
            "NRMSE: root-mean-square difference from the summed barrier Fx (CFC60) "
            "over its peak; -m a is the measured accelerometer force, for comparison.",
        ]
    if result.warnings:
        lines += ["", "## Warnings", ""] + [f"- {warning}" for warning in result.warnings]
    if result.notes:
        lines += ["", "## Notes", ""] + [f"- {note}" for note in result.notes]
    return "\n".join(lines) + "\n"


def verification_bands(result: IdentificationResult) -> dict[str, tuple]:
    """The displacement's 95 % prediction band (± Student's t standard deviations, delta
    method, covariance from the identification tests: :func:`lpm.analysis.sensitivity.analyse`)
    per verification test, as (time [s], lower [m], upper [m])."""
    if not result.verification:
        return {}
    speeds = [d.done.test.impact_speed_kmh for d in result.verification]
    analysis = analyse(result.model, result.measured(), speeds)
    z = analysis.band_quantile
    return {
        data.name: (
            s.trajectories.time_s,
            s.trajectories.x - z * s.band_x_m,
            s.trajectories.x + z * s.band_x_m,
        )
        for data, s in zip(result.verification, analysis.speeds, strict=True)
    }


def write_outputs(result: IdentificationResult, out: Path) -> dict[str, Any]:
    """Write every output into ``out``; returns the result document."""
    out = Path(out)
    barrier = barrier_comparisons(result)
    document = result_document(result, barrier)
    bands = verification_bands(result)
    simulated_pulses = {}
    for data in result.identification + result.verification:
        role = "identification" if data in result.identification else "verification"
        simulated = simulated_pulses[data.name] = simulate_like(result.model, data)
        plot_comparison(
            data.done.pulse,
            [("model", simulated)],
            f"{data.name} ({role}, {data.done.test.impact_speed_kmh:g} km/h)",
            out / f"fig3_{data.name}.png",
            bands.get(data.name),
            impact_note(result.model, simulated),
        )
    load_cells = {
        data.done.test.impact_speed_kmh: (
            data.done.pulse.displacement_m,
            barrier[data.name][2],
            simulated_pulses[data.name].displacement_m,
            barrier[data.name][3],
        )
        for data in result.identification + result.verification
        if data.name in barrier
    }
    plot_characteristics(
        result.model, _speeds(result), out / "fig2b_characteristics.png", load_cells
    )
    plot_scaling(result.model, out / "fig2c_scaling.png")
    for name, (_, time_s, measured, modelled, accelerometer) in barrier.items():
        note = impact_note(result.model, simulated_pulses[name], in_kn=True)
        plot_barrier(
            name, time_s, measured, modelled, accelerometer, out / f"barrier_{name}.png", note
        )
    result.model.save(out / "model.json")
    atomic_write_text(out / "report.md", report_markdown(result, document))
    atomic_write_json(out / "result.json", document)
    return document


def summary_lines(document: dict[str, Any], out: Path) -> list[str]:
    """The one-screen summary printed at the end."""
    p = document["parameters"]
    lines = [
        f"Etot {document['objective']['total']:.5g}  ("
        + ", ".join(
            f"{r['test']} {r['share_percent']:.1f} %" for r in document["objective"]["per_test"]
        )
        + f"; {document['integrator']} scheme, step {document['dt_s']:g} s)"
    ]
    for row in document["verification"]:
        lines.append(
            f"verification {row['test']} ({row['impact_speed_kmh']:g} km/h): E {row['E']:.5g}"
        )
    for stage in document["stages"]:
        lines.append(
            f"{stage['name']:<6} objective {stage['objective']:.5g}  {stage['seconds']:.2f} s"
            f"  {stage['status']}"
        )
    groups = (("k", "k{}_s"), ("c", "c{}_s"), ("p", "p{}_s"))
    for label, pattern in groups:
        lines.append(f"{label}: " + "  ".join(f"{p[pattern.format(i)]:.5g}" for i in range(1, 5)))
    lines.append(
        "h_d: "
        + "  ".join(f"{p[f'h{i}_d']:.4g}" for i in range(1, 4))
        + "   h_k: "
        + "  ".join(f"{p[f'h{i}_k']:.4g}" for i in range(1, 4))
    )
    for e in document["engineering"]:
        nodes = ", ".join(
            f"{f:.0f} kN at {x:.0f} mm"
            for f, x in zip(e["spring_force_kn"][1:], e["spring_crush_mm"][1:], strict=True)
        )
        lines.append(
            f"at {e['impact_speed_kmh']:g} km/h: spring {nodes}; damper at impact "
            f"{e['impact_deceleration_g']:.1f} g"
        )
    for name, c in document["barrier_force"].items():
        lines.append(
            f"barrier force {name}: peak {100 * c['peak_error']:+.1f} %, NRMSE {c['nrmse']:.3f}"
        )
    lines.append(f"written {out}/result.json, model.json, report.md and figures")
    lines += [f"note: {note}" for note in document["notes"]]
    lines += [f"warning: {warning}" for warning in document["warnings"]]
    return lines
