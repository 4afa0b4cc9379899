"""Identify on one real 10 kHz pulse (NHTSA 7504, the Hyundai Accent CSV), for one or several
source trees side by side.

    python benchmarks/bench_real_pulse.py [--repeats 3] [--tree DIR ...]

The pulse is written once in the oldest CSV naming every tree reads (``time [s]``,
``acceleration [m/s^2]``, a sidecar with 56.2 km/h and 1330 kg) and identified with seed 0
and the barrier assumed, through the Python API, in a fresh process per run with each
``--tree`` (a checkout of the project, default this one) first on the module path. Per tree,
one cold run (an empty compiled-code cache: the generated C code is compiled) and then
``--repeats`` rounds, the trees interleaved, each process identifying twice: the first
identification of the process (compiled code cached, CasADi's functions built) and a warm
second one. Prints a Markdown table of the wall time of identify and of its local stage, the
CPU time of the warm identify (every thread of the process: less dependent on the other
processes' load than the wall time) and Etot, then the medians per tree.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import pandas as pd
from bench_discover_time import ROOT, checked_trees

CHILD = """
import json, sys, time
import numpy as np
from lpm.fit.identify import identify
from lpm.io.reader import ReadOptions
times = []
for _ in range(2):
    started, cpu = time.perf_counter(), time.process_time()
    result = identify([sys.argv[1]], seed=0, read_options=ReadOptions(assume_barrier=True))
    wall = time.perf_counter() - started
    times.append((wall, result.local_result.seconds, time.process_time() - cpu))
etot = float(np.sum(result.per_test_errors()))
print(json.dumps({"times": times, "etot": etot}))
"""


def accent_path() -> Path:
    """The Accent export, in ``real`` beside LPM_NHTSA_DIR (as the tests find it)."""
    nhtsa = Path(os.environ.get("LPM_NHTSA_DIR", ROOT.parent / "shared" / "nhtsa"))
    return nhtsa.parent / "real" / "nhtsa7504_accent" / "test-a.pulse.csv"


def write_pulse(source: Path, folder: Path) -> Path:
    """The pulse in the naming of the first CSV reader, with its speed and mass beside it."""
    frame = pd.read_csv(source)
    path = folder / "accent.csv"
    renamed = {"t_s": "time [s]", "accel_mps2": "acceleration [m/s^2]"}
    frame.rename(columns=renamed).to_csv(path, index=False, float_format="%.10g")
    path.with_suffix(".json").write_text(json.dumps({"impact_speed_kmh": 56.2, "mass_kg": 1330}))
    return path


def run_once(tree: Path, pulse: Path, cache: Path) -> dict:
    """Two identifications of ``pulse`` in one fresh process with ``tree``'s lpm."""
    environment = {**os.environ, "PYTHONPATH": str(tree), "LPM_CACHE_DIR": str(cache)}
    with tempfile.TemporaryDirectory() as root:
        done = subprocess.run(
            [sys.executable, "-c", CHILD, str(pulse)],
            env=environment,
            cwd=root,
            capture_output=True,
            text=True,
            check=False,
        )
    if done.returncode != 0:
        raise SystemExit(f"identify ({tree}) failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    """A cold run per tree, then ``--repeats`` interleaved rounds."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--tree", type=Path, action="append", help="a checkout (default: this)")
    args = parser.parse_args()
    trees = checked_trees(args.tree)
    with tempfile.TemporaryDirectory() as root:
        root = Path(root)
        pulse = write_pulse(accent_path(), root)
        caches = {tree: root / f"cache{i}" for i, tree in enumerate(trees)}
        print(
            "| tree | run | identify [s] | local stage [s] | warm identify [s] "
            "| warm local stage [s] | warm identify, CPU [s] | Etot | load average (1 min) |"
        )
        print("|---|---|---|---|---|---|---|---|---|")
        warm: dict[Path, list[tuple[float, float, float]]] = {tree: [] for tree in trees}
        rounds = [("cold", trees)] + [(str(r), trees) for r in range(1, args.repeats + 1)]
        for label, ordered in rounds:
            for tree in ordered:
                found = run_once(tree, pulse, caches[tree])
                (first, first_local, _), (second, second_local, second_cpu) = found["times"]
                if label != "cold":
                    warm[tree].append((second, second_local, second_cpu))
                print(
                    f"| {tree} | {label} | {first:.2f} | {first_local:.2f} | {second:.2f} "
                    f"| {second_local:.2f} | {second_cpu:.2f} | {found['etot']:.4g} "
                    f"| {os.getloadavg()[0]:.1f} |",
                    flush=True,
                )
    print()
    for tree, values in warm.items():
        identify_s = statistics.median(v[0] for v in values)
        local_s = statistics.median(v[1] for v in values)
        cpu_s = statistics.median(v[2] for v in values)
        print(
            f"median warm, {tree}: identify {identify_s:.2f} s, local stage {local_s:.2f} s, "
            f"identify CPU {cpu_s:.2f} s"
        )


if __name__ == "__main__":
    main()
