"""The identified model's scheme: the paper's forward Euler against the averaged scheme.

    python benchmarks/bench_integrator.py [--seeds 0] [--family 11 12 13 14]

For the embedded virtual Taurus series (identification 15.5, 32.4, 48.3 km/h, verification
29.9 km/h; global-stage seeds ``--seeds``) and virtual in-family series (the paper's values
perturbed by up to 20 %, seeds ``--family``, verified at 29.9 km/h, global-stage seed 0), the
whole identification (``lpm.fit.identify.identify``) with each integrator at its default
settings, side by side in one run: Etot, verification E, the Ipopt stage's converged share and
wall time, and whether the answer is a fixed point of its own Ipopt stage (a restart from it
with ``stage="local"``: Etot change in %).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from lpm.fit.identify import identify
from lpm.io.data import DEFAULT_IDENTIFICATION, DEFAULT_VERIFICATION, default_tests
from lpm.model.parameters import LOWER_BOUNDS, PAPER_VALUES, UPPER_BOUNDS
from lpm.model.vehicle import VehicleModel
from lpm.synth import VirtualTestSpec, write_virtual_test

SPEEDS = (15.5, 32.4, 48.3)
VERIFICATION_KMH = 29.9
INTEGRATORS = ("euler", "averaged")


def family_case(seed: int, root: Path) -> tuple[list[str], list[str]]:
    """A virtual in-family series and its verification test (the paper's values perturbed by
    up to 20 %; the same rule as ``bench_identify.family_series``)."""
    rng = np.random.default_rng(seed)
    theta = np.clip(
        PAPER_VALUES * rng.uniform(0.8, 1.2, PAPER_VALUES.size), LOWER_BOUNDS, 0.98 * UPPER_BOUNDS
    )
    theta[0:4] = np.sort(theta[0:4])
    truth = VehicleModel(theta=theta, name=f"family{seed}")

    def write(speed: float) -> str:
        spec = VirtualTestSpec(truth, speed)
        return str(write_virtual_test(spec, root / f"f{seed}_{speed}", seed=seed))

    return [write(s) for s in SPEEDS], [write(VERIFICATION_KMH)]


def compare(label: str, tests: list[str], verify: list[str], seed: int) -> dict[str, tuple]:
    """Both integrators on one series; prints one row each."""
    rows = {}
    for integrator in INTEGRATORS:
        result = identify(tests, verify, seed=seed, integrator=integrator)
        etot = float(result.per_test_errors().sum())
        local = result.local_result
        share = sum(run.converged for run in local.runs)
        restart = identify(
            tests, verify, stage="local", start_model=result.model, integrator=integrator
        )
        change = 100 * (float(restart.per_test_errors().sum()) - etot) / etot
        rows[integrator] = (etot, result.verification_errors()[0], share, local.seconds)
        print(
            f"| {label} | {integrator} | {etot:.6g} | {rows[integrator][1]:.5g} | "
            f"{share}/{len(local.runs)} | {local.seconds:.2f} | {change:+.3f} |",
            flush=True,
        )
    return rows


def main() -> None:
    """Print the table and the ratios averaged / euler."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, nargs="*", default=[0])
    parser.add_argument("--family", type=int, nargs="*", default=[11, 12, 13, 14])
    args = parser.parse_args()
    tests = [str(p) for p in default_tests(DEFAULT_IDENTIFICATION)]
    verify = [str(p) for p in default_tests(DEFAULT_VERIFICATION)]
    for integrator in INTEGRATORS:  # warm-up: compile and cache
        identify(tests, verify, seed=0, epochs=2, starts=0, integrator=integrator)
    print(
        "| series | integrator | Etot | verification E | converged | Ipopt stage [s] | "
        "restart dEtot [%] |"
    )
    print("|---|---|---|---|---|---|---|")
    all_rows = []
    for seed in args.seeds:
        all_rows.append(compare(f"embedded, seed {seed}", tests, verify, seed))
    with tempfile.TemporaryDirectory() as root:
        for seed in args.family:
            all_rows.append(compare(f"in-family {seed}", *family_case(seed, Path(root)), 0))
    ratios = np.array([[r["averaged"][i] / r["euler"][i] for i in (0, 1, 3)] for r in all_rows])
    converged = [sum(r[k][2] for r in all_rows) for k in INTEGRATORS]
    print()
    print(
        f"averaged / euler over {len(all_rows)} series: Etot ratio median "
        f"{np.median(ratios[:, 0]):.3f} (max {ratios[:, 0].max():.3f}), verification ratio "
        f"median {np.median(ratios[:, 1]):.3f} (max {ratios[:, 1].max():.3f}), Ipopt-stage time "
        f"ratio median {np.median(ratios[:, 2]):.2f}; converged solves: euler {converged[0]}, "
        f"averaged {converged[1]} of {3 * len(all_rows)}"
    )


if __name__ == "__main__":
    main()
