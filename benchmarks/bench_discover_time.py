"""Wall time of ``lpm discover`` on the embedded series, or on a virtual series with a hidden
effect, for one or several source trees side by side.

    python benchmarks/bench_discover_time.py [--repeats 3] [--workers 1 2] [--tree DIR ...]
                                             [--hidden KIND --seed N]

Runs the command as a user would (``python -m lpm.cli discover``, outputs into a temporary
folder) in a fresh process per run, with each ``--tree`` (a checkout of the project, default
this one) first on the module path, so an old and a new version are timed in one run: once per
tree to compile and cache the generated C code, then ``--repeats`` rounds, each running every
tree and ``--workers`` count in turn (the machine is shared: interleaving spreads its load over
all of them alike). Prints a Markdown table of the wall time, the CPU time of the run's
processes and the load average of the machine when each run ended, then the median wall time
per tree and workers count. With ``--hidden``, the series is the ``paper`` family's case of
``benchmarks/bench_discover.py`` for that hidden kind and ``--seed`` (three identification
tests and one verification test, written once by the :mod:`lpm.synth` this benchmark imports),
discovered with that seed, as that benchmark does.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _children_cpu_s() -> float:
    used = resource.getrusage(resource.RUSAGE_CHILDREN)
    return used.ru_utime + used.ru_stime


def _environment(tree: Path) -> dict[str, str]:
    """The environment of a run: ``tree`` first on the module path (the run's working folder
    is a temporary one, so that ``python -m`` does not put the current folder before it)."""
    return {**os.environ, "PYTHONPATH": str(tree)}


def package_file(tree: Path) -> str:
    """The ``lpm/__init__.py`` a run with ``tree`` imports (checked before timing)."""
    with tempfile.TemporaryDirectory() as root:
        done = subprocess.run(
            [sys.executable, "-c", "import lpm; print(lpm.__file__)"],
            env=_environment(tree),
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        )
    return done.stdout.strip()


def checked_trees(given: list[Path] | None) -> list[Path]:
    """The trees to time (default this checkout), each checked to import its own lpm."""
    trees = [tree.resolve() for tree in given or [ROOT]]
    for tree in trees:
        imported = package_file(tree)
        if not Path(imported).is_relative_to(tree):
            raise SystemExit(f"a run with {tree} imports {imported}, not that tree's lpm")
    return trees


def virtual_series(hidden: str, seed: int, folder: Path) -> list[str]:
    """The arguments of ``lpm discover`` on bench_discover's ``paper`` case (``hidden``,
    ``seed``), its tests written into ``folder``: the identification tests, ``--verify`` and
    ``--seed``."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_discover import FAMILIES, random_case

    from lpm.synth import VirtualTestSpec, write_virtual_test

    speeds, verify = FAMILIES["paper"]["speeds"], FAMILIES["paper"]["verify"]
    truth, settings = random_case(seed, hidden, "paper")
    paths = {
        v: str(
            write_virtual_test(
                VirtualTestSpec(truth, v, **settings), folder / f"t{v}", seed=seed + int(v * 10)
            )
        )
        for v in (*speeds, verify)
    }
    return [*(paths[v] for v in speeds), "--verify", paths[verify], "--seed", str(seed)]


def run_once(tree: Path, workers: int, series: list[str]) -> tuple[float, float]:
    """Wall and CPU seconds of one ``lpm discover --workers N`` with ``tree``'s lpm, on the
    ``series`` arguments (none: the embedded series)."""
    with tempfile.TemporaryDirectory() as root:
        argv = [sys.executable, "-m", "lpm.cli", "discover", *series]
        argv += ["--out", str(Path(root) / "out"), "--workers", str(workers)]
        started, cpu = time.perf_counter(), _children_cpu_s()
        done = subprocess.run(
            argv, env=_environment(tree), cwd=root, capture_output=True, text=True, check=False
        )
        wall = time.perf_counter() - started
        if done.returncode != 0:
            raise SystemExit(f"lpm discover ({tree}) failed:\n{done.stderr[-2000:]}")
        return wall, _children_cpu_s() - cpu


def main() -> None:
    """Read the options, write the virtual series if one is asked, and time the trees."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workers", type=int, nargs="+", default=[1])
    parser.add_argument("--tree", type=Path, action="append", help="a checkout (default: this)")
    parser.add_argument("--hidden", help="a hidden kind of bench_discover's paper family")
    parser.add_argument("--seed", type=int, default=1, help="its case's seed (default 1)")
    args = parser.parse_args()
    trees = checked_trees(args.tree)
    with tempfile.TemporaryDirectory() as folder:
        series = virtual_series(args.hidden, args.seed, Path(folder)) if args.hidden else []
        timed(trees, args.workers, args.repeats, series)


def timed(trees: list[Path], workers_counts: list[int], repeats: int, series: list[str]) -> None:
    """Warm up every tree, then time every tree and workers count, interleaved; print the
    table and the medians."""
    for tree in trees:
        run_once(tree, max(workers_counts), series)  # compiles and caches the generated code
    print("| tree | workers | run | wall [s] | CPU, all processes [s] | load average (1 min) |")
    print("|---|---|---|---|---|---|")
    walls: dict[tuple[Path, int], list[float]] = {}
    for repeat in range(1, repeats + 1):
        for tree in trees:
            for workers in workers_counts:
                wall, cpu = run_once(tree, workers, series)
                walls.setdefault((tree, workers), []).append(wall)
                load = os.getloadavg()[0]
                print(
                    f"| {tree} | {workers} | {repeat} | {wall:.1f} | {cpu:.1f} | {load:.1f} |",
                    flush=True,
                )
    print()
    for (tree, workers), values in walls.items():
        print(f"median wall, {tree}, {workers} worker(s): {statistics.median(values):.1f} s")


if __name__ == "__main__":
    main()
