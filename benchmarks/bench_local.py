"""The Ipopt stage before issue 13's change and with it, side by side.

    python benchmarks/bench_local.py [--seeds 0] [--family 11 12 13 14] [--variants NAME ...]
                                     [--against NAME]

For the embedded virtual Taurus series (global-stage seeds ``--seeds``) and virtual in-family
series (``bench_integrator.family_case``, global-stage seed 0), the whole identification
(``lpm.fit.identify.identify``, averaged scheme) with each Ipopt stage of :data:`VARIANTS` in
one run: Etot, verification E, the Ipopt stage's converged share, iterations and wall time, and
the change of Etot when ``stage="local"`` restarts from the answer (a fixed point gains at most
0.1 %). The last lines give the quantities of the rules in ``benchmarks/PREREGISTERED_13.md``
(each variant against ``--against``, default "before": the stage before the end prior) over
the series run.
"""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import replace
from pathlib import Path

import numpy as np
from bench_integrator import family_case

from lpm.fit import residuals
from lpm.fit.identify import identify
from lpm.fit.local_stage import default_options
from lpm.io.data import DEFAULT_IDENTIFICATION, DEFAULT_VERIFICATION, default_tests
from lpm.model.compiled import compiled_function

DEFAULT = default_options("averaged")
# The stage before the end prior was adopted (damped Gauss-Newton, 500 iterations, every
# parameter free) first, "before"; then, from it, the structured secant term alone, the starts
# stopped once two agree, and the flat directions held (Gauss-Newton), also with the starts
# stopped once two agree (measured by the rule of benchmarks/PREREGISTERED_13.md written at
# 14:35; a cap of 150 iterations finished by the exact Hessian was measured at commit 34ef14d);
# then the flat directions held with the end prior of lpm.fit.prior at four weights (a last
# height doubling at Cest costs the Etot of an rms miss of 0.1, 0.3, 1 or 3 mm): at 1 mm the
# default since its rule written at 15:08 ("gauss-newton": until 2026-12-20 named "default"),
# also with the starts stopped once two agree (rule written at 16:08, failed: not adopted); last,
# today's default, that stage with the structured secant Hessian (its rule written at 13:05 on
# 2026-12-20 ran at commit 753ad72, where "gauss-newton" was "default" and "default" was
# "default, secant"); then the same stage with its starts solved over the cores (``threads``)
# and its compiled residuals found by their recipe (``compiled_function_of``) against the stage
# of commit a4fbaba, one thread and the residuals' graph built and its C generated again in
# every stage ("a4fbaba", :data:`REBUILT`), and one thread with the recipe ("one thread").
GAUSS_NEWTON = replace(DEFAULT, hessian="gauss-newton")
BEFORE = replace(GAUSS_NEWTON, hold_flat=False, end_prior_mm=None, agree_rtol=None)
VARIANTS = {
    "before": BEFORE,
    "secant": replace(BEFORE, hessian="structured-secant"),
    "agree": replace(BEFORE, agree_rtol=1e-6),
    "held flat": replace(BEFORE, hold_flat=True),
    "held flat, agree": replace(BEFORE, hold_flat=True, agree_rtol=1e-6),
    **{
        f"held flat, prior {mm:g} mm": replace(BEFORE, hold_flat=True, end_prior_mm=mm)
        for mm in (0.1, 0.3, 1.0, 3.0)
    },
    "gauss-newton": GAUSS_NEWTON,
    "gauss-newton + agree 1e-6": replace(GAUSS_NEWTON, agree_rtol=1e-6),
    "a4fbaba": replace(DEFAULT, threads=1),
    "one thread": replace(DEFAULT, threads=1),
    "default": DEFAULT,
}
# Variants whose residuals are built again in every stage, as before compiled_function_of.
REBUILT = {"a4fbaba"}

# A warm-up identification compiles (and caches) a series' code, so that no variant's time
# includes it.
WARM_UP = replace(DEFAULT, max_iter=1)


@contextmanager
def rebuilt() -> Iterator[None]:
    """The residuals built, and their C generated, in every stage (the compiled library is still
    found by its source, as before ``compiled_function_of``)."""
    found = residuals.compiled_function_of
    residuals.compiled_function_of = lambda recipe, build, flags=("-O2",): compiled_function(
        build(), flags
    )
    try:
        yield
    finally:
        residuals.compiled_function_of = found


