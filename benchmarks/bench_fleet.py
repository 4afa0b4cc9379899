"""lpm fleet on Dask: 1 and 2 workers side by side, the engine's overhead, 10,000 vehicles.

    python benchmarks/bench_fleet.py [--vehicles 8] [--epochs 268] [--starts 2]

A virtual fleet (``lpm.synth``): vehicles of 1100 to 1800 kg whose spring and damper setpoints
are the paper preset's scaled by 0.75 to 1.25, each with identification tests at 25, 40 and
56 km/h and a verification test at 48 km/h (full 0.3 s records with the default noise). After
an untimed warm-up pass (every compiled library in the cache), it times

- a plain loop of ``identify`` + ``write_outputs`` calls in this process (what a shell loop of
  ``lpm identify`` does, less the interpreter start per vehicle),
- ``lpm.fleet`` with a local cluster of 1 worker, then of 2 workers (fresh output folders),

each ``--repeats`` times, interleaved, keeping the fastest (the machine is shared). It checks
that every vehicle's Etot is the same in the three, and prints the speed-up, the engine's
overhead per vehicle and a paper estimate for 10,000 vehicles on N machines.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from lpm.fit.identify import identify
from lpm.fleet_run import fleet
from lpm.model.vehicle import paper_model
from lpm.reports.identify import write_outputs
from lpm.synth import VirtualTestSpec, write_virtual_test

IDENTIFICATION_KMH = (25.0, 40.0, 56.0)
VERIFICATION_KMH = 48.0
ESTIMATE_VEHICLES = 10_000


def make_fleet(root: Path, n_vehicles: int, rng: np.random.Generator) -> Path:
    """Write the virtual fleet and its manifest; returns the manifest."""
    lines = ["vehicle,test,role"]
    for k in range(n_vehicles):
        base = paper_model()
        theta = base.theta.copy()
        theta[0:8] *= rng.uniform(0.75, 1.25)
        model = dataclasses.replace(base.with_theta(theta), mass_kg=rng.uniform(1100, 1800))
        speeds = [*IDENTIFICATION_KMH, VERIFICATION_KMH]
        for j, speed in enumerate(speeds):
            name = f"car{k:02d}_{speed:g}"
            spec = VirtualTestSpec(model, speed)
            write_virtual_test(spec, root / name, seed=int(rng.integers(1 << 31)))
            role = "verify" if j == len(speeds) - 1 else "identify"
            lines.append(f"car{k:02d},{name},{role}")
    manifest = root / "fleet.csv"
    manifest.write_text("\n".join(lines) + "\n")
    return manifest


def plain_loop(manifest: Path, out: Path, epochs: int, starts: int) -> tuple[float, list]:
    """identify + write_outputs per vehicle, serially; wall time and Etot per vehicle."""
    import pandas as pd

    rows = pd.read_csv(manifest)
    started = time.perf_counter()
    totals = []
    for vehicle, tests in rows.groupby("vehicle", sort=False):
        paths = [str(manifest.parent / t) for t in tests["test"]]
        roles = list(tests["role"])
        ident = [p for p, r in zip(paths, roles, strict=True) if r == "identify"]
        verify = [p for p, r in zip(paths, roles, strict=True) if r == "verify"]
        result = identify(ident, verify, seed=0, epochs=epochs, starts=starts)
        document = write_outputs(result, out / vehicle)
        totals.append(document["objective"]["total"])
    return time.perf_counter() - started, totals


def cluster_start_seconds() -> float:
    """A local cluster of one worker started, lpm's identification imported in it, closed."""
    from distributed import Client, LocalCluster

    started = time.perf_counter()
    with LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None) as cluster:
        with Client(cluster) as client:
            client.submit(__import__, "lpm.reports.identify").result()
    return time.perf_counter() - started


