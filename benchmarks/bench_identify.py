"""The paper's method (global stage alone, 268 epochs) against the two-stage identification.

    python benchmarks/bench_identify.py [--seeds 0 1 2]

On the embedded virtual Taurus series (identification 15.5, 32.4, 48.3 km/h; verification
29.9 km/h), after one warm-up run so that compiled code is cached. Prints a Markdown table of
Etot, the verification E and wall times per seed, and the ratios.
"""

from __future__ import annotations

import argparse
import time

from lpm.fit.identify import identify
from lpm.io.data import DEFAULT_IDENTIFICATION, DEFAULT_VERIFICATION, default_tests


def main() -> None:
    """Run both methods for every seed and print the table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    tests = [str(p) for p in default_tests(DEFAULT_IDENTIFICATION)]
    verify = [str(p) for p in default_tests(DEFAULT_VERIFICATION)]
    identify(tests, verify, seed=0, epochs=5, starts=0)  # warm-up: compile and cache
    print("| seed | method | Etot | verification E | wall time [s] | Ipopt stage [s] |")
    print("|---|---|---|---|---|---|")
    for seed in args.seeds:
        rows = {}
        for stage in ("global", "both"):
            start = time.perf_counter()
            result = identify(tests, verify, seed=seed, stage=stage)
            wall = time.perf_counter() - start
            total = float(result.per_test_errors().sum())
            local = result.local_result.seconds if result.local_result else float("nan")
            rows[stage] = (total, wall)
            name = "global (paper)" if stage == "global" else "two-stage"
            print(
                f"| {seed} | {name} | {total:.4g} | {result.verification_errors()[0]:.4g} | "
                f"{wall:.2f} | {local:.2f} |",
                flush=True,
            )
        print(
            f"| {seed} | ratio two-stage / global | {rows['both'][0] / rows['global'][0]:.3g} "
            f"| | {rows['both'][1] / rows['global'][1]:.3g} | |",
            flush=True,
        )


if __name__ == "__main__":
    main()
