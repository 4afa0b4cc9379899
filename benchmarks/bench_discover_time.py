"""Wall time of ``lpm discover`` on the embedded series.

    python benchmarks/bench_discover_time.py [--repeats 3] [--workers 1 2]

Runs the command as a user would (``lpm.cli.main``, outputs into a temporary folder) once to
compile and cache the generated C code, then ``--repeats`` times for each ``--workers`` count,
and prints a Markdown table of the wall time, the CPU time of this process and of its workers,
and the load average of the machine when each run ended (the machine is shared).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import resource
import tempfile
import time
from pathlib import Path

from lpm.cli import main as lpm_main


def _cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def run_once(workers: int) -> tuple[float, float]:
    """Wall and CPU seconds of one ``lpm discover --workers N`` (its output swallowed)."""
    with tempfile.TemporaryDirectory() as root:
        argv = ["discover", "--out", str(Path(root) / "out"), "--workers", str(workers)]
        started, cpu = time.perf_counter(), _cpu_s()
        sink = io.StringIO()
        with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
            status = lpm_main(argv)
        if status != 0:
            raise SystemExit(f"lpm discover failed:\n{sink.getvalue()}")
        return time.perf_counter() - started, _cpu_s() - cpu


def main() -> None:
    """Warm up, then time every workers count."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()
    run_once(max(args.workers))  # compiles and caches the generated code
    print("| workers | run | wall [s] | CPU, all processes [s] | load average (1 min) |")
    print("|---|---|---|---|---|")
    for workers in args.workers:
        for repeat in range(1, args.repeats + 1):
            wall, cpu = run_once(workers)
            load = os.getloadavg()[0]
            print(f"| {workers} | {repeat} | {wall:.1f} | {cpu:.1f} | {load:.1f} |", flush=True)


if __name__ == "__main__":
    main()