def main() -> None:
    """Build the fleet, time the loop and the two clusters, print the table and estimate.

    Runs itself again with ``OMP_NUM_THREADS=1`` so that the loop, like each worker, uses one
    thread.
    """
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--vehicles", type=int, default=8)
    parser.add_argument("--epochs", type=int, default=268)
    parser.add_argument("--starts", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    if os.environ.get("OMP_NUM_THREADS") != "1":  # the loop runs one thread, like each worker
        os.environ["OMP_NUM_THREADS"] = "1"
        os.execv(sys.executable, [sys.executable, *sys.argv])
    with tempfile.TemporaryDirectory(prefix="lpm-bench-fleet-") as work:
        root = Path(work)
        manifest = make_fleet(root / "data", args.vehicles, np.random.default_rng(2015))
        plain_loop(manifest, root / "warm", epochs=3, starts=0)  # compile and cache everything
        loads = [os.getloadavg()[0]]
        loop_s, start_s, walls, tables = np.inf, np.inf, {1: np.inf, 2: np.inf}, {}
        for repeat in range(args.repeats):  # interleaved; the fastest of each is kept
            seconds, loop_totals = plain_loop(
                manifest, root / f"loop{repeat}", args.epochs, args.starts
            )
            loop_s = min(loop_s, seconds)
            start_s = min(start_s, cluster_start_seconds())
            for workers in (1, 2):
                started = time.perf_counter()
                tables[workers] = fleet(
                    manifest,
                    root / f"fleet{workers}-{repeat}",
                    workers=workers,
                    epochs=args.epochs,
                    starts=args.starts,
                )
                walls[workers] = min(walls[workers], time.perf_counter() - started)
            loads.append(os.getloadavg()[0])
    n = args.vehicles
    for table in tables.values():
        assert (table["status"] == "ok").all(), table[["vehicle", "error"]]
        np.testing.assert_allclose(table["Etot"].to_numpy(), loop_totals, rtol=1e-12, atol=0)
    task_s = float(tables[1]["seconds"].mean())
    print(
        f"{n} virtual vehicles, {args.epochs} epochs, {args.starts} starts, fastest of "
        f"{args.repeats}; same Etot in all; 1-minute load average "
        f"{', '.join(f'{load:.1f}' for load in loads)} (before, after each repeat)"
    )
    print()
    print("| run | wall [s] | per vehicle [s] | speed-up vs 1 worker |")
    print("|---|---|---|---|")
    print(f"| plain loop of identify calls | {loop_s:.1f} | {loop_s / n:.2f} | |")
    for workers in (1, 2):
        print(
            f"| lpm fleet, {workers} worker{'s' * (workers > 1)} | {walls[workers]:.1f} "
            f"| {walls[workers] / n:.2f} | {walls[1] / walls[workers]:.2f} |"
        )
    overhead = (walls[1] - start_s - loop_s) / n
    efficiency = walls[1] / (2 * walls[2])
    print()
    print(
        f"cluster start (1 worker, lpm imported): {start_s:.1f} s; engine overhead per vehicle "
        f"(1 worker - cluster start - loop, / vehicles): {overhead:.2f} s; mean task time "
        f"{task_s:.2f} s; 2-worker efficiency {efficiency:.2f}"
    )
    print()
    per_vehicle = (walls[1] - start_s) / n  # one worker's time per vehicle, overhead included
    print(
        f"paper estimate, {ESTIMATE_VEHICLES} vehicles at {per_vehicle:.2f} s each on one core: "
        "vehicles x that / (machines x cores x efficiency) + cluster start:"
    )
    print()
    print(f"| machines x cores | efficiency {efficiency:.2f} (measured) | efficiency 1 |")
    print("|---|---|---|")
    for machines, cores in ((1, 2), (1, 16), (10, 16), (100, 16)):
        seconds = ESTIMATE_VEHICLES * per_vehicle / (machines * cores)
        print(
            f"| {machines} x {cores} | {(seconds / efficiency + start_s) / 3600:.2f} h "
            f"| {(seconds + start_s) / 3600:.2f} h |"
        )


if __name__ == "__main__":
    main()
