"""Firefly, Harmony Search, the hybrid and SciPy's differential evolution at equal budgets.

    python benchmarks/bench_metaheur.py [--seeds 10] [--evals-per-dimension 2000]

For each standard function in 10 and 20 dimensions: median and spread (min - max) over the seeds
of the best value reached with the same number of evaluations, printed as a Markdown table.
Differential evolution uses popsize 15, no polishing and no early stop; its budget is rounded
down to whole generations.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.optimize import differential_evolution

import metaheur
from metaheur.testfunctions import STANDARD


def run_de(function, lb, ub, budget: int, seed: int) -> tuple[float, int]:
    """Best value and evaluations of SciPy's differential evolution within ``budget``."""
    dimension = lb.size
    popsize = 15
    generations = budget // (popsize * dimension) - 1
    result = differential_evolution(
        lambda x: function(x.T),
        list(zip(lb, ub, strict=True)),
        maxiter=generations,
        popsize=popsize,
        polish=False,
        tol=0,
        atol=0,
        seed=seed,
        vectorized=True,
        updating="deferred",
    )
    return float(result.fun), int(result.nfev)


def main() -> None:
    """Run every algorithm on every function and print the table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--evals-per-dimension", type=int, default=2000)
    args = parser.parse_args()
    methods = ("firefly", "harmony", "hybrid", "scipy DE")
    print(f"| D | function | budget | {' | '.join(methods)} |")
    print("|---|---|---|" + "---|" * len(methods))
    for dimension in (10, 20):
        for name, (function, half_width, _) in STANDARD.items():
            lb, ub = -half_width * np.ones(dimension), half_width * np.ones(dimension)
            budget = args.evals_per_dimension * dimension
            cells = []
            for method in methods:
                values = []
                for seed in range(args.seeds):
                    if method == "scipy DE":
                        values.append(run_de(function, lb, ub, budget, seed)[0])
                    else:
                        result = metaheur.minimize(
                            function,
                            lb,
                            ub,
                            method=method,
                            seed=seed,
                            max_evals=budget,
                            vectorized=True,
                        )
                        values.append(result.fun)
                cells.append(f"{np.median(values):.3g} ({min(values):.2g} - {max(values):.2g})")
            print(f"| {dimension} | {name} | {budget} | {' | '.join(cells)} |", flush=True)


if __name__ == "__main__":
    main()
