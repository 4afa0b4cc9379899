"""simulate_many against a plain vectorised-numpy forward-Euler loop, side by side in one run.

    python benchmarks/bench_simulate_many.py [--population 10000] [--steps 200] [--repeats 5]

Prints the best of the repeats for each and their ratio, and checks that they agree.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from numpy_reference import simulate_many_numpy

from lpm.model.fastsim import simulate_many
from lpm.model.parameters import LOWER_BOUNDS, UPPER_BOUNDS


def best_time(function, repeats: int) -> float:
    """Smallest wall time of ``repeats`` calls [s]."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    """Run the comparison and print a table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--population", type=int, default=10_000)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    theta = LOWER_BOUNDS + rng.random((args.population, 18)) * (UPPER_BOUNDS - LOWER_BOUNDS)
    theta[:, 8:12] = np.sort(theta[:, 8:12].reshape(-1, 2, 2), axis=2).reshape(-1, 4)
    simulate_many(theta[:10], 32.4, 10)  # compile or load the cached library first
    fast = best_time(lambda: simulate_many(theta, 32.4, args.steps), args.repeats)
    plain = best_time(
        lambda: simulate_many_numpy(theta, 32.4, args.steps), max(1, args.repeats // 2)
    )
    agree = np.max(
        np.abs(
            simulate_many(theta, 32.4, args.steps) - simulate_many_numpy(theta, 32.4, args.steps)
        )
    )
    rate = args.population / fast
    print(f"P = {args.population}, {args.steps} steps")
    print(f"{'implementation':<28}{'time [ms]':>12}{'simulations/s':>16}")
    print(f"{'numpy vectorised loop':<28}{plain * 1e3:>12.1f}{args.population / plain:>16.3g}")
    print(f"{'lpm.simulate_many':<28}{fast * 1e3:>12.1f}{rate:>16.3g}")
    print(f"speed-up {plain / fast:.1f}x; largest difference {agree:.2e} m")


if __name__ == "__main__":
    main()
