"""The ``lpm`` command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from lpm.errors import LpmInputError
from lpm.io.data import DEFAULT_IDENTIFICATION, DEFAULT_VERIFICATION, default_tests
from lpm.io.reader import read_test, test_name
from lpm.model.effects import EFFECTS
from lpm.model.equations import simulate
from lpm.model.vehicle import load_model
from lpm.reports.plots import plot_pulse
from lpm.signal.preprocess import DEFAULT_CFC, DEFAULT_DT_S, PreprocessOptions, preprocess
from lpm.signal.pulse import CrashSummary


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return value


def _print_summary(label: str, summary: CrashSummary, note: str = "") -> None:
    print(label)
    for line in summary.lines():
        print(f"  {line}")
    if note:
        print(f"  note: {note}")


def _series(args: argparse.Namespace) -> tuple[list[str], list[str]]:
    """Identification and verification tests: as given, or the embedded series by default."""
    if args.tests:
        return list(args.tests), list(args.verify or [])
    default_verify = [str(p) for p in default_tests(DEFAULT_VERIFICATION)]
    identification = [str(p) for p in default_tests(DEFAULT_IDENTIFICATION)]
    return identification, args.verify if args.verify is not None else default_verify


def _add_series_arguments(parser: argparse.ArgumentParser) -> None:
    """TEST ..., --verify, --out and --seed, shared by identify and discover."""
    parser.add_argument(
        "tests",
        nargs="*",
        metavar="TEST",
        help="identification tests (default: the embedded virtual Taurus series)",
    )
    parser.add_argument("--verify", nargs="*", metavar="TEST", help="verification tests")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="random seed (0)")


def run_preprocess(args: argparse.Namespace) -> int:
    """``lpm preprocess``: filter, crop, integrate and resample; CSV + Figure 1 per test."""
    paths = args.tests or [
        str(p) for p in default_tests(DEFAULT_IDENTIFICATION + DEFAULT_VERIFICATION)
    ]
    options = PreprocessOptions(cfc=args.cfc, dt_s=args.dt, detect_onset=args.onset)
    results = []
    for path in paths:  # read and check everything before writing anything
        test = read_test(path, channels=args.channel, impact_speed_kmh=args.v0, mass_kg=args.mass)
        results.append((test_name(path), test, preprocess(test, options)))
    out = Path(args.out)
    for name, test, done in results:
        done.pulse.write_csv(out / f"{name}.csv")
        title = f"{name}: test {test.test_number}, {test.impact_speed_kmh:g} km/h, CFC{args.cfc:g}"
        plot_pulse(done.native, title, out / f"{name}.png")
        chosen = ", ".join(info.label() for info in test.chosen) or test.choice_note
        flag = (
            ""
            if test.test_type == "VTB"
            else f"  [test type {test.test_type}: not a rigid-barrier test]"
        )
        print(
            f"{name}: {test.title} ({test.test_type}, {test.impact_speed_kmh:g} km/h, "
            f"{test.mass_kg:g} kg){flag}"
        )
        print(f"  channel(s): {chosen} - {test.choice_note}")
        _print_summary(
            f"  written {out / name}.csv, {out / name}.png", done.native.summary(), done.native.note
        )
    return 0


def run_simulate(args: argparse.Namespace) -> int:
    """``lpm simulate``: one crash of a model at an impact speed; CSV + plot."""
    model = load_model(args.model)
    overrides = {"dt_s": args.dt, "integrator": args.integrator}
    model = replace(model, **{key: value for key, value in overrides.items() if value is not None})
    pulse = simulate(model, args.v0, duration_s=args.duration)
    out = Path(args.out)
    pulse.write_csv(out, ("time [s]", "displacement [m]", "velocity [m/s]", "acceleration [g]"))
    plot_path = out.with_suffix(".png")
    plot_pulse(
        pulse,
        f"{model.name} at {args.v0:g} km/h ({model.integrator}, dt {model.dt_s:g} s)",
        plot_path,
    )
    _print_summary(
        f"{model.name} at {args.v0:g} km/h: written {out}, {plot_path}", pulse.summary(), pulse.note
    )
    return 0


def run_identify(args: argparse.Namespace) -> int:
    """``lpm identify``: the two-stage identification; result.json, model.json, report, figures."""
    from lpm.fit.identify import identify
    from lpm.reports.identify import summary_lines, write_outputs

    tests, verify = _series(args)
    result = identify(
        tests,
        verify,
        seed=args.seed,
        stage=args.stage,
        epochs=args.epochs,
        starts=args.starts,
        dt_s=args.dt,
        progress=True,
    )
    document = write_outputs(result, Path(args.out))
    for line in summary_lines(document, Path(args.out)):
        print(line)
    return 0


def run_sensitivity(args: argparse.Namespace) -> int:
    """``lpm sensitivity``: derivatives, standard errors, identifiability, prediction bands."""
    from lpm.analysis.sensitivity import analyse
    from lpm.reports.sensitivity import write_outputs

    model = load_model(args.model)
    paths = args.tests if args.tests is not None else model.source_tests
    options = PreprocessOptions(dt_s=model.dt_s)
    measured = []
    for path in paths:
        done = preprocess(read_test(path), options)
        measured.append((test_name(path), done.test.impact_speed_kmh, done.pulse.displacement_m))
    result = analyse(model, measured, args.v0 or [])
    document = write_outputs(result, Path(args.out))
    std = document["std_error"]
    for name in document["parameters"]:
        value = document["values"][name]
        se = std[name]
        text = f"{se:.3g}" if se is not None else document["std_error_reason"].get(name, "n/a")
        print(f"{name:<6} {value:12.5g}  std error {text}")
    for combination in document["weak_combinations"]:
        print(f"weak: {combination}")
    print(f"written {args.out}/sensitivity.json, report.md and figures")
    return 0


def run_discover(args: argparse.Namespace) -> int:
    """``lpm discover``: find the gap, name the missing effect, add it, show the gap shrink."""
    from lpm.analysis.discover import discover
    from lpm.reports.discover import write_outputs

    tests, verify = _series(args)
    result = discover(tests, verify, seed=args.seed, effects=args.effects)
    document = write_outputs(result, Path(args.out))
    print(f"effect: {document['effect']}")
    print(
        f"gap (identification Etot): {document['gap_before']:.5g} -> {document['gap_after']:.5g}"
        f" ({100 * document['gap_shrink']:.1f} % smaller)"
    )
    for before, after in zip(
        document["verification_before"], document["verification_after"], strict=True
    ):
        print(f"verification {before['test']}: E {before['E']:.5g} -> {after['E']:.5g}")
    print(f"largest share of the gap: {document['where']['largest']}")
    for note in result.notes:
        print(f"  {note}")
    print(f"written {args.out}/discovery.json, model.json, report.md and figures")
    return 0


def run_fleet(args: argparse.Namespace) -> int:
    """``lpm fleet``: every vehicle of a manifest on Dask; exit 1 when some vehicle failed."""
    from lpm.fleet import fleet

    options = {k: getattr(args, k) for k in ("workers", "scheduler", "seed", "discover", "starts")}
    try:
        table = fleet(args.manifest, args.out, epochs=args.epochs, progress=True, **options)
    except KeyboardInterrupt:
        print("lpm: interrupted; finished vehicles are kept, run again to resume", file=sys.stderr)
        return 130
    return 0 if (table["status"] == "ok").all() else 1


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command."""
    parser = argparse.ArgumentParser(prog="lpm", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    pre = commands.add_parser("preprocess", help="filter, crop and integrate crash tests")
    pre.add_argument(
        "tests",
        nargs="*",
        metavar="TEST",
        help="EV5 export folder, .EV5 file, .zip, or CSV (default: embedded series)",
    )
    pre.add_argument("--out", required=True, help="output folder")
    pre.add_argument("--cfc", type=_positive, default=DEFAULT_CFC, help="SAE J211 class (180)")
    pre.add_argument("--dt", type=_positive, default=DEFAULT_DT_S, help="model step [s] (0.00125)")
    pre.add_argument("--channel", type=int, action="append", help="EV5 curve number (repeatable)")
    pre.add_argument("--onset", action="store_true", help="detect the impact instead of t = 0")
    pre.add_argument("--v0", type=_positive, help="impact speed [km/h] (needed for CSV)")
    pre.add_argument("--mass", type=_positive, help="test mass [kg] (needed for CSV)")
    pre.set_defaults(run=run_preprocess)

    sim = commands.add_parser("simulate", help="simulate a crash with a model")
    sim.add_argument("model", metavar="MODEL", help="'paper' or a model.json")
    sim.add_argument("--v0", type=_positive, required=True, help="impact speed [km/h]")
    sim.add_argument("--out", required=True, help="output CSV file (a PNG is written beside it)")
    sim.add_argument("--duration", type=_positive, help="fixed duration [s] (default: until x = 0)")
    sim.add_argument("--dt", type=_positive, help="override the model's step [s]")
    sim.add_argument("--integrator", choices=("euler", "rk4"), help="override the integrator")
    sim.set_defaults(run=run_simulate)

    ide = commands.add_parser("identify", help="two-stage identification (Firefly/HS, Ipopt)")
    _add_series_arguments(ide)
    ide.add_argument(
        "--stage",
        choices=("both", "global", "local"),
        default="both",
        help="both stages (default), the paper's global search only, or Ipopt only",
    )
    ide.add_argument("--epochs", type=int, default=268, help="global-stage epochs (268)")
    ide.add_argument(
        "--starts", type=int, default=2, help="K distinct fireflies refined besides the best (2)"
    )
    ide.add_argument("--dt", type=_positive, default=DEFAULT_DT_S, help="model step [s] (0.00125)")
    ide.set_defaults(run=run_identify)

    sen = commands.add_parser("sensitivity", help="sensitivity and Jacobian analysis")
    sen.add_argument("model", metavar="MODEL", help="a model.json from lpm identify, or 'paper'")
    sen.add_argument("--v0", type=_positive, nargs="*", help="impact speeds [km/h] to analyse")
    sen.add_argument(
        "--tests",
        nargs="*",
        metavar="TEST",
        help="measurements for the statistics (default: the model's own tests)",
    )
    sen.add_argument("--out", required=True, help="output folder")
    sen.set_defaults(run=run_sensitivity)

    dis = commands.add_parser("discover", help="find, name and add the missing effect")
    _add_series_arguments(dis)
    dis.add_argument(
        "--effects",
        nargs="*",
        metavar="NAME",
        choices=sorted(EFFECTS),
        help=f"candidate effects (default: all of {', '.join(sorted(EFFECTS))})",
    )
    dis.set_defaults(run=run_discover)

    fle = commands.add_parser("fleet", help="identify every vehicle of a manifest on Dask")
    fle.add_argument(
        "manifest", metavar="MANIFEST", help="CSV: vehicle, test, role[, v0_kmh, mass_kg]"
    )
    fle.add_argument("--out", required=True, help="output folder")
    fle.add_argument("--workers", type=int, help="local worker processes (the number of cores)")
    fle.add_argument(
        "--scheduler", metavar="ADDRESS", help="existing Dask scheduler tcp://HOST:PORT"
    )
    fle.add_argument("--seed", type=int, default=0, help="random seed (0)")
    fle.add_argument("--discover", action="store_true", help="run lpm discover per vehicle")
    fle.add_argument("--epochs", type=int, default=268, help="global-stage epochs (268)")
    fle.add_argument("--starts", type=int, help="K fireflies refined besides the best (2)")
    fle.set_defaults(run=run_fleet)

    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``lpm``; bad input gives one line on stderr and exit status 2."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except LpmInputError as exc:
        print(f"lpm: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
