"""What ``lpm discover`` writes: discovery.json, report.md, model.json and before/after plots."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt

from lpm.analysis.discover import DiscoveryResult
from lpm.analysis.discovery_json import CONFIDENCE_MEANING
from lpm.analysis.rules import DecisionRules
from lpm.fit.identify import simulate_like
from lpm.io.atomic import atomic_write_json, atomic_write_text
from lpm.reports.plots import plot_comparison, save_figure


def plot_loops(result: DiscoveryResult, path: Path) -> None:
    """Force-crush loops (-m a against x): measured, baseline, chosen model."""
    tests = result.baseline.identification + result.baseline.verification
    fig, axes = plt.subplots(1, len(tests), figsize=(4.5 * len(tests), 4), squeeze=False)
    mass = result.baseline.model.mass_kg
    for ax, data in zip(axes[0], tests, strict=True):
        measured = data.done.pulse
        ax.plot(
            measured.displacement_m * 1e3,
            -mass * measured.acceleration_mps2 / 1e3,
            "k",
            label="measured",
        )
        models = [("baseline", result.baseline.model)]
        if result.effects:
            models.append((" + ".join(result.effects), result.model))
        for name, model in models:
            sim = simulate_like(model, data)
            ax.plot(sim.displacement_m * 1e3, -mass * sim.acceleration_mps2 / 1e3, label=name)
        ax.set(xlabel="crush [mm]", ylabel="force -m a [kN]", title=data.name)
        ax.grid(alpha=0.3)
    axes[0, 0].legend()
    fig.tight_layout()
    save_figure(fig, path)


def _number(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def _hint_text(hint: dict) -> str:
    terms = ", ".join(f"{t['term']} ({100 * t['share']:.0f} %)" for t in hint["terms"]) or "-"
    return f"{terms}; the sparse fit explains {100 * hint['r2']:.0f} % of the residual force"


def report_markdown(document: dict) -> str:
    """report.md of the workflow."""
    effects = ", ".join(document["effects"]) or "none"
    floor = document["floor"]
    rules = DecisionRules(**document["rules"])
    times = document["gap_after"] / floor["total"] if floor["total"] > 0 else float("inf")
    confidence = document["confidence"]
    sure = "" if confidence is None else f" Confidence {confidence:.3g} ({CONFIDENCE_MEANING})."
    between = ""
    if document["ambiguous_between"]:
        between = f" The data cannot separate: {', '.join(document['ambiguous_between'])}."
    lines = [
        "# Discovery report",
        "",
        f"**Verdict: {document['verdict']}.**{sure}{between}",
        "",
    ]
    if document["next_test"]:
        t = document["next_test"]
        lines += [
            f"**Next test:** a barrier test at {t['impact_speed_kmh']:g} km/h, where "
            f"{' and '.join(t['models'])} differ most in {t['metric']} ("
            f"{t['predicted'][0]:.4g} against {t['predicted'][1]:.4g}, "
            f"{t['separation_sd']:.2g} standard deviations of their bands apart"
            + ("; no barrier test separates them well" if t["separation_sd"] < 1 else "")
            + ").",
            "",
        ]
    lines += [
        f"Effects of the final model: {effects}; its breakpoints "
        + (
            "at the same crush at every speed"
            if document.get("breakpoints") == "absolute"
            else "scaled with the crush at each speed (the paper's)"
        )
        + f". Identification Etot "
        f"{document['gap_before']:.5g} -> {document['gap_after']:.5g} "
        f"({100 * document['gap_shrink']:.1f} % smaller); floor of the fit {floor['total']:.3g}, "
        f"the final Etot {times:.3g} times it (the margin allows {floor['margin']:g} times).",
        "",
    ]
    if document["refits_converged"] is not None:
        lines += [
            f"Refits: {document['refits']}, {100 * document['refits_converged']:.0f} % of them "
            "converged at Ipopt's tolerance; candidates whose refit ended at its neutral start (no "
            f"run found a lower Etot than the model extended): "
            f"{', '.join(document['candidates_at_start']) or 'none'}.",
            "",
        ]
    if document["warnings"]:
        lines += ["## Warnings", ""] + [f"- {w}" for w in document["warnings"]] + [""]
    for before, after in zip(
        document["verification_before"], document["verification_after"], strict=True
    ):
        lines.append(f"Verification {before['test']}: E {before['E']:.5g} -> {after['E']:.5g}")
    lines += [
        "",
        f"Residual-force hint (final model): {_hint_text(document['hint'])}.",
        "",
        "## Steps",
        "",
    ]
    if document["steps"]:
        lines += [
            "| step | candidate | Etot | base Etot | log evidence | probability | verification "
            "E (not used to choose) | verdict | reasons |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
    else:
        lines.append("No step ran: no candidate effect was refitted.")
    for number, step in enumerate(document["steps"], 1):
        lines.append(
            f"| {number} | {step['current']} (current) | {step['gap_before']:.5g} | - | "
            f"{_number(step['current_log_evidence'])} | {step['current_probability']:.3g} | - "
            "| - | - |"
        )
        for c in step["candidates"]:
            verification = ", ".join(f"{e:.3g}" for e in c["verification"]) or "-"
            lines.append(
                f"| {number} | {c['effect']} | {c['objective']:.5g} | {c['base_objective']:.5g} "
                f"| {_number(c['log_evidence'])} | {c['probability']:.3g} | {verification} | "
                f"{c['verdict']} | {'; '.join(c['reasons']) or '-'} |"
            )
    for number, step in enumerate(document["steps"], 1):
        control = ""
        if step["control_objective"] is not None:
            taken = "adopted" if step["control_adopted"] else "not adopted"
            control = (
                f" (the current model's effects refitted alone: Etot "
                f"{step['control_objective']:.5g}, {taken})"
            )
        lines.append(
            f"\nStep {number}: {step['added'] or 'nothing'} added, Etot "
            f"{step['gap_before']:.5g} -> {step['gap_after']:.5g}{control}; "
            f"hint: {_hint_text(step['hint'])}."
        )
    if document["unexplained"]:
        u = document["unexplained"]
        if u["located_in"] == "verification":
            crashes = "; ".join(rules.mispredicted_text(o) for o in u["verification_mispredicted"])
            opening = (
                f"The identification tests are fitted to Etot {u['gap']:.3g}, "
                f"{u['times_floor']:.3g} times the floor, within the margin, but the final model "
                f"mispredicts a crash it has not seen: {crashes} (among the identification "
                f"tests the gap is largest in {u['largest_in_identification']}). The "
                "disagreement"
            )
        else:
            opening = (
                f"A gap of Etot {u['gap']:.3g}, {u['times_floor']:.3g} times the floor, remains. It"
            )
        lines += [
            "",
            "## Unexplained",
            "",
            f"{opening} "
            f"is largest in {u['test']}, {u['phase']} ({100 * u['share']:.0f} % of it), between "
            f"{u['time_window_s'][0] * 1e3:.0f} and {u['time_window_s'][1] * 1e3:.0f} ms; the "
            f"displacement residual reaches {u['largest_displacement_residual_mm']:.1f} mm, a "
            f"straight line in time carries {100 * u['linear_trend_share']:.0f} % of it, and the "
            f"acceleration residual's dominant frequency is "
            f"{u['dominant_acceleration_residual_hz']:.0f} Hz.",
        ]
    lines += [
        "",
        "The current model and each candidate extension are compared by their evidence (the "
        "Laplace approximation of the marginal likelihood: the fit against the share of the "
        "parameters' bounds the data leave, the residuals counted as the effective independent "
        "samples of the best fit, the noise variance held between the floor and "
        f"{floor['margin']:g} times it). An effect is added only when its model is the most "
        f"probable and at least {rules.decision_odds:g} times as probable as the current one; "
        f"a model within {rules.decision_odds:g}:1 posterior odds of the one selected is not "
        "separable from it (ambiguous when an effect was added). The verification crashes do "
        "not choose: the final model must then predict each (maximum crush within its 95 % "
        f"band, record within {1e3 * rules.verification_refusal_rms_m:.0f} mm rms) and leave "
        "at most "
        f"{floor['margin']:g} times the floor, else the verdict is unexplained.",
        "",
        "## Where the gap was (baseline)",
        "",
        "| test | phase | share | RMS x [mm] | RMS v [km/h] | RMS a [g] |",
        "|---|---|---|---|---|---|",
    ]
    for row in document["where"]["rows"]:
        lines.append(
            f"| {row['test']} | {row['phase']} | {100 * row['share']:.1f} % | "
            f"{row['rms_displacement_mm']:.2f} | {row['rms_velocity_kmh']:.2f} | "
            f"{row['rms_acceleration_g']:.2f} |"
        )
    lines += [
        "",
        "## Signatures (measured against baseline; descriptive, they decide nothing)",
        "",
        "| test | energy returned (meas / model) | model tension after separation [kN] | "
        "secondary peaks (meas / model) | residual oscillation |",
        "|---|---|---|---|---|",
    ]
    for test, s in document["signatures"].items():
        lines.append(
            f"| {test} | {s['energy_returned_measured']:.3f} / "
            f"{s['energy_returned_model']:.3f} | "
            f"{s['model_tension_after_separation_kn']:.1f} | "
            f"{s['secondary_peaks_measured']} / {s['secondary_peaks_model']} | "
            f"{s['residual_oscillation_hz']:.0f} Hz "
            f"({100 * s['residual_oscillation_share']:.0f} %) |"
        )
    lines += ["", "## Notes", ""] + [f"- {note}" for note in document["notes"]]
    return "\n".join(lines) + "\n"


def write_outputs(result: DiscoveryResult, out: Path) -> dict:
    """Write discovery.json (:meth:`lpm.analysis.discover.DiscoveryResult.to_dict`),
    report.md, model.json and the figures into ``out``."""
    out = Path(out)
    document = result.to_dict()
    baseline = result.baseline
    for data in baseline.identification + baseline.verification:
        models = [("baseline", simulate_like(baseline.model, data))]
        if result.effects:
            models.append((" + ".join(result.effects), simulate_like(result.model, data)))
        plot_comparison(
            data.done.pulse,
            models,
            f"{data.name}: before and after",
            out / f"before_after_{data.name}.png",
        )
    plot_loops(result, out / "force_crush_loops.png")
    result.model.save(out / "model.json")
    atomic_write_text(out / "report.md", report_markdown(document))
    atomic_write_json(out / "discovery.json", document)
    return document
