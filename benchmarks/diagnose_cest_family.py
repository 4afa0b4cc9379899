"""Why clean virtual series look as if they held an effect: Cest held at the measured crushes.

    python benchmarks/diagnose_cest_family.py [--out benchmarks/results/cest_family]

The model's crush breakpoints at an impact speed are p1..p4 times Cest(v0), and Cest(v0) is the
last knot of both curves (Eq. 4-7). The paper fits Cest through the measured maximum crushes
(Eq. 7) and holds it there (lpm's default, ``--cest measured``). A car of the model's own
family whose breakpoints scale with another Cest (the synthesiser's car: the paper's Cest,
which its crashes do not reach exactly) is then outside the identified family, however its 18
parameters are chosen: the breakpoints at the three speeds cannot all be matched.

For the three 5 kHz series of ``tests/test_discover_verdicts.py`` (the paper's car at 15.5,
32.4 and 48.3 km/h, verification at 29.9 km/h: clean, hidden unloading, hidden rate-sensitive
crush) and the embedded series (the same car with a hidden unloading, 8 kHz) this runs
``discover`` three ways: Cest held at the curve through the measured crushes (the default),
identified (``cest="identified"``), and held at the synthesiser's own Cest
(``lpm.fit.identify.fit_cest`` replaced for the run). It writes the ratio of the baseline's
Cest to the synthesiser's at each speed, the baseline's Etot against its floor, the verdict,
the effects, the confidence and how many of the baseline's Ipopt solves and of the refits
converged at Ipopt's tolerance. The third way is a diagnosis, not a fit: the synthesiser's
Cest shows what the model family could reach, and is never an answer.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import tempfile
import time
from pathlib import Path
from unittest import mock

import numpy as np

from lpm.analysis.discover import discover
from lpm.io.data import DEFAULT_IDENTIFICATION, DEFAULT_VERIFICATION, default_tests
from lpm.model.vehicle import paper_model
from lpm.synth import RateSensitivity, SensorNoise, Unloading, write_series

IDENTIFICATION_KMH = (15.5, 32.4, 48.3)
VERIFICATION_KMH = 29.9
SERIES = {
    "clean": (261, {}),
    "unloading": (262, {"unloading": Unloading(stiffness_factor=5.0)}),
    "rate_sensitive_crush": (263, {"rate_sensitivity": RateSensitivity(gain=0.5, exponent_q=10.0)}),
}


def series(root: Path, seed: int, hidden: dict) -> list[str]:
    """The series of tests/test_discover_verdicts.py (identification speeds, then verification)."""
    noise = SensorNoise(noise_g=0.15, ringing_g=2.0, ringing_hz=700.0)
    speeds = (*IDENTIFICATION_KMH, VERIFICATION_KMH)
    return write_series(
        root, speeds, seed, sample_rate_hz=5000.0, record_s=0.15, noise=noise, **hidden
    )


ARMS = ("held at the measured crushes", "identified", "held at the synthesiser's")


def run(paths: list[str], arm: str) -> dict:
    """One discover run with Cest as ``arm`` says, and what it found."""
    started = time.perf_counter()
    rule = "identified" if arm == ARMS[1] else "measured"
    with contextlib.ExitStack() as patches:
        if arm == ARMS[2]:
            truth = paper_model().cest
            patches.enter_context(
                mock.patch(
                    "lpm.fit.identify.fit_cest",
                    lambda speeds, crushes: (truth, "the synthesiser's"),
                )
            )
        found = discover(paths[:3], paths[3:], seed=0, cest=rule)
    baseline = float(np.sum(found.baseline.per_test_errors()))
    runs = found.baseline.local_result.runs
    cest = found.baseline.model.cest
    return {
        "cest": arm,
        "cest_over_synthesiser": [
            float(cest(v) / paper_model().cest(v)) for v in (*IDENTIFICATION_KMH, VERIFICATION_KMH)
        ],
        "baseline_etot": baseline,
        "floor_etot": float(found.floor.total),
        "baseline_over_floor": baseline / float(found.floor.total),
        "verdict": found.verdict,
        "effects": list(found.model.effect_names),
        "confidence": found.confidence,
        "baseline_converged": f"{sum(r.converged for r in runs)} of {len(runs)}",
        "refits_converged": found.refits_converged,
        "seconds": time.perf_counter() - started,
    }


def table(rows: list[dict]) -> str:
    """The results as a Markdown table."""
    lines = [
        "| series | Cest | Cest / synthesiser's at 15.5, 32.4, 48.3, 29.9 km/h | baseline / floor "
        "| verdict | effects | confidence | baseline's Ipopt solves converged "
        "| refits converged |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        ratios = ", ".join(f"{r:.3f}" for r in row["cest_over_synthesiser"])
        confidence = row["confidence"]
        lines.append(
            f"| {row['series']} | {row['cest']} | {ratios} | {row['baseline_over_floor']:.3g} "
            f"| {row['verdict']} | {', '.join(row['effects']) or '-'} "
            f"| {'-' if confidence is None else f'{confidence:.3g}'} "
            f"| {row['baseline_converged']} | {row['refits_converged']:.0%} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/cest_family"))
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as root:
        series = {
            name: series(Path(root) / name, seed, hidden) for name, (seed, hidden) in SERIES.items()
        }
        embedded = default_tests((*DEFAULT_IDENTIFICATION, *DEFAULT_VERIFICATION))
        series["embedded (hidden unloading, 8 kHz)"] = [str(p) for p in embedded]
        for name, paths in series.items():
            for arm in ARMS:
                row = {"series": name, **run(paths, arm)}
                rows.append(row)
                print(json.dumps(row))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")
    markdown = table(rows)
    args.out.with_suffix(".md").write_text(markdown, encoding="utf-8")
    print(markdown)


if __name__ == "__main__":
    main()