def compare(label: str, tests: list[str], verify: list[str], seed: int) -> dict[str, tuple]:
    """Every variant on one series; prints one row each and returns (Etot, verification E,
    converged, solves, seconds, restart change %) per variant."""
    rows = {}
    identify(tests, verify, seed=seed, epochs=2, starts=0, local_options=WARM_UP)
    for name, options in VARIANTS.items():
        with rebuilt() if name in REBUILT else nullcontext():
            result = identify(tests, verify, seed=seed, local_options=options)
        etot = float(result.per_test_errors().sum())
        local = result.local_result
        converged = sum(run.converged for run in local.runs)
        iterations = sum(run.iterations for run in local.runs)
        restart = identify(
            tests, verify, stage="local", start_model=result.model, local_options=options
        )
        change = 100 * (float(restart.per_test_errors().sum()) - etot) / etot
        verification = result.verification_errors()[0]
        rows[name] = (etot, verification, converged, len(local.runs), local.seconds, change)
        print(
            f"| {label} | {name} | {etot:.6g} | {verification:.5g} | {converged}/{len(local.runs)} "
            f"| {iterations} | {local.seconds:.2f} | {change:+.3f} |",
            flush=True,
        )
    return rows


def main() -> None:
    """Print the table and the rule's quantities (each variant against the reference)."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, nargs="*", default=[0])
    parser.add_argument("--family", type=int, nargs="*", default=[11, 12, 13, 14])
    parser.add_argument(
        "--variants", nargs="*", default=list(VARIANTS), help="variants after the reference"
    )
    parser.add_argument(
        "--against", default="before", choices=list(VARIANTS), help="the reference variant"
    )
    args = parser.parse_args()
    for name in [n for n in VARIANTS if n not in [args.against, *args.variants]]:
        del VARIANTS[name]
    tests = [str(p) for p in default_tests(DEFAULT_IDENTIFICATION)]
    verify = [str(p) for p in default_tests(DEFAULT_VERIFICATION)]
    identify(tests, verify, seed=0, epochs=2, starts=0, local_options=WARM_UP)
    print(
        "| series | Ipopt stage | Etot | verification E | converged | iterations | "
        "Ipopt stage [s] | restart dEtot [%] |"
    )
    print("|---|---|---|---|---|---|---|---|")
    rows = [compare(f"embedded, seed {seed}", tests, verify, seed) for seed in args.seeds]
    with tempfile.TemporaryDirectory() as root:
        for seed in args.family:
            rows.append(compare(f"in-family {seed}", *family_case(seed, Path(root)), 0))
    old = args.against
    print()
    for new in [name for name in VARIANTS if name != old]:
        etot = np.array([r[new][0] / r[old][0] for r in rows])
        verification = np.array([r[new][1] / r[old][1] for r in rows])
        seconds = np.array([r[new][4] / r[old][4] for r in rows])
        print(
            f"{new} / {old} over {len(rows)} series: Etot ratio max {etot.max():.4f} (median "
            f"{np.median(etot):.4f}); verification ratio median {np.median(verification):.3f}, "
            f"max {verification.max():.3f}; Ipopt-stage time ratio median "
            f"{np.median(seconds):.2f}; Ipopt stage [s] median {old} "
            f"{np.median([r[old][4] for r in rows]):.2f}, {new} "
            f"{np.median([r[new][4] for r in rows]):.2f}; in all {old} "
            f"{sum(r[old][4] for r in rows):.2f}, {new} {sum(r[new][4] for r in rows):.2f}"
        )
    converged = {k: (sum(r[k][2] for r in rows), sum(r[k][3] for r in rows)) for k in VARIANTS}
    fixed = {k: sum(abs(r[k][5]) <= 0.1 for r in rows) for k in VARIANTS}
    print(
        "converged solves: "
        + ", ".join(f"{k} {c}/{n} ({100 * c / n:.0f} %)" for k, (c, n) in converged.items())
        + "; fixed points (restart gains <= 0.1 %): "
        + ", ".join(f"{k} {v}/{len(rows)}" for k, v in fixed.items())
    )


if __name__ == "__main__":
    main()
