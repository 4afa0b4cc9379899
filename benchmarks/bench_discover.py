"""How often ``lpm discover`` names the hidden effect on random virtual vehicles.

    python benchmarks/bench_discover.py [--seeds 1 2 3]

For each seed, a random in-family vehicle (the paper's values times U(0.8, 1.2), kept inside
the Table 1 bounds, spring kept non-decreasing) is crashed at 15.5, 32.4 and 48.3 km/h
(identification) and 29.9 km/h (verification), with unloading hidden, with a second mass
hidden, and clean. Prints the effect found, the gap and the verification E before and after as
a Markdown table, then the share of correct answers. About 40 s a case.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from lpm.discover import discover, verification_errors
from lpm.parameters import LOWER_BOUNDS, PAPER_VALUES, UPPER_BOUNDS
from lpm.synth import SecondMass, Unloading, VirtualTestSpec, write_virtual_test
from lpm.vehicle import VehicleModel

SPEEDS = (15.5, 32.4, 48.3)
VERIFY = 29.9


def random_case(seed: int, hidden: str) -> tuple[VehicleModel, dict]:
    """A random vehicle and the hidden effect's settings for one seed."""
    rng = np.random.default_rng(seed)
    theta = PAPER_VALUES * rng.uniform(0.8, 1.2, PAPER_VALUES.size)
    theta = np.clip(theta, LOWER_BOUNDS, 0.98 * UPPER_BOUNDS)  # in family: inside Table 1
    theta[0:4] = np.sort(theta[0:4])
    effects = {
        "unloading_hysteresis": {"unloading": Unloading(float(rng.uniform(3, 10)))},
        "second_mass": {
            "second_mass": SecondMass(
                mass_fraction=float(rng.uniform(0.1, 0.25)),
                mount_stiffness_npm=float(rng.uniform(1e5, 5e5)),
                gap_m=float(rng.uniform(0.1, 0.2)),
            )
        },
        "none": {},
    }
    return VehicleModel(theta), effects[hidden]


def main() -> None:
    """Run every case and print the table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    args = parser.parse_args()
    print("| hidden | seed | found | gap before | gap after | verification before | after |")
    print("|---|---|---|---|---|---|---|")
    correct = 0
    cases = [(h, s) for h in ("unloading_hysteresis", "second_mass", "none") for s in args.seeds]
    for hidden, seed in cases:
        truth, settings = random_case(seed, hidden)
        with tempfile.TemporaryDirectory() as root:
            paths = {
                v: str(
                    write_virtual_test(
                        VirtualTestSpec(truth, v, **settings),
                        Path(root) / f"t{v}",
                        seed=seed + int(v * 10),
                    )
                )
                for v in (*SPEEDS, VERIFY)
            }
            result = discover([paths[v] for v in SPEEDS], [paths[VERIFY]], seed=seed)
        before = float(np.sum(result.baseline.per_test_errors()))
        after = result.chosen.objective if result.chosen else before
        v_before = verification_errors(result.baseline, result.baseline.model)[0]
        v_after = result.chosen.verification[0] if result.chosen else v_before
        correct += result.effect == hidden
        print(
            f"| {hidden} | {seed} | {result.effect} | {before:.4g} | {after:.4g} | "
            f"{v_before:.4g} | {v_after:.4g} |",
            flush=True,
        )
    print(f"\n{correct} of {len(cases)} correct")


if __name__ == "__main__":
    main()
