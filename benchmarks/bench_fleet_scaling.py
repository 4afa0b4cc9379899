"""lpm fleet's scaling: the command with 1 and 2 workers on equal vehicles, side by side.

    python benchmarks/bench_fleet_scaling.py [--vehicles 6] [--repeats 3] [--baseline TREE]
                                             [--json PATH]

A virtual fleet of equal vehicles (``lpm.synth``: the paper preset, each vehicle with the same
identification tests at 25, 40 and 56 km/h and verification test at 48 km/h, full 0.3 s records
with the default noise), so that every task is the same work. After an untimed warm-up run of
each code (every compiled library in the cache), it runs the whole ``lpm fleet`` command (a new
interpreter: imports, cluster, tasks, table, report) with ``--workers 1`` and ``--workers 2``,
alternating, ``--repeats`` times, each into a fresh output folder, and prints for each code the
median wall times, their ratio and the 1-minute load average before each run. With
``--baseline TREE`` (a source tree of other lpm code, e.g. ``git archive main | tar -x -C
TREE``) the same runs of that code are interleaved with this one's (``PYTHONPATH=TREE``).

From each run's ``fleet.csv`` it also prints the mean task time (``seconds``: one vehicle's
identification and outputs in its worker) and the fixed time: the wall time less the tasks'
seconds over the workers (cluster start and close, each worker's imports, the table and report).
``--json`` writes every run's wall time, task seconds and load (benchmarks/results/).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from lpm.model.vehicle import paper_model
from lpm.synth import VirtualTestSpec, write_virtual_test

IDENTIFICATION_KMH = (25.0, 40.0, 56.0)
VERIFICATION_KMH = 48.0
WORKERS = (1, 2)


def make_fleet(root: Path, n_vehicles: int) -> Path:
    """Write ``n_vehicles`` equal vehicles (the same tests, the same noise) and the manifest."""
    spec_model = paper_model()
    speeds = [*IDENTIFICATION_KMH, VERIFICATION_KMH]
    lines = ["vehicle,test,role"]
    for k in range(n_vehicles):
        for j, speed in enumerate(speeds):
            name = f"car{k:02d}_{speed:g}"
            write_virtual_test(VirtualTestSpec(spec_model, speed), root / name, seed=2015 + j)
            role = "verify" if j == len(speeds) - 1 else "identify"
            lines.append(f"car{k:02d},{name},{role}")
    manifest = root / "fleet.csv"
    manifest.write_text("\n".join(lines) + "\n")
    return manifest


def run_fleet(
    tree: str | None, manifest: Path, out: Path, workers: int, epochs: int, starts: int
) -> float:
    """Wall time [s] of one ``lpm fleet`` command run by the code in ``tree`` (None: this one)."""
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = tree
    command = [
        sys.executable,
        "-c",
        "import sys; from lpm.cli import main; sys.exit(main(sys.argv[1:]))",
        "fleet",
        str(manifest),
        "--out",
        str(out),
        "--workers",
        str(workers),
        "--epochs",
        str(epochs),
        "--starts",
        str(starts),
    ]
    started = time.perf_counter()
    subprocess.run(command, env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - started


def main() -> None:
    """Build the fleet, warm each code up, time the alternating runs, print the medians."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--vehicles", type=int, default=6)
    parser.add_argument("--epochs", type=int, default=268)
    parser.add_argument("--starts", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--baseline", help="a source tree of the code to compare with")
    parser.add_argument("--json", help="also write every run's times to this file")
    args = parser.parse_args()
    codes = {"this code": None}
    if args.baseline:
        codes["baseline"] = str(Path(args.baseline).resolve())
    with tempfile.TemporaryDirectory(prefix="lpm-bench-scaling-") as work:
        root = Path(work)
        manifest = make_fleet(root / "data", args.vehicles)
        for index, tree in enumerate(codes.values()):  # every compiled library in the cache
            run_fleet(tree, manifest, root / f"warm-{index}", 1, 3, 0)
        walls = {(name, w): [] for name in codes for w in WORKERS}
        tasks = {(name, w): [] for name in codes for w in WORKERS}
        loads = []
        runs = []
        for repeat in range(args.repeats):
            for index, (name, tree) in enumerate(codes.items()):
                for workers in WORKERS:
                    loads.append(os.getloadavg()[0])
                    out = root / f"out-{repeat}-{index}-{workers}"
                    wall = run_fleet(tree, manifest, out, workers, args.epochs, args.starts)
                    table = pd.read_csv(out / "fleet.csv")
                    assert (table["status"] == "ok").all(), table[["vehicle", "error"]]
                    walls[name, workers].append(wall)
                    tasks[name, workers].append(float(table["seconds"].sum()))
                    runs.append(
                        {
                            "code": name,
                            "workers": workers,
                            "repeat": repeat,
                            "wall_s": wall,
                            "task_seconds_sum": tasks[name, workers][-1],
                            "load_1min_before": loads[-1],
                        }
                    )
    print(
        f"{args.vehicles} equal virtual vehicles, {args.epochs} epochs, {args.starts} starts; "
        f"lpm fleet --workers 1 and 2 alternating, {args.repeats} times; 1-minute load average "
        f"before the runs {min(loads):.1f}-{max(loads):.1f} (median {np.median(loads):.1f})"
    )
    print()
    print(
        "| code | 1 worker [s] | 2 workers [s] | ratio (medians) | ratios of the repeats "
        "| mean task [s] (1 / 2 workers) | fixed [s] (1 / 2 workers) |"
    )
    print("|---|---|---|---|---|---|---|")
    for name in codes:
        one, two = walls[name, 1], walls[name, 2]
        ratios = ", ".join(f"{a / b:.2f}" for a, b in zip(one, two, strict=True))
        task = [statistics.median(tasks[name, w]) / args.vehicles for w in WORKERS]
        fixed = [
            statistics.median(
                wall - seconds / w
                for wall, seconds in zip(walls[name, w], tasks[name, w], strict=True)
            )
            for w in WORKERS
        ]
        print(
            f"| {name} | {statistics.median(one):.1f} | {statistics.median(two):.1f} "
            f"| {statistics.median(one) / statistics.median(two):.2f} | {ratios} "
            f"| {task[0]:.2f} / {task[1]:.2f} | {fixed[0]:.1f} / {fixed[1]:.1f} |"
        )
    if args.json:
        settings = {k: getattr(args, k) for k in ("vehicles", "epochs", "starts", "repeats")}
        document = {**settings, "codes": codes, "cores": os.cpu_count(), "runs": runs}
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(document, indent=2) + "\n")
        print(f"written {args.json}")


if __name__ == "__main__":
    main()
