"""simulate_many side by side in one run: a plain vectorised-numpy loop, the code of an earlier
commit (``--against``, default b4810d0, read from git) and today's, for the paper's model, and
today's for a model with each library effect.

    python benchmarks/bench_simulate_many.py [--population 20000] [--steps 240] [--repeats 5]
                                             [--against COMMIT]

Prints the best of the repeats for each, simulations a second and the ratios, and checks that
the implementations agree.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from numpy_reference import simulate_many_numpy

from lpm.model.effects import EFFECTS
from lpm.model.fastsim import simulate_many
from lpm.model.parameters import LOWER_BOUNDS, UPPER_BOUNDS
from lpm.model.vehicle import paper_model

ROOT = Path(__file__).resolve().parent.parent


def best_time(function, repeats: int) -> float:
    """Smallest wall time of ``repeats`` calls [s]."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def earlier_simulate_many(commit: str):
    """``simulate_many`` of ``lpm/model/fastsim.py`` as it was at ``commit`` (its own module,
    importing today's other modules)."""
    source = subprocess.run(
        ["git", "show", f"{commit}:lpm/model/fastsim.py"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    path = Path(tempfile.mkdtemp()) / f"fastsim_{commit}.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.simulate_many


def effect_population(name: str, theta: np.ndarray, rng: np.random.Generator):
    """The paper's model with one effect, and candidates with the effect's parameters spread
    over its start ranges."""
    effect = EFFECTS[name]
    model = paper_model().with_effects((effect,), effect.defaults())
    ranges = effect.start_ranges(0.5)
    lower, upper = np.array([ranges[p.name] for p in effect.parameters], dtype=float).T
    spread = lower + rng.random((theta.shape[0], lower.size)) * (upper - lower)
    return model, np.hstack([theta, spread])


def main() -> None:
    """Run the comparison and print a table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--population", type=int, default=20_000)
    parser.add_argument("--steps", type=int, default=240)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--against", default="b4810d0")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    theta = LOWER_BOUNDS + rng.random((args.population, 18)) * (UPPER_BOUNDS - LOWER_BOUNDS)
    theta[:, 8:12] = np.sort(theta[:, 8:12].reshape(-1, 2, 2), axis=2).reshape(-1, 4)
    speed, steps = 32.4, args.steps
    earlier = earlier_simulate_many(args.against)
    rows = {}
    for integrator in ("euler", "averaged"):
        old = lambda i=integrator: earlier(theta, speed, steps, integrator=i)  # noqa: E731
        new = lambda i=integrator: simulate_many(theta, speed, steps, integrator=i)  # noqa: E731
        old(), new()  # compile or load the cached libraries first
        agree = np.max(np.abs(old() - new()))
        rows[f"{args.against}, paper, {integrator}"] = best_time(old, args.repeats)
        rows[f"today, paper, {integrator}"] = best_time(new, args.repeats)
        print(f"paper's model, {integrator}: largest difference {agree:.2e} m")
    plain = simulate_many_numpy(theta, speed, steps)
    missed = np.max(np.abs(plain - simulate_many(theta, speed, steps)))
    print(f"numpy loop against today: largest difference {missed:.2e} m")
    rows["numpy vectorised loop, paper, euler"] = best_time(
        lambda: simulate_many_numpy(theta, speed, steps), max(1, args.repeats // 2)
    )
    for name in EFFECTS:
        model, values = effect_population(name, theta, rng)
        for integrator in ("euler", "averaged"):
            def run(m=model, v=values, i=integrator):
                return simulate_many(v, speed, steps, model=m, integrator=i)

            run()
            rows[f"today, {name}, {integrator}"] = best_time(run, args.repeats)
    print(f"\nP = {args.population}, {steps} steps, {speed} km/h")
    print(f"{'implementation, model, scheme':<48}{'time [ms]':>11}{'simulations/s':>15}")
    for label, seconds in rows.items():
        print(f"{label:<48}{seconds * 1e3:>11.1f}{args.population / seconds:>15.3g}")
    for integrator in ("euler", "averaged"):
        ratio = rows[f"{args.against}, paper, {integrator}"] / rows[f"today, paper, {integrator}"]
        print(f"paper's model, {integrator}: today {ratio:.2f} times as fast as {args.against}")


if __name__ == "__main__":
    main()
