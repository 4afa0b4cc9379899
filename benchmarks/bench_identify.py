"""The identification, and its Ipopt stage side by side in several formulations.

    python benchmarks/bench_identify.py [--seeds 0 1 2] [--family 11 12]

Part 1, on the embedded virtual Taurus series (identification 15.5, 32.4, 48.3 km/h;
verification 29.9 km/h): the global stage alone (the paper's method, 268 epochs, with every
constraint of the Ipopt stage penalised) against the two-stage identification, per seed: Etot,
verification E, wall times, the Ipopt stage's converged share.

Part 2, the Ipopt stage alone from the same stage-1 starts (the best and two distinct fireflies
of seed 0), on the embedded series and on virtual in-family series (the paper's values
perturbed by up to 20 %, seeds ``--family``), for each formulation of
:data:`FORMULATIONS`: the share of solves that met Ipopt's strict tolerance, the best Etot
(exact model) and the time of the three refinements, after a warm-up solve so that compiled
code is cached.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from lpm.fit.global_stage import run_global
from lpm.fit.identify import build_problem, identify, load_tests
from lpm.fit.local_stage import LocalOptions, LocalSolver, distinct_starts
from lpm.io.data import DEFAULT_IDENTIFICATION, DEFAULT_VERIFICATION, default_tests
from lpm.io.reader import ReadOptions
from lpm.model.parameters import LOWER_BOUNDS, PAPER_VALUES, UPPER_BOUNDS
from lpm.model.vehicle import VehicleModel
from lpm.signal.preprocess import PreprocessOptions
from lpm.synth import VirtualTestSpec, write_virtual_test

SPEEDS = (15.5, 32.4, 48.3)
FORMULATIONS = {
    "default (damped Gauss-Newton, 60 iterations, acceptable_* stop)": LocalOptions(),
    "strict tolerance only, Etot(start) = 1, 100 iterations": LocalOptions(
        max_iter=100, scale_objective=True, stagnation=False
    ),
    "strict, Etot(start) = 1, no damping, 100 iterations": LocalOptions(
        max_iter=100, scale_objective=True, stagnation=False, damping=0.0
    ),
    "strict, Etot(start) = 1, widths 3e-2, 1e-2 (step-sized), 100 iterations": LocalOptions(
        smoothing_steps_m=(3e-2, 1e-2), max_iter=100, scale_objective=True, stagnation=False
    ),
    "exact Hessian (second-order terms), strict tolerance, 300 iterations": LocalOptions(
        hessian="exact", max_iter=300, stagnation=False
    ),
}


def family_series(seed: int, root: Path) -> list[str]:
    """A virtual in-family three-speed series: the paper's values perturbed by up to 20 %."""
    rng = np.random.default_rng(seed)
    theta = np.clip(
        PAPER_VALUES * rng.uniform(0.8, 1.2, PAPER_VALUES.size), LOWER_BOUNDS, 0.98 * UPPER_BOUNDS
    )
    theta[0:4] = np.sort(theta[0:4])
    truth = VehicleModel(theta=theta, name=f"family{seed}")
    return [
        str(write_virtual_test(VirtualTestSpec(truth, s), root / f"f{seed}_{s}", seed=seed))
        for s in SPEEDS
    ]


def compare_local(label: str, paths: list[str]) -> None:
    """Every formulation from the same three stage-1 starts."""
    options = PreprocessOptions(dt_s=1.25e-3)
    problem, _ = build_problem(load_tests(paths, options, "identified", ReadOptions()), 1.25e-3)
    found = run_global(problem, seed=0, constraints=problem.physics)
    starts = distinct_starts(found.population, 3)
    for name, local_options in FORMULATIONS.items():
        solver = LocalSolver(problem, local_options)
        solver.solve(starts[0])  # warm-up
        started = time.perf_counter()
        runs = [solver.solve(start) for start in starts]
        seconds = time.perf_counter() - started
        converged = sum(run.converged for run in runs)
        best = min(run.objective for run in runs)
        statuses = sorted({run.statuses[-1] for run in runs})
        print(
            f"| {label} | {name} | {converged}/{len(runs)} | {best:.5g} | {seconds:.2f} | "
            f"{', '.join(statuses)} |",
            flush=True,
        )


def main() -> None:
    """Run both parts and print the tables."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--family", type=int, nargs="*", default=[11, 12])
    args = parser.parse_args()
    tests = [str(p) for p in default_tests(DEFAULT_IDENTIFICATION)]
    verify = [str(p) for p in default_tests(DEFAULT_VERIFICATION)]
    identify(tests, verify, seed=0, epochs=5, starts=0)  # warm-up: compile and cache
    print("| seed | method | Etot | verification E | wall time [s] | Ipopt stage [s] | converged |")
    print("|---|---|---|---|---|---|---|")
    for seed in args.seeds:
        rows = {}
        for stage in ("global", "both"):
            start = time.perf_counter()
            result = identify(tests, verify, seed=seed, stage=stage)
            wall = time.perf_counter() - start
            total = float(result.per_test_errors().sum())
            local = result.local_result
            seconds = local.seconds if local else float("nan")
            share = f"{sum(r.converged for r in local.runs)}/{len(local.runs)}" if local else ""
            rows[stage] = (total, wall)
            name = "global alone" if stage == "global" else "two-stage"
            print(
                f"| {seed} | {name} | {total:.4g} | {result.verification_errors()[0]:.4g} | "
                f"{wall:.2f} | {seconds:.2f} | {share} |",
                flush=True,
            )
        print(
            f"| {seed} | ratio two-stage / global | {rows['both'][0] / rows['global'][0]:.3g} "
            f"| | {rows['both'][1] / rows['global'][1]:.3g} | | |",
            flush=True,
        )
    print()
    print("| series | Ipopt formulation | converged | best Etot | seconds (3 starts) | status |")
    print("|---|---|---|---|---|---|")
    compare_local("embedded", tests)
    with tempfile.TemporaryDirectory() as root:
        for seed in args.family:
            compare_local(f"in-family {seed}", family_series(seed, Path(root)))


if __name__ == "__main__":
    main()
