"""Run every ``lpm`` command as a user would and write its real output for the docs.

    python docs/generate.py [--out docs/_generated]

Each command runs on the embedded virtual Taurus series (or on the model identified from it)
at its default budgets, in a fresh process, its outputs in ``OUT/<command>/run/``; ``--jobs``
of them at a time (2), those that read the identified model after the others. For each,
``OUT/<command>/summary.md`` holds the command line, what it printed and its figures, and is
included at the top of the command's guide (``docs/commands/<command>.md``). Nothing is written
by hand: a docs build re-makes all of it.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import os
import shlex
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

DOCS = Path(__file__).resolve().parent

# command name, arguments after ``lpm`` (``{out}`` is the run folder, ``{model}`` the model
# identified by the identify run), the figures to show (names inside the run folder).
RUNS: tuple[tuple[str, list[str], list[str]], ...] = (
    ("preprocess", ["preprocess", "--out", "{out}"], ["taurus_48.3.png"]),
    (
        "simulate",
        ["simulate", "paper", "--v0", "48.3", "--out", "{out}/paper_48.3.csv"],
        ["paper_48.3.png"],
    ),
    (
        "identify",
        ["identify", "--out", "{out}"],
        ["fig3_taurus_29.9.png", "fig2b_characteristics.png", "barrier_taurus_48.3.png"],
    ),
    (
        "sensitivity",
        ["sensitivity", "{model}", "--v0", "29.9", "--out", "{out}"],
        ["correlation.png"],
    ),
    (
        "discover",
        ["discover", "--out", "{out}"],
        ["force_crush_loops.png", "before_after_taurus_29.9.png"],
    ),
    (
        "predict",
        ["predict", "{model}", "--v0", "15.5", "29.9", "40", "56", "--out", "{out}"],
        ["predictions.png"],
    ),
    (
        "design",
        [
            "design", "{model}", "--v0", "40", "56", "--minimize", "peak", "--max-crush", "0.46",
            "--vary", "k1_s", "k2_s", "k3_s", "k4_s", "c1_s", "c2_s", "--out", "{out}",
        ],
        ["design.png"],
    ),
    (
        "design_damper",
        [
            "design", "paper", "--v0", "56", "--max-crush", "0.6",
            "--vary", "c1_s", "c2_s", "c3_s", "c4_s", "--out", "{out}",
        ],
        [],
    ),
    (
        "design_restitution",
        [
            "design", "paper", "--v0", "56", "--max-crush", "0.6", "--max-restitution", "0.25",
            "--vary", "c1_s", "c2_s", "c3_s", "c4_s", "--out", "{out}",
        ],
        ["design.png"],
    ),
    ("fleet", ["fleet", "{manifest}", "--out", "{out}", "--workers", "1"], []),
)

FLEET_MANIFEST = """vehicle,test,role,v0_kmh,mass_kg
taurus,{data}/taurus_15.5,identify,,
taurus,{data}/taurus_32.4,identify,,
taurus,{data}/taurus_48.3,identify,,
taurus,{data}/taurus_29.9,verify,,
taurus_two_speeds,{data}/taurus_15.5,identify,,
taurus_two_speeds,{data}/taurus_48.3,identify,,
"""


def run(name: str, args: list[str], figures: list[str], out: Path, values: dict) -> str:
    """Run one command, write ``out/name/summary.md``; raise when the command fails. Returns
    a line saying what it wrote."""
    folder = out / name
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    run_dir = folder / "run"
    argv = [a.format(out=run_dir, **values) for a in args]
    shown = [a.format(out="out", model="id/model.json", manifest="fleet.csv") for a in args]
    done = subprocess.run(
        [sys.executable, "-m", "lpm.cli", *argv], capture_output=True, text=True, check=False
    )
    if done.returncode != 0:
        raise SystemExit(f"lpm {' '.join(shown)} failed ({done.returncode}):\n{done.stderr}")
    # What a terminal shows: the printed lines and the warnings (stderr's progress lines left
    # out).
    warned = [line for line in done.stderr.splitlines() if line.startswith("lpm: warning:")]
    printed = "\n".join([done.stdout.rstrip(), *warned])
    printed = printed.replace(str(run_dir), "out").replace(str(out), ".")
    text = [
        # A further run of a command is shown inside its guide's sections.
        "## Real output" if name == args[0] else "### Real output",
        "",
        "Made by `docs/generate.py` at the docs build, on the embedded virtual Taurus series"
        + (" (the model from `lpm identify --out id`)" if "{model}" in args else "")
        + ":",
        "",
        "```console",
        f"$ lpm {shlex.join(shown)}",
        printed,
        "```",
        "",
    ]
    for figure in figures:
        source = run_dir / figure
        if not source.is_file():
            raise SystemExit(f"lpm {name} wrote no {figure}")
        text += [f"![{figure}](/_generated/{name}/run/{figure})", ""]
    (folder / "summary.md").write_text("\n".join(text), encoding="utf-8")
    return f"lpm {name}: {len(printed.splitlines())} lines, {len(figures)} figures"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DOCS / "_generated")
    parser.add_argument("--only", nargs="*", help="command names to run (default: all)")
    parser.add_argument("--jobs", type=int, default=2, help="commands run at a time (2)")
    options = parser.parse_args(argv)
    out = options.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("MPLBACKEND", "Agg")
    from lpm.io.data import default_tests  # the installed embedded series

    data = default_tests(("taurus_15.5",))[0].parent
    manifest = out / "fleet.csv"
    manifest.write_text(FLEET_MANIFEST.format(data=data), encoding="utf-8")
    values = {"model": out / "identify" / "run" / "model.json", "manifest": manifest}
    chosen = [r for r in RUNS if not options.only or r[0] in options.only]
    needs_model = [r for r in chosen if "{model}" in r[1]]
    with concurrent.futures.ThreadPoolExecutor(max(options.jobs, 1)) as pool:
        for phase in ([r for r in chosen if r not in needs_model], needs_model):
            for line in pool.map(lambda r: run(*r, out, values), phase):
                print(line)
    (out / "README").write_text(textwrap.dedent(__doc__), encoding="utf-8")


if __name__ == "__main__":
    main()
