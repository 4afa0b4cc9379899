"""What ``lpm discover`` writes: discovery.json, report.md, model.json and before/after plots."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from lpm.analysis.discover import (
    BIC_SPACING_S,
    FLOOR_MARGIN,
    MIN_SHRINK,
    SIGNIFICANCE,
    VERIFICATION_TOLERANCE,
    DiscoveryResult,
    verification_errors,
)
from lpm.fit.identify import simulate_like
from lpm.io.atomic import atomic_write_json, atomic_write_text
from lpm.reports.plots import plot_comparison, save_figure


def discovery_document(result: DiscoveryResult) -> dict:
    """The content of discovery.json."""
    baseline = result.baseline
    before = float(np.sum(baseline.per_test_errors()))
    after = result.chosen.objective if result.chosen else before
    verify_before = verification_errors(baseline, baseline.model)
    verify_after = result.chosen.verification if result.chosen else verify_before
    return {
        "effect": result.effect,
        "gap_before": before,
        "gap_after": after,
        "gap_shrink": 1.0 - after / before if before > 0 else 0.0,
        "verification_before": [
            {"test": d.name, "impact_speed_kmh": d.done.test.impact_speed_kmh, "E": e}
            for d, e in zip(baseline.verification, verify_before, strict=True)
        ],
        "verification_after": [
            {"test": d.name, "impact_speed_kmh": d.done.test.impact_speed_kmh, "E": e}
            for d, e in zip(baseline.verification, verify_after, strict=True)
        ],
        "where": result.where,
        "signatures": result.signatures,
        "floor": {
            "total": result.floor.total,
            "scheme": result.floor.scheme,
            "noise": result.floor.noise,
        },
        "candidates": [
            {
                "effect": c.effect,
                "objective": c.objective,
                "score": c.score,
                "parameters": c.parameters,
                "verification": c.verification,
                "statuses": c.fit.statuses if c.fit else [],
                "seconds": c.fit.seconds if c.fit else 0,
            }
            for c in result.candidates
        ],
        "baseline_parameters": baseline.model.parameters,
        "chosen_parameters": result.model.parameters,
        "notes": result.notes + baseline.notes,
    }


def plot_loops(result: DiscoveryResult, path: Path) -> None:
    """Force-crush loops (-m a against x): measured, baseline, chosen model."""
    tests = result.baseline.identification + result.baseline.verification
    fig, axes = plt.subplots(1, len(tests), figsize=(4.5 * len(tests), 4), squeeze=False)
    mass = result.baseline.model.mass_kg
    for ax, data in zip(axes[0], tests, strict=True):
        measured = data.done.pulse
        ax.plot(
            measured.displacement_m * 100,
            -mass * measured.acceleration_mps2 / 1e3,
            "k",
            label="measured",
        )
        models = [("baseline", result.baseline.model)]
        if result.chosen:
            models.append((result.effect, result.model))
        for name, model in models:
            sim = simulate_like(model, data)
            ax.plot(sim.displacement_m * 100, -mass * sim.acceleration_mps2 / 1e3, label=name)
        ax.set(xlabel="crush [cm]", ylabel="force -m a [kN]", title=data.name)
        ax.grid(alpha=0.3)
    axes[0, 0].legend()
    fig.tight_layout()
    save_figure(fig, path)


def report_markdown(document: dict) -> str:
    """report.md of the workflow."""
    lines = [
        "# Discovery report",
        "",
        f"**Effect: {document['effect']}.** Identification Etot {document['gap_before']:.5g} "
        f"-> {document['gap_after']:.5g} ({100 * document['gap_shrink']:.1f} % smaller).",
        "",
    ]
    for before, after in zip(
        document["verification_before"], document["verification_after"], strict=True
    ):
        lines.append(f"Verification {before['test']}: E {before['E']:.5g} -> {after['E']:.5g}")
    lines += [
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
        "## Signatures (measured against baseline)",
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
    lines += [
        "",
        "## Candidates",
        "",
        "| effect | Etot | BIC change | verification E | parameters |",
        "|---|---|---|---|---|",
    ]
    for c in document["candidates"]:
        params = ", ".join(f"{k} {v:.4g}" for k, v in c["parameters"].items())
        verification = ", ".join(f"{e:.4g}" for e in c["verification"]) or "-"
        lines.append(
            f"| {c['effect']} | {c['objective']:.5g} | {c['score']:+.1f} | "
            f"{verification} | {params} |"
        )
    lines += [
        "",
        "A candidate counts when its BIC change on the second differences of the "
        f"displacement residuals every {BIC_SPACING_S * 1e3:g} ms (white for twice-integrated "
        f"noise) is below {SIGNIFICANCE:g}, it closes at least {MIN_SHRINK * 100:.0f} % of the "
        f"gap, it predicts the verification tests no worse than {VERIFICATION_TOLERANCE:g} "
        "times the baseline "
        f"(when there are any), and the baseline is above {FLOOR_MARGIN:g} times the floor of "
        "the fit (what sensor noise and the paper's scheme would leave with the right physics).",
        "",
        "## Notes",
        "",
    ] + [f"- {note}" for note in document["notes"]]
    return "\n".join(lines) + "\n"


def write_outputs(result: DiscoveryResult, out: Path) -> dict:
    """Write discovery.json, report.md, model.json and the figures into ``out``."""
    out = Path(out)
    document = discovery_document(result)
    baseline = result.baseline
    for data in baseline.identification + baseline.verification:
        models = [("baseline", simulate_like(baseline.model, data))]
        if result.chosen:
            models.append((result.effect, simulate_like(result.model, data)))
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
