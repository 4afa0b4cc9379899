"""The validation page's figures and tables, re-made from result files at each docs build.

    python docs/figures.py [--results benchmarks/results] [--out docs/_generated/validation]

Reads the JSON files the benchmarks write into ``benchmarks/results/`` (``bench_coverage.py
--results``) and the ``result.json`` of the identification that ``docs/generate.py`` ran, and
writes ``OUT/summary.md`` (included by ``docs/validation.md``) with its figures. Nothing here
is typed in by hand: a number on the page is one of those files' numbers.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent

METRIC_WORDS = {
    "max_crush_m": "maximum crush",
    "time_of_max_crush_s": "time of maximum crush",
    "peak_deceleration_g": "peak deceleration",
    "esw_g": "equivalent square wave",
    "olc_g": "occupant load criterion",
    "restitution": "restitution",
    "rebound_speed_kmh": "rebound speed",
    "delta_v_kmh": "velocity change",
}


def coverage_section(path: Path, out: Path) -> list[str]:
    """A figure of the standardised errors and a table of one ``bench_coverage`` result."""
    from lpm.reports.plots import plt, save_figure

    record = json.loads(path.read_text(encoding="utf-8"))
    metrics = record["metrics"]
    names = list(metrics)
    fig, ax = plt.subplots(figsize=(10, 4.5))
    for j, name in enumerate(names):
        z = metrics[name]["standardised_error"]
        offsets = [-0.25 + 0.5 * i / max(len(z) - 1, 1) for i in range(len(z))]
        ax.plot([j + o for o in offsets], z, "o", ms=4, alpha=0.7)
    ax.axhspan(-1, 1, color="C0", alpha=0.12, label="inside the 95 % band")
    ax.set_xticks(range(len(names)), [METRIC_WORDS.get(n, n) for n in names], rotation=20)
    ax.set_ylabel("held-out error / band half-width\non that side [-]")
    ax.set_ylim(-4, 4)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    speeds = "/".join(f"{v:g}" for v in record["held_out_speeds_kmh"])
    ax.set_title(
        f"Prediction bands on {record['series']} virtual vehicles of family "
        f"'{record['family']}',\neach predicted at {speeds} km/h from three other crashes of it"
    )
    fig.tight_layout()
    figure = out / f"{path.stem}.png"
    save_figure(fig, figure)
    lines = [
        f"### Prediction bands: family `{record['family']}`",
        "",
        f"From `benchmarks/results/{path.name}` (`bench_coverage.py --family {record['family']} "
        f"--series {record['series']} --noise {record['noise']}`). Pooled coverage "
        f"{100 * record['pooled_coverage']:.0f} %.",
        "",
        "| metric | coverage of the held-out crash | coverage of the true value "
        "| median abs. error / half width | median half width / prediction |",
        "|---|---|---|---|---|",
    ]
    for name in names:
        m = metrics[name]
        lines.append(
            f"| {METRIC_WORDS.get(name, name)} | {100 * m['coverage']:.0f} % "
            f"| {100 * m['coverage_of_true_value']:.0f} % "
            f"| {m['median_abs_error_over_half_width']:.2f} "
            f"| {100 * m['median_half_width_over_prediction']:.1f} % |"
        )
    image = f"/_generated/validation/{figure.name}"
    lines += ["", f"![Coverage, family {record['family']}]({image})", ""]
    return lines


def identification_section(path: Path, out: Path) -> list[str]:
    """The identification of the embedded series: errors, and the barrier force check."""
    from lpm.reports.plots import plt, save_figure

    result = json.loads(path.read_text(encoding="utf-8"))
    barrier = result["barrier_force"]
    tests = list(barrier)
    fig, ax = plt.subplots(figsize=(8, 4))
    measured = [barrier[t]["peak_measured_n"] / 1e3 for t in tests]
    model = [barrier[t]["peak_model_n"] / 1e3 for t in tests]
    xs = range(len(tests))
    ax.bar([x - 0.2 for x in xs], measured, 0.4, label="barrier load cells (CFC60)", color="0.4")
    ax.bar([x + 0.2 for x in xs], model, 0.4, label="model c x' + k x (CFC60)", color="C3")
    ax.set_xticks(list(xs), tests)
    ax.set_ylabel("peak barrier force [kN]")
    ax.set_title("Peak barrier force: measured against the identified model")
    ax.set_ylim(0, None)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    fig.tight_layout()
    figure = out / "identify_barrier_peaks.png"
    save_figure(fig, figure)
    verification = ", ".join(
        f"{v['test']} ({v['impact_speed_kmh']:g} km/h) E {v['E']:.5g}"
        for v in result["verification"]
    )
    lines = [
        "### Identification of the embedded series",
        "",
        "From the `result.json` of `lpm identify --out id`, run at this build: Etot "
        f"{result['objective']['total']:.5g} over the identification tests; "
        f"verification {verification}.",
        "",
        "| test | peak barrier force measured [kN] | model [kN] | peak error | NRMSE |",
        "|---|---|---|---|---|",
    ]
    for t in tests:
        b = barrier[t]
        lines.append(
            f"| {t} | {b['peak_measured_n'] / 1e3:.0f} | {b['peak_model_n'] / 1e3:.0f} "
            f"| {100 * b['peak_error']:+.1f} % | {b['nrmse']:.3f} |"
        )
    lines += ["", f"![Peak barrier force](/_generated/validation/{figure.name})", ""]
    return lines


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results")
    parser.add_argument("--out", type=Path, default=DOCS / "_generated" / "validation")
    options = parser.parse_args(argv)
    os.environ.setdefault("MPLBACKEND", "Agg")
    out = options.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    lines = ["## Re-made at this build", ""]
    identified = DOCS / "_generated" / "identify" / "run" / "result.json"
    if identified.is_file():
        lines += identification_section(identified, out)
    for path in sorted(options.results.glob("coverage_*.json")):
        lines += coverage_section(path, out)
    (out / "summary.md").write_text("\n".join(lines), encoding="utf-8")
    print(f"validation: {len(lines)} lines into {out / 'summary.md'}")


if __name__ == "__main__":
    main()
