"""simulate_many side by side in one run: today's code, the code of earlier commits (``--against``,
default b4810d0 and 0e3c87e, read from git) and a plain vectorised-numpy loop, for the paper's
model and for a model with each library effect, both schemes.

    python benchmarks/bench_simulate_many.py [--population 20000] [--steps 240] [--repeats 5]
                                             [--against b4810d0,0e3c87e] [--json PATH]

For each it prints the best of the repeats in simulations a second by wall time (all the cores
the call uses) and by process time (CPU seconds of every thread together: the throughput of
one fully used core), the ratios to the earlier commits, the cost of one call at the
populations the callers use (a test's errors in the local stage: one candidate; the global
stage: tens to hundreds), and the machine's load (uptime) before and after. The
implementations are checked to agree first. Every code's calls are interleaved, round by
round; ``--json`` writes the times and loads too (benchmarks/results/simulate_many.json).
"""

from __future__ import annotations

import argparse
import importlib.util
import inspect
import json
import os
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
SPEED_KMH = 32.4
SMALL_POPULATIONS = (1, 30, 300)
TARGETS = {"paper": 1e6, "one effect": 2e5}  # simulations a second, wall time (issue 25)


def best_times(function, repeats: int) -> tuple[float, float]:
    """Smallest wall time and smallest process time of ``repeats`` calls [s]."""
    return interleaved_best_times({"": function}, repeats)[""]


def interleaved_best_times(functions: dict, repeats: int) -> dict[str, tuple[float, float]]:
    """Smallest wall and process time [s] of each function over ``repeats`` rounds, each round
    calling every function once in turn (so that a change of the machine's load falls on all)."""
    walls = {label: [] for label in functions}
    cpus = {label: [] for label in functions}
    for _ in range(repeats):
        for label, function in functions.items():
            wall, cpu = time.perf_counter(), time.process_time()
            function()
            cpus[label].append(time.process_time() - cpu)
            walls[label].append(time.perf_counter() - wall)
    return {label: (min(walls[label]), min(cpus[label])) for label in functions}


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


def load() -> str:
    """The load averages of ``uptime``."""
    return "load average " + ", ".join(f"{value:.2f}" for value in os.getloadavg())


def main() -> None:
    """Run the comparison and print the tables."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--population", type=int, default=20_000)
    parser.add_argument("--steps", type=int, default=240)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--against", default="b4810d0,0e3c87e")
    parser.add_argument("--json", help="also write the times to this file")
    args = parser.parse_args()
    before = load()
    print(f"before: {before}, {os.cpu_count()} cores")
    rng = np.random.default_rng(0)
    theta = LOWER_BOUNDS + rng.random((args.population, 18)) * (UPPER_BOUNDS - LOWER_BOUNDS)
    theta[:, 8:12] = np.sort(theta[:, 8:12].reshape(-1, 2, 2), axis=2).reshape(-1, 4)
    steps = args.steps
    earlier = {commit: earlier_simulate_many(commit) for commit in args.against.split(",")}
    takes_model = {c: "model" in inspect.signature(f).parameters for c, f in earlier.items()}
    cases = [("paper", None, theta)]
    cases += [(name, *effect_population(name, theta, rng)) for name in EFFECTS]
    rows: dict[tuple[str, str, str], tuple[float, float]] = {}
    for name, model, values in cases:
        for integrator in ("euler", "averaged"):
            given = {"integrator": integrator} | ({"model": model} if model else {})
            runs = {"today": lambda v=values, g=given: simulate_many(v, SPEED_KMH, steps, **g)}
            for commit, function in earlier.items():
                if model is None or takes_model[commit]:
                    runs[commit] = lambda v=values, g=given, f=function: f(v, SPEED_KMH, steps, **g)
            results = {label: run() for label, run in runs.items()}  # compiles first
            for label, x in results.items():
                difference = np.max(np.abs(x - results["today"]))
                if label != "today":
                    print(f"{name}, {integrator}: {label} and today differ by {difference:.2e} m")
            for label, times in interleaved_best_times(runs, args.repeats).items():
                rows[(label, name, integrator)] = times
    plain = simulate_many_numpy(theta, SPEED_KMH, steps)
    missed = np.max(np.abs(plain - simulate_many(theta, SPEED_KMH, steps)))
    print(f"paper, euler: the numpy loop and today differ by {missed:.2e} m")
    rows[("numpy loop", "paper", "euler")] = best_times(
        lambda: simulate_many_numpy(theta, SPEED_KMH, steps), max(1, args.repeats // 2)
    )

    print(f"\nP = {args.population}, {steps} steps, {SPEED_KMH} km/h; best of {args.repeats}")
    print(f"{'code, model, scheme':<44}{'wall [ms]':>10}{'sims/s wall':>13}{'sims/s CPU':>12}")
    for (label, name, integrator), (wall, cpu) in rows.items():
        print(
            f"{f'{label}, {name}, {integrator}':<44}{wall * 1e3:>10.1f}"
            f"{args.population / wall:>13.3g}{args.population / cpu:>12.3g}"
        )
    print("\nratios, today over an earlier commit (wall; CPU)")
    for (label, name, integrator), (wall, cpu) in rows.items():
        if label in earlier:
            today_wall, today_cpu = rows[("today", name, integrator)]
            print(
                f"{name}, {integrator}: {wall / today_wall:.2f}; {cpu / today_cpu:.2f} "
                f"times as fast as {label}"
            )
    print("\ntargets (wall time on this machine, at the load printed)")
    for (label, name, integrator), (wall, _) in rows.items():
        if label == "today":
            target = TARGETS["paper" if name == "paper" else "one effect"]
            rate = args.population / wall
            verdict = "met" if rate >= target else "NOT met"
            print(f"{name}, {integrator}: {rate:.3g}/s against {target:.0e}: {verdict}")

    small: dict[str, dict[str, float]] = {}
    print(f"\none call at small populations, paper's model, {steps} steps [us a call, wall]")
    for integrator in ("euler", "averaged"):
        for p in SMALL_POPULATIONS:
            calls = {
                label: lambda f=function, i=integrator, q=p: f(
                    theta[:q], SPEED_KMH, steps, integrator=i
                )
                for label, function in [("today", simulate_many), *earlier.items()]
            }
            times = interleaved_best_times(calls, max(20, args.repeats * 10))
            small[f"{integrator}, P = {p}"] = {label: wall for label, (wall, _) in times.items()}
            cells = [f"{label} {wall * 1e6:8.1f}" for label, (wall, _) in times.items()]
            print(f"{integrator:>9}, P = {p:>4}: " + "   ".join(cells))
    after = load()
    print(f"\nafter: {after}")
    if args.json:
        document = {
            "population": args.population,
            "steps": steps,
            "speed_kmh": SPEED_KMH,
            "repeats": args.repeats,
            "cores": os.cpu_count(),
            "load_before": before,
            "load_after": after,
            "best_seconds": [
                {"code": label, "model": name, "scheme": integrator, "wall": w, "cpu": c}
                for (label, name, integrator), (w, c) in rows.items()
            ],
            "small_population_call_seconds": small,
            "targets_per_second": TARGETS,
        }
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(document, indent=2) + "\n")
        print(f"written {args.json}")


if __name__ == "__main__":
    main()
