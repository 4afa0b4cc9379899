"""The ``lpm`` command line."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence
from dataclasses import replace
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import NoReturn

import numpy as np

from lpm.analysis.predict import CONVENTIONS, NO_DAMAGE_RANGE_KMH, NO_DAMAGE_SPEED_KMH
from lpm.errors import BROKEN_PIPE, INTERRUPTED, LpmInputError
from lpm.fit import CEST_RULES, DEFAULT_SCHEME, SCHEMES, SINGLE_SPEED_SPREAD_STARTS
from lpm.io.atomic import atomic_write_json, staged_outputs
from lpm.io.crashtest import CrashTest
from lpm.io.csv_pulse import ACCELERATION_UNITS, SIGNS, TIME_UNITS
from lpm.io.data import DEFAULT_IDENTIFICATION, DEFAULT_VERIFICATION, default_tests
from lpm.io.reader import ReadOptions, barrier_note, input_files, read_test, test_name
from lpm.model.dynamics import MAX_STEPS
from lpm.model.effects import EFFECTS, Effect
from lpm.model.registry import load_effects
from lpm.model.simulate import half_step_warning, simulate
from lpm.model.vehicle import VehicleModel, load_model
from lpm.reports.plots import plot_pulse
from lpm.signal.filters import J211_CLASSES
from lpm.signal.metrics import (
    FREE_FLIGHT_M,
    METRIC_LABELS,
    METRIC_NAMES,
    RESTRAINT_M,
    PulseMetrics,
    format_metric,
    in_label_unit,
    pulse_metrics,
)
from lpm.signal.preprocess import (
    DEFAULT_CFC,
    DEFAULT_DT_S,
    PreprocessedTest,
    PreprocessOptions,
    preprocess,
    require_stop,
)
from lpm.signal.pulse import Pulse

MAX_DURATION_S = 2.0  # lpm simulate without --duration: until x returns to 0, at most this
MAX_SPEED_KMH = 300.0
# A simulated car faster than this times its impact speed has diverged (a passive crash only
# slows it; forward Euler's energy gain is a few per cent).
DIVERGED_SPEED_FACTOR = 10.0
# Test masses within this share of the model's are the same vehicle (ballast, instruments).
MASS_TOLERANCE = 0.01


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error: ``lpm: error: ...`` on stderr, exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"lpm: error: {message}\n")


class _StoreOnce(argparse.Action):
    """Store an option's value, refusing a second occurrence (``--v0 40 --v0 50``); the
    option's name as given is kept for messages (``--v0`` for ``--test-v0``)."""

    def __call__(self, parser, namespace, values, option_string=None):
        given = namespace.__dict__.setdefault("_given_once", set())
        if self.dest in given:
            parser.error(f"{option_string} given twice; give it once")
        given.add(self.dest)
        namespace.__dict__.setdefault("_spelled", {})[self.dest] = option_string
        setattr(namespace, self.dest, values)


class _CommandParser(_Parser):
    """A sub-command's parser: options and positional tests may be intermixed
    (``identify A --verify B C`` identifies from A and C); an option that stores one value (not
    one marked ``action="append"``) may be given once."""

    _inside = False

    def add_argument(self, *names, **kwargs):
        if names and names[0].startswith("-") and kwargs.get("action", "store") == "store":
            kwargs["action"] = _StoreOnce
        return super().add_argument(*names, **kwargs)

    def parse_known_args(self, args=None, namespace=None):
        if self._inside:  # parse_known_intermixed_args calls back here on Python 3.11
            return super().parse_known_args(args, namespace)
        self._inside = True
        try:
            return self.parse_known_intermixed_args(args, namespace)
        finally:
            self._inside = False


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text}")
    return value


def _positive(text: str) -> float:
    value = _number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return value


def _speed_kmh(text: str) -> float:
    value = _number(text)
    if not 0 < value <= MAX_SPEED_KMH:
        raise argparse.ArgumentTypeError(
            f"impact speed must be in (0, {MAX_SPEED_KMH:g}] km/h, got {text}"
        )
    return value


def _cfc(text: str) -> float:
    value = _number(text)
    if value not in J211_CLASSES:
        classes = ", ".join(str(c) for c in J211_CLASSES)
        raise argparse.ArgumentTypeError(f"must be an SAE J211 class ({classes}), got {text}")
    return value


def _at_least(minimum: int):
    def count(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {text}")
        return value

    return count


def _print_summary(label: str, summary: PulseMetrics, note: str = "") -> None:
    print(label)
    for line in summary.lines():
        print(f"  {line}")
    if note:
        print(f"  note: {note}")


def _warn(text: str) -> None:
    print(f"lpm: warning: {text}", file=sys.stderr)


def _series(args: argparse.Namespace) -> tuple[list[str], list[str]]:
    """Identification and verification tests: as given, or the embedded series by default."""
    if args.tests:
        return list(args.tests), list(args.verify or [])
    default_verify = [str(p) for p in default_tests(DEFAULT_VERIFICATION)]
    identification = [str(p) for p in default_tests(DEFAULT_IDENTIFICATION)]
    return identification, args.verify if args.verify is not None else default_verify


def _add_reading_arguments(
    parser: argparse.ArgumentParser, aliases: bool = True, barrier: bool = True
) -> None:
    """The options of how tests are read: CSV speed, mass, columns, units and sign, overrides,
    offset, test type. ``aliases``: ``--v0`` and ``--mass`` are old names of ``--test-v0`` and
    ``--test-mass`` (where ``--v0`` is not the command's own speed option)."""
    parser.add_argument(
        *("--test-v0", "--v0") if aliases else ("--test-v0",),
        dest="test_speed_kmh",
        type=_speed_kmh,
        metavar="KMH",
        help="impact speed [km/h] of every CSV pulse (else from its sidecar <pulse>.json, or "
        "as the model recorded it)",
    )
    parser.add_argument(
        *("--test-mass", "--mass") if aliases else ("--test-mass",),
        dest="test_mass_kg",
        type=_positive,
        metavar="KG",
        help="test mass [kg] of every CSV pulse (else from its sidecar <pulse>.json, or as "
        "the model recorded it)",
    )
    parser.add_argument(
        "--override-speed",
        action="store_true",
        help="let --test-v0 and --test-mass replace an export's own impact speed and mass",
    )
    parser.add_argument(
        "--time-column", metavar="NAME", help="a CSV pulse's time column (default: by its name)"
    )
    parser.add_argument(
        "--accel-column",
        action="append",
        metavar="NAME",
        help="a CSV pulse's acceleration column (repeat to average several; default: by name)",
    )
    parser.add_argument(
        "--units",
        choices=tuple(ACCELERATION_UNITS),
        help="unit of CSV acceleration columns whose names state none (default: by the energy "
        "balance)",
    )
    parser.add_argument(
        "--time-units",
        choices=tuple(TIME_UNITS),
        help="unit of a CSV time column whose name states none (default: s)",
    )
    parser.add_argument(
        "--sign",
        choices=SIGNS,
        help="a CSV pulse's sign: forward positive (SAE J211, NHTSA) or deceleration positive "
        "(default auto: by the energy balance)",
    )
    _add_preprocessing_arguments(parser)
    if barrier:
        parser.add_argument(
            "--assume-barrier",
            action="store_true",
            help="use tests of blank or unknown configuration, and CSV pulses, as rigid-barrier",
        )


def _add_preprocessing_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of how each test's record is prepared: its zero offset and impact instant."""
    parser.add_argument(
        "--keep-offset",
        action="store_true",
        help="keep the acceleration's pre-impact zero level (removed when significant)",
    )
    parser.add_argument(
        "--onset",
        action="store_true",
        help="detect the impact in the record instead of taking it at t = 0",
    )


def _read_options(args: argparse.Namespace) -> ReadOptions:
    spelled = getattr(args, "_spelled", {})
    return ReadOptions(
        impact_speed_kmh=args.test_speed_kmh,
        mass_kg=args.test_mass_kg,
        channels=tuple(args.channel) if getattr(args, "channel", None) else None,
        assume_barrier=getattr(args, "assume_barrier", False),
        keep_offset=args.keep_offset,
        detect_onset=args.onset,
        override_speed=args.override_speed,
        speed_option=spelled.get("test_speed_kmh", "--test-v0"),
        mass_option=spelled.get("test_mass_kg", "--test-mass"),
        time_column=args.time_column,
        accel_columns=tuple(args.accel_column or ()),
        units=args.units,
        time_units=args.time_units,
        sign=args.sign or "auto",
    )


def _add_series_arguments(parser: argparse.ArgumentParser) -> None:
    """TEST ..., --verify, --out, --seed, --bounds, --cest, --epochs, --starts, --integrator and the
    reading options, shared by identify and discover."""
    parser.add_argument(
        "tests",
        nargs="*",
        metavar="TEST",
        help="identification tests (default: the embedded virtual Taurus series)",
    )
    parser.add_argument(
        "--verify",
        action="append",
        metavar="TEST",
        help="a verification test (repeat the option for several)",
    )
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--seed", type=_at_least(0), default=0, help="random seed, at least 0 (0)")
    parser.add_argument(
        "--bounds",
        choices=("auto", "data", "paper"),
        default="auto",
        help="search box: Table 1 widened by the tests' energy balance (data), Table 1 as it "
        "is (paper), or auto (default): paper when the energy balance widens no bound, data "
        "otherwise (the box used is printed)",
    )
    parser.add_argument(
        "--cest",
        choices=CEST_RULES,
        default=CEST_RULES[0],
        help="Cest (the breakpoints' crush scale and the curves' end): held at the curve through "
        "the measured maximum crushes as in the paper (measured, default), identified at two or "
        "three identification speeds with the parameters (identified), or held at the deepest "
        "measured crush at every speed, so that the breakpoints lie at the same crush whatever "
        "the speed (absolute)",
    )
    parser.add_argument(
        "--epochs", type=_at_least(1), default=268, help="global-stage epochs, at least 1 (268)"
    )
    parser.add_argument(
        "--starts",
        type=_at_least(0),
        default=2,
        help="K >= 0 further starts for Ipopt, the global search's distinct best points besides "
        f"its best (2): K + 1 Ipopt runs, {SINGLE_SPEED_SPREAD_STARTS} more spread over the box "
        "at a single identification speed, and with the averaged scheme one more from the best "
        "answer",
    )
    parser.add_argument(
        "--integrator",
        choices=SCHEMES,
        help="the model's scheme: Euler with the curves averaged over each step, whose "
        "objective is continuously differentiable (default; identify's --start model.json's "
        "own), or the paper's forward Euler",
    )
    _add_reading_arguments(parser)


def _preprocess_warnings(
    test: CrashTest, done: PreprocessedTest, metrics: PulseMetrics
) -> list[str]:
    """What ``lpm preprocess`` warns of for one test (on stderr and in its JSON): the reader's
    warnings, a sensor that looks mis-zeroed, the pulse's own."""
    offset = [done.offset.warning] if done.offset.warning else []
    return [*test.warnings, *offset, *metrics.warnings]


def run_preprocess(args: argparse.Namespace) -> int:
    """``lpm preprocess``: filter, crop, integrate and resample; CSV + Figure 1 per test."""
    paths = args.tests or [
        str(p) for p in default_tests(DEFAULT_IDENTIFICATION + DEFAULT_VERIFICATION)
    ]
    read_options = _read_options(args)
    options = replace(PreprocessOptions.reading(args.dt, read_options), cfc=args.cfc)
    target = Path(args.out)
    with staged_outputs(target, inputs=_inputs(paths)) as out:
        results = []
        for path in paths:  # read and check everything before writing anything
            test = read_test(path, read_options)
            done = preprocess(test, options)
            results.append((test_name(path), test, done, pulse_metrics(done.native)))
        for name, test, done, metrics in results:
            done.pulse.write_csv(out / f"{name}.csv")
            document = {"onset_s": done.onset_s, **metrics.to_dict()}
            document["warnings"] = _preprocess_warnings(test, done, metrics)
            atomic_write_json(out / f"{name}.json", document)
            title = (
                f"{name}: test {test.test_number}, {test.impact_speed_kmh:g} km/h, CFC{args.cfc:g}"
            )
            plot_pulse(done.native, title, out / f"{name}.png")
    for name, test, done, metrics in results:
        chosen = ", ".join(info.label() for info in test.chosen)
        flag = (
            ""
            if test.is_barrier
            else f"  [test type {test.test_type}: not known to be a rigid-barrier test]"
        )
        print(
            f"{name}: {test.title} ({test.test_type}, {test.impact_speed_kmh:g} km/h, "
            f"{test.mass_kg:g} kg){flag}"
        )
        # A CSV pulse has no channel list: its note alone says which column was read.
        print(
            f"  channel(s): {chosen} - {test.choice_note}"
            if chosen
            else f"  channel(s): {test.choice_note}"
        )
        print(f"  {done.offset.describe()}")
        if args.onset:
            print(f"  impact detected at t = {done.onset_s * 1e3:.2f} ms of the export")
        for warning in _preprocess_warnings(test, done, metrics):
            _warn(f"{name}: {warning}")
        _print_summary(
            f"  written {target / name}.csv, {target / name}.json, {target / name}.png",
            metrics,
            done.native.note,
        )
    return 0


def _inputs(tests: Sequence[str]) -> list[Path]:
    """The files and folders a command reads its tests from (a CSV pulse's sidecar too)."""
    return [location for test in tests for location in input_files(test)]


def _check_simulation(
    model: VehicleModel, impact_speed_kmh: float, duration_s: float, cause: str
) -> None:
    """Refuse a step the scheme cannot take at the model's stiffest point, or a simulation too
    long to hold; warn (on stderr) when the speed is one the model was not identified at.

    ``cause`` is what made the step too long, named in the error: ``--dt`` when the step was
    given, the ``--set``/``--scale`` options when they stiffened the model, else the model
    file (its own stiffness).
    """
    limit = model.step_limit_s(impact_speed_kmh)
    if model.dt_s > limit:
        limit_text = f"the {model.integrator} stability limit at {impact_speed_kmh:g} km/h"
        if cause == "--dt":
            problem = (
                f"a step of {model.dt_s:g} s is above the {model.integrator} stability limit of "
                f"this model, {limit:.3g} s at its stiffest point at {impact_speed_kmh:g} km/h"
            )
        else:
            problem = (
                f"{limit_text} is {limit:.3g} s, below the step of {model.dt_s:g} s; "
                f"give --dt {limit:.2g} or less"
            )
            if cause.startswith(("--set", "--scale")):
                problem = f"makes the model too stiff for its step: {problem}"
            elif not cause.startswith("--"):
                problem = f"the model is too stiff for its own step: {problem}"
        raise LpmInputError(cause, problem)
    steps = duration_s / model.dt_s
    if steps > MAX_STEPS:
        raise LpmInputError(
            "--dt",
            f"{duration_s:g} s in steps of {model.dt_s:g} s is {steps:.3g} steps "
            f"(at most {MAX_STEPS:,}); use a larger step or a shorter --duration",
        )
    _warn_if_extrapolating(model, impact_speed_kmh)


def _require_bounded(pulse: Pulse, impact_speed_kmh: float, cause: str) -> None:
    """Refuse a simulation that diverged: a state that is not finite, or a speed above
    :data:`DIVERGED_SPEED_FACTOR` times the impact speed, which springs and dampers cannot
    give (they only take energy; a scheme's own small gain is warned of elsewhere). The
    scheme was unstable at the step where the stability limit, a linearisation, did not
    foresee it."""
    states = np.column_stack([pulse.displacement_m, pulse.velocity_mps, pulse.acceleration_mps2])
    limit = DIVERGED_SPEED_FACTOR * impact_speed_kmh / 3.6
    bad = ~np.isfinite(states).all(axis=1) | ~(np.abs(pulse.velocity_mps) <= limit)
    if bad.any():
        raise LpmInputError(
            cause,
            f"the simulation diverged (from t = {pulse.time_s[bad][0]:.4g} s the car moves "
            f"faster than {DIVERGED_SPEED_FACTOR:g} times its impact speed): the scheme is "
            "unstable at this step; give a smaller --dt",
        )


def _warn_if_extrapolating(model: VehicleModel, impact_speed_kmh: float) -> None:
    """One warning line on stderr for a speed the model was not identified at."""
    warning = model.extrapolation_warning(impact_speed_kmh)
    if warning:
        _warn(warning)


def _user_effects(args: argparse.Namespace) -> list[Effect]:
    """The effects of every ``--effects-from FILE``; two files defining one name are refused."""
    found: dict[str, str] = {}
    effects = []
    for path in args.effects_from or []:
        for effect in load_effects(path):
            if found.get(effect.name) == path:
                continue  # the same file given twice
            if effect.name in found:
                raise LpmInputError(
                    f"--effects-from {path}",
                    f"defines the effect {effect.name!r}, which --effects-from "
                    f"{found[effect.name]} defines too: give one of them",
                )
            found[effect.name] = path
            effects.append(effect)
    return effects


def _load_model(spec: str, args: argparse.Namespace) -> VehicleModel:
    """A MODEL (``paper`` or a model.json) that may hold the effects of ``--effects-from``
    besides the library's and the installed entry points'; a warning when an effect is taken
    from another file than the one the model.json records."""
    model = load_model(spec, tuple(_user_effects(args)))
    recorded = model.to_dict().get("effect_sources", {}) if model.effects else {}
    if recorded and Path(spec).is_file():
        saved = json.loads(Path(spec).read_text(encoding="utf-8")).get("effect_sources") or {}
        for name, source in recorded.items():
            was = saved.get(name) if isinstance(saved, dict) else None
            if isinstance(was, dict) and "file" in source and was.get("file") != source["file"]:
                _warn(
                    f"{spec}: effect {name!r} came from {was.get('file')}; it is taken from "
                    f"{source['file']} (--effects-from)"
                )
    return model


def _effect_files(args: argparse.Namespace) -> list[Path]:
    """The ``--effects-from`` files, inputs of the command."""
    return [Path(path) for path in args.effects_from or []]


def _add_effects_from(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument(
        "--effects-from",
        action="append",
        metavar="FILE",
        help=f"a Python file defining effects (lpm.Effect subclasses) {what} (repeatable)",
    )


def _model_for_speeds(args: argparse.Namespace) -> VehicleModel:
    """MODEL, with every ``--v0`` checked as ``lpm simulate`` checks it (and warned about)."""
    model = _load_model(args.model, args)
    for speed in args.v0:
        _check_simulation(model, speed, MAX_DURATION_S, args.model)
    return model


def _assignment(text: str) -> tuple[str, float]:
    """``NAME=NUMBER`` of ``--set`` and ``--scale``."""
    name, equals, number = text.partition("=")
    if not equals or not name.strip():
        raise argparse.ArgumentTypeError(f"expected NAME=NUMBER, got {text!r}")
    return name.strip(), _number(number)


def _metric_table(columns: Sequence[tuple[str, PulseMetrics]]) -> list[str]:
    """Metrics of several pulses side by side, one metric a line."""
    width = max(16, *(len(label) + 2 for label, _ in columns))
    head = "".join(f"{label:>{width}}" for label, _ in columns)
    lines = [f"  {'':<32}{head}"]
    for name in METRIC_NAMES:
        row = "".join(
            format_metric(in_label_unit(name, getattr(m, name)), ".5g", width) for _, m in columns
        )
        lines.append(f"  {METRIC_LABELS[name]:<32}{row}")
    return lines


def run_simulate(args: argparse.Namespace) -> int:
    """``lpm simulate``: one crash of a model (or of a variant) at an impact speed; CSV, its
    metrics as JSON, and a plot."""
    from lpm.model.variant import apply_changes
    from lpm.reports.plots import plot_overlay

    target = Path(args.out)
    if target.is_dir():
        raise LpmInputError(f"--out {target}", "is a folder; give the name of a CSV file")
    inputs = [Path(args.model), *_effect_files(args)]
    with staged_outputs(target.parent, replace_previous=False, inputs=inputs) as out:
        own = _load_model(args.model, args)
        overrides = {"dt_s": args.dt, "integrator": args.integrator}
        try:
            base = replace(own, **{k: v for k, v in overrides.items() if v is not None})
        except ValueError as exc:  # a scheme one of the model's effects does not offer
            raise LpmInputError(
                "--integrator" if args.integrator else args.model, str(exc)
            ) from None
        model, changes = apply_changes(base, args.set or [], args.scale or [])
        duration = args.duration or MAX_DURATION_S
        if args.dt is not None:
            cause = "--dt"
        elif own.step_limit_s(args.v0) < own.dt_s:
            cause = args.model
        elif base.step_limit_s(args.v0) < base.dt_s:
            cause = f"--integrator {args.integrator}"
        else:
            cause = " ".join(
                [f"--set {n}={v:g}" for n, v in args.set or []]
                + [f"--scale {n}={v:g}" for n, v in args.scale or []]
            )
        _check_simulation(model, args.v0, duration, cause)
        pulse = simulate(model, args.v0, duration_s=args.duration, max_duration_s=MAX_DURATION_S)
        _require_bounded(pulse, args.v0, cause or args.model)
        metrics = replace(pulse_metrics(pulse), impact_speed_kmh=args.v0)  # the speed as given
        if pulse.peak_index == 0:
            metrics = replace(metrics, warnings=[*metrics.warnings, _PEAK_AT_IMPACT])
        # The model's own step and scheme are part of it (it was identified with them); another
        # step or scheme, or a variant (--set, --scale: not what was identified), is checked
        # against half of the step.
        new_step = (model.dt_s, model.integrator) != (own.dt_s, own.integrator)
        base_pulse = (
            simulate(base, args.v0, duration_s=args.duration, max_duration_s=MAX_DURATION_S)
            if changes
            else None
        )
        if changes or new_step:
            if 2 * duration / model.dt_s > MAX_STEPS:
                _warn(f"the accuracy of a step of {model.dt_s:g} s is not checked (too many steps)")
            elif accuracy := half_step_warning(
                model,
                args.v0,
                pulse,
                duration_s=args.duration,
                max_duration_s=MAX_DURATION_S,
                base=None if new_step else base,
                base_pulse=base_pulse,
            ):
                _warn(accuracy)
        for warning in metrics.warnings:
            _warn(warning)
        document = metrics.to_dict()
        pulse.write_csv(
            out / target.name,
            ("time [s]", "displacement [m]", "velocity [m/s]", "acceleration [g]"),
        )
        effects = ", ".join(model.effect_names) or "none"
        title = (
            f"{model.name} at {args.v0:g} km/h ({model.integrator}, dt {model.dt_s:g} s, "
            f"effects: {effects})"
        )
        if base_pulse is not None:
            base_metrics = replace(pulse_metrics(base_pulse), impact_speed_kmh=args.v0)
            document["changes"] = [c.to_dict() for c in changes]
            document["base"] = base_metrics.to_dict()
            plot_overlay(
                [(base.name, base_pulse), (model.name, pulse)], title, out / f"{target.stem}.png"
            )
        else:
            plot_pulse(pulse, title, out / f"{target.stem}.png")
        atomic_write_json(out / f"{target.stem}.json", document)
    written = f"written {target}, {target.with_suffix('.json')}, {target.with_suffix('.png')}"
    if changes:
        units = {info.name: info.unit for info in model.parameter_info}
        print(f"{title}: {written}")
        for change in changes:
            print(f"  changed: {change.describe(units[change.name])}")
        for line in _metric_table([(base.name, base_metrics), (model.name, metrics)]):
            print(line)
        if pulse.note:
            print(f"  note: {pulse.note}")
    else:
        _print_summary(f"{title}: {written}", metrics, pulse.note)
    return 0


_PEAK_AT_IMPACT = (
    "the peak deceleration is at the impact instant, the damper's force at zero crush: the "
    "first step's value (with the averaged scheme the mean over the first step's travel), so "
    "it depends on the step"
)


def run_identify(args: argparse.Namespace) -> int:
    """``lpm identify``: the two-stage identification; result.json, model.json, report, figures."""
    from lpm.fit.identify import identify
    from lpm.reports.identify import summary_lines, write_outputs

    tests, verify = _series(args)
    start_model, integrator = None, args.integrator or DEFAULT_SCHEME
    if args.effects_from and args.start is None:
        raise LpmInputError("--effects-from", "only a --start MODEL holds effects to load")
    if args.start is not None:
        if args.stage != "local":
            raise LpmInputError("--start", "refining a model needs --stage local")
        start = _load_model(args.start, args)
        if start.effects:
            raise LpmInputError(args.start, "a model with effects cannot start lpm identify")
        start_model = start
        if args.integrator is None and Path(args.start).is_file():  # a model.json keeps its scheme
            integrator = start.integrator
    start = [Path(args.start)] if args.start else []
    inputs = _inputs(tests + verify) + start + _effect_files(args)
    with staged_outputs(args.out, inputs=inputs) as out:
        result = identify(
            tests,
            verify,
            seed=args.seed,
            stage=args.stage,
            epochs=args.epochs,
            starts=args.starts,
            dt_s=args.dt,
            progress=True,
            start_model=start_model,
            read_options=_read_options(args),
            bounds=args.bounds,
            integrator=integrator,
            cest=args.cest,
        )
        document = write_outputs(result, out)
    for line in summary_lines(document, Path(args.out)):
        print(line)
    return 0


def _measurements(model: VehicleModel, args: argparse.Namespace):
    """The measurements (name, impact speed, displacement on the model grid) of ``--tests``
    (default: the model's own tests, read as it recorded them), their pulses at the export's
    rate (``native``), and the notes of reading them."""
    paths = _analysed_tests(model, args)
    read_options = _recorded_options(model, args)
    options = PreprocessOptions.reading(model.dt_s, read_options)
    measured, natives, notes = [], [], []
    for path in paths:
        test = read_test(path, read_options)
        name = test_name(path)
        note = barrier_note(test, name, read_options.for_path(path), "analysed")
        for warning in test.warnings:
            _warn(f"{name}: {warning}")
        done = preprocess(test, replace(options, **read_options.for_path(path).preprocessing()))
        require_stop(done)
        notes += [note] if note else []
        if abs(test.mass_kg - model.mass_kg) > MASS_TOLERANCE * model.mass_kg:
            _warn(
                f"{name}: the test mass {test.mass_kg:g} kg is not the model's {model.mass_kg:g} "
                "kg: the uncertainty is estimated from a crash of another vehicle"
            )
        if done.offset.removed or done.offset.warning:
            notes.append(f"{name}: {done.offset.describe()}")
        measured.append((name, test.impact_speed_kmh, done.pulse.displacement_m))
        natives.append(done.native)
    return measured, natives, notes


# The command's reading options (argparse destinations) and the ReadOptions fields they set.
_READING_DESTS = {
    "test_speed_kmh": "impact_speed_kmh",
    "test_mass_kg": "mass_kg",
    "time_column": "time_column",
    "accel_column": "accel_columns",
    "units": "units",
    "time_units": "time_units",
    "sign": "sign",
    "channel": "channels",
    "assume_barrier": "assume_barrier",
    "keep_offset": "keep_offset",
    "onset": "detect_onset",
    "override_speed": "override_speed",
}


def _recorded_options(model: VehicleModel, args: argparse.Namespace) -> ReadOptions:
    """The command's reading options, with each of the model's recorded tests read as the
    model recorded it (speed, mass, columns, units, sign, barrier assumption, offset, onset)
    except for what the command line gives, which overrides the record."""
    given = set(getattr(args, "_given_once", set()))
    given |= {dest for dest in _READING_DESTS if getattr(args, dest, None) is True}
    overridden = {_READING_DESTS[dest] for dest in given if dest in _READING_DESTS}
    return _read_options(args).remembering(model.test_records, overridden)


def _analysed_tests(model: VehicleModel, args: argparse.Namespace) -> list[str]:
    """The tests sensitivity and predict read: ``--tests``, default the model's own
    identification tests (as recorded, else its ``source_tests``)."""
    if args.tests is not None:
        return args.tests
    return model.recorded_paths("identification") or model.source_tests


def run_sensitivity(args: argparse.Namespace) -> int:
    """``lpm sensitivity``: derivatives, standard errors, identifiability, prediction bands."""
    from lpm.analysis.sensitivity import analyse
    from lpm.reports.sensitivity import write_outputs

    inputs = [Path(args.model), *_effect_files(args)]
    with staged_outputs(args.out, inputs=inputs) as out:
        model = _load_model(args.model, args)
        inputs += _inputs(_analysed_tests(model, args))
        measured, _, notes = _measurements(model, args)
        for speed in args.v0 or []:
            _warn_if_extrapolating(model, speed)
        result = analyse(model, measured, args.v0 or [])
        document = write_outputs(result, out)
    std = document["std_error"]
    for name in document["parameters"]:
        value = document["values"][name]
        se = std[name]
        text = f"{se:.3g}" if se is not None else document["std_error_reason"].get(name, "n/a")
        print(f"{name:<6} {value:12.5g}  std error {text}")
    for combination in document["weak_combinations"]:
        print(f"weak: {combination}")
    for note in notes:
        print(f"note: {note}")
    print(f"written {args.out}/sensitivity.json, report.md and figures")
    return 0


def run_predict(args: argparse.Namespace) -> int:
    """``lpm predict``: every metric at each speed with its 95 % band; CSV, JSON, figure."""
    from lpm.analysis.predict import RULES, SpeedConvention, identification_speeds, predict
    from lpm.reports.predict import write_outputs

    inputs = [Path(args.model), *_effect_files(args)]
    with staged_outputs(args.out, inputs=inputs) as out:
        model = _model_for_speeds(args)
        # the no-damage speed is a single-speed model's assumption (two set their own)
        single = len(identification_speeds(model)) == 1
        if single and not 0 <= args.no_damage_speed < min(args.v0):
            raise LpmInputError(
                "--no-damage-speed",
                f"must be at least 0 and below every --v0, got {args.no_damage_speed:g} km/h",
            )
        inputs += _inputs(_analysed_tests(model, args))
        measured, natives, notes = _measurements(model, args)
        observed = [pulse_metrics(n, args.free_flight, args.restraint) for n in natives]
        result = predict(
            model,
            args.v0,
            measured,
            args.free_flight,
            args.restraint,
            measured_metrics=observed,
            convention=SpeedConvention(args.convention, args.no_damage_speed),
        )
        write_outputs(result, out)
    names = [n for n in METRIC_NAMES if n != "impact_speed_kmh"]
    for p in result.predictions:
        for warning in p.metrics.warnings:
            _warn(f"{p.impact_speed_kmh:g} km/h: {warning}")
        print(
            f"{p.impact_speed_kmh:g} km/h by {RULES[p.rule]}"
            + (f"  ({p.warning})" if p.warning else "")
        )
        for name in names:
            value = in_label_unit(name, getattr(p.metrics, name))
            low, high = in_label_unit(name, p.low(name)), in_label_unit(name, p.high(name))
            band = f"[{low:.4g}, {high:.4g}]" if math.isfinite(value) else ""
            print(f"  {METRIC_LABELS[name]:<32} {format_metric(value, '.4g', 10)}  {band}")
    for warning in result.warnings:
        _warn(warning)
    for note in notes + result.notes:
        print(f"note: {note}")
    print(f"written {args.out}/predictions.csv, predictions.json, predictions.png")
    return 0


def _require_stable_design(
    variant: VehicleModel, speeds_kmh: Sequence[float], vary: Sequence[str]
) -> None:
    """Refuse a design whose variant is too stiff for the model's step at a design speed:
    ``lpm simulate`` would refuse its model.json, and its metrics would be the unstable
    scheme's."""
    for speed in speeds_kmh:
        limit = variant.step_limit_s(speed)
        if limit < variant.dt_s:
            raise LpmInputError(
                "--vary " + " ".join(vary),
                f"the design reached a variant too stiff for the model's step: its "
                f"{variant.integrator} stability limit at {speed:g} km/h is {limit:.3g} s, "
                f"below the step of {variant.dt_s:g} s (so its metrics are the scheme's, not "
                "the crash's); vary other parameters or fewer",
            )


def run_design(args: argparse.Namespace) -> int:
    """``lpm design``: the variant that minimises the peak or the OLC under a crush limit."""
    from lpm.analysis.design import design
    from lpm.reports.design import write_outputs

    with staged_outputs(args.out, inputs=[Path(args.model), *_effect_files(args)]) as out:
        model = _model_for_speeds(args)
        result = design(
            model,
            args.v0,
            args.vary,
            args.max_crush,
            args.minimize,
            max_peak_g=args.max_peak,
            max_restitution=args.max_restitution,
            max_olc_g=args.max_olc,
        )
        _require_stable_design(result.variant, args.v0, args.vary)
        write_outputs(result, out)
    print(f"Ipopt: {result.status} ({result.iterations} iterations, {result.seconds:.1f} s)")
    for change in result.changes:
        print(f"  changed: {change.describe()}")
    for speed, before, after in zip(result.speeds_kmh, result.before, result.after, strict=True):
        print(f"{speed:g} km/h")
        for line in _metric_table([("base", before), ("design", after)])[1:]:
            print(line)
    for note in result.notes:
        print(f"note: {note}")
    for warning in result.warnings:
        _warn(warning)
    print(f"written {args.out}/design.json, model.json, design.png")
    return 0


def run_discover(args: argparse.Namespace) -> int:
    """``lpm discover``: find the gap, name the missing effects in turn, add them, say what is
    left."""
    from lpm.analysis.discover import candidate_library, discover
    from lpm.reports.discover import write_outputs

    extra = _user_effects(args)
    names = args.effects
    candidate_library(names, extra)  # unknown names are refused before anything runs
    read_options = _read_options(args)
    integrator = args.integrator or DEFAULT_SCHEME
    if args.model is not None:
        # The tests an identified model recorded, read as it recorded them, on its scheme.
        model = _load_model(args.model, args)
        integrator = args.integrator or model.integrator
        tests = list(args.tests or model.recorded_paths("identification"))
        recorded_verify = model.recorded_paths("verification")
        verify = list(args.verify if args.verify is not None else recorded_verify)
        if not tests:
            raise LpmInputError(args.model, "the model records no identification tests")
        read_options = _recorded_options(model, args)
    else:
        tests, verify = _series(args)
    inputs = _inputs(tests + verify) + _effect_files(args)
    with staged_outputs(args.out, inputs=inputs) as out:
        result = discover(
            tests,
            verify,
            seed=args.seed,
            effects=names,
            extra_effects=extra,
            workers=args.workers,
            progress=True,
            read_options=read_options,
            bounds=args.bounds,
            epochs=args.epochs,
            starts=args.starts,
            integrator=integrator,
            cest=args.cest,
        )
        document = write_outputs(result, out)
    confidence = document["confidence"]
    print(
        f"verdict: {document['verdict']}"
        + ("" if confidence is None else f" (confidence {confidence:.3g})")
    )
    print(f"effects: {', '.join(document['effects']) or 'none'}")
    if document["ambiguous_between"]:
        print(f"not separable: {', '.join(document['ambiguous_between'])}")
    if document["next_test"]:
        t = document["next_test"]
        print(
            f"next test: a barrier test at {t['impact_speed_kmh']:g} km/h separates them best "
            f"({t['metric']}: {t['predicted'][0]:.4g} against {t['predicted'][1]:.4g})"
        )
    for warning in document["warnings"]:
        _warn(warning)
    print(
        f"gap (identification Etot): {document['gap_before']:.5g} -> {document['gap_after']:.5g}"
        f" ({100 * document['gap_shrink']:.1f} % smaller; floor {document['floor']['total']:.3g})"
    )
    for before, after in zip(
        document["verification_before"], document["verification_after"], strict=True
    ):
        print(f"verification {before['test']}: E {before['E']:.5g} -> {after['E']:.5g}")
    for number, step in enumerate(document["steps"], 1):
        for c in step["candidates"]:
            why = "; ".join(c["reasons"])
            print(
                f"  step {number}: {c['effect']}: Etot {c['objective']:.5g} "
                f"(base {c['base_objective']:.5g}), probability {c['probability']:.3g}, "
                f"{c['verdict']}" + (f": {why}" if why else "")
            )
    if document["unexplained"]:
        u = document["unexplained"]
        print(
            f"unexplained: {u['times_floor']:.3g} times the floor, largest in {u['test']}, "
            f"{u['phase']}, {u['time_window_s'][0] * 1e3:.0f}-{u['time_window_s'][1] * 1e3:.0f} ms"
        )
    for note in document["notes"]:  # as discovery.json and report.md hold them
        print(f"  {note}")
    print(f"written {args.out}/discovery.json, model.json, report.md and figures")
    return 0


def _version() -> str:
    try:
        return version("lpm")
    except PackageNotFoundError:  # run from a source tree that is not installed
        return "unknown (not installed)"


def run_fleet(args: argparse.Namespace) -> int:
    """``lpm fleet``: every vehicle of a manifest on Dask; exit 1 when some vehicle failed."""
    from lpm.fleet_run import fleet

    names = (
        "workers",
        "scheduler",
        "seed",
        "discover",
        "starts",
        "assume_barrier",
        "integrator",
        "keep_offset",
        "onset",
        "cest",
    )
    options = {k: getattr(args, k) for k in names}
    try:
        table = fleet(args.manifest, args.out, epochs=args.epochs, progress=True, **options)
    except KeyboardInterrupt:
        print("lpm: interrupted; finished vehicles are kept, run again to resume", file=sys.stderr)
        return INTERRUPTED
    return 0 if (table["status"] == "ok").all() else 1


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command."""
    parser = _Parser(prog="lpm", description=__doc__)
    parser.add_argument("--version", action="version", version=f"lpm {_version()}")
    commands = parser.add_subparsers(
        dest="command", required=True, metavar="COMMAND", parser_class=_CommandParser
    )

    pre = commands.add_parser("preprocess", help="filter, crop and integrate crash tests")
    pre.add_argument(
        "tests",
        nargs="*",
        metavar="TEST",
        help="EV5 export folder, .EV5 file, .zip, or CSV (default: embedded series)",
    )
    pre.add_argument("--out", required=True, help="output folder")
    classes = ", ".join(str(c) for c in J211_CLASSES)
    pre.add_argument(
        "--cfc", type=_cfc, default=DEFAULT_CFC, help=f"SAE J211 class: {classes} (180)"
    )
    pre.add_argument("--dt", type=_positive, default=DEFAULT_DT_S, help="model step [s] (0.00125)")
    pre.add_argument(
        "--channel",
        type=int,
        action="append",
        help="EV5 curve or ISO-MME channel number (repeatable)",
    )
    _add_reading_arguments(pre, barrier=False)
    pre.set_defaults(run=run_preprocess)

    sim = commands.add_parser("simulate", help="simulate a crash with a model")
    sim.add_argument("model", metavar="MODEL", help="'paper' or a model.json")
    sim.add_argument(
        "--v0",
        type=_speed_kmh,
        required=True,
        help=f"impact speed [km/h], up to {MAX_SPEED_KMH:g}",
    )
    sim.add_argument("--out", required=True, help="output CSV file (a PNG is written beside it)")
    sim.add_argument("--duration", type=_positive, help="fixed duration [s] (default: until x = 0)")
    sim.add_argument("--dt", type=_positive, help="override the model's step [s]")
    sim.add_argument(
        "--integrator", choices=("euler", "rk4", "averaged"), help="override the integrator"
    )
    sim.add_argument(
        "--set",
        type=_assignment,
        action="append",
        metavar="NAME=VALUE",
        help="run a variant with a parameter (an effect's too) set to a value (repeatable)",
    )
    sim.add_argument(
        "--scale",
        type=_assignment,
        action="append",
        metavar="NAME=FACTOR",
        help="run a variant with a parameter scaled by a factor (repeatable)",
    )
    _add_effects_from(sim, "that MODEL holds")
    sim.set_defaults(run=run_simulate)

    ide = commands.add_parser("identify", help="two-stage identification (Firefly/HS, Ipopt)")
    _add_series_arguments(ide)
    ide.add_argument(
        "--stage",
        choices=("both", "global", "local"),
        default="both",
        help="both stages (default), the paper's global search only, or Ipopt only",
    )
    ide.add_argument("--dt", type=_positive, default=DEFAULT_DT_S, help="model step [s] (0.00125)")
    ide.add_argument(
        "--start",
        metavar="MODEL",
        help="with --stage local: refine this model.json (or 'paper') instead of the box centre",
    )
    _add_effects_from(ide, "that the --start MODEL holds")
    ide.set_defaults(run=run_identify)

    sen = commands.add_parser("sensitivity", help="sensitivity and Jacobian analysis")
    sen.add_argument("model", metavar="MODEL", help="a model.json from lpm identify, or 'paper'")
    sen.add_argument(
        "--v0", type=_speed_kmh, nargs="*", metavar="KMH", help="impact speeds [km/h] to analyse"
    )
    sen.add_argument(
        "--tests",
        nargs="*",
        metavar="TEST",
        help="measurements for the statistics (default: the model's own tests)",
    )
    sen.add_argument("--out", required=True, help="output folder")
    _add_reading_arguments(sen, aliases=False)
    _add_effects_from(sen, "that MODEL holds")
    sen.set_defaults(run=run_sensitivity)

    pre_ = commands.add_parser("predict", help="every metric at any speed, with 95 %% bands")
    pre_.add_argument("model", metavar="MODEL", help="a model.json from lpm identify, or 'paper'")
    pre_.add_argument(
        "--v0", type=_speed_kmh, nargs="+", required=True, metavar="KMH", help="impact speeds"
    )
    pre_.add_argument(
        "--tests",
        nargs="*",
        metavar="TEST",
        help="measurements for the covariance (default: the model's own tests)",
    )
    pre_.add_argument("--out", required=True, help="output folder")
    pre_.add_argument(
        "--free-flight",
        type=_positive,
        default=FREE_FLIGHT_M,
        metavar="M",
        help=f"OLC free-flight distance [m] ({FREE_FLIGHT_M:g})",
    )
    pre_.add_argument(
        "--restraint",
        type=_positive,
        default=RESTRAINT_M,
        metavar="M",
        help=f"OLC restraint distance [m] ({RESTRAINT_M:g})",
    )
    pre_.add_argument(
        "--convention",
        choices=CONVENTIONS,
        default="campbell",
        help="how a model identified at one speed predicts at others: Campbell's linear "
        "crush-speed relation (default) or the energy of its force-crush curve",
    )
    pre_.add_argument(
        "--no-damage-speed",
        type=_number,
        default=NO_DAMAGE_SPEED_KMH,
        metavar="KMH",
        help=f"Campbell's no-damage speed [km/h] ({NO_DAMAGE_SPEED_KMH:g}; the band holds "
        f"{NO_DAMAGE_RANGE_KMH[0]:g}-{NO_DAMAGE_RANGE_KMH[1]:g})",
    )
    _add_reading_arguments(pre_, aliases=False)
    _add_effects_from(pre_, "that MODEL holds")
    pre_.set_defaults(run=run_predict)

    des = commands.add_parser("design", help="the variant with the lowest peak under a crush limit")
    des.add_argument("model", metavar="MODEL", help="a model.json, or 'paper'")
    des.add_argument(
        "--v0", type=_speed_kmh, nargs="+", required=True, metavar="KMH", help="impact speeds"
    )
    des.add_argument(
        "--minimize",
        choices=("peak", "olc"),
        default="peak",
        help="the peak deceleration or the occupant load criterion (peak)",
    )
    des.add_argument(
        "--max-crush", type=_positive, required=True, metavar="M", help="crush limit [m]"
    )
    des.add_argument(
        "--max-peak",
        type=_positive,
        metavar="G",
        help="cap on the deceleration at every step [g] (default: none)",
    )
    des.add_argument(
        "--max-restitution",
        type=_positive,
        metavar="E",
        help="cap on the restitution, rebound over impact speed [-] (default: none)",
    )
    des.add_argument(
        "--max-olc",
        type=_positive,
        metavar="G",
        help="cap on the occupant load criterion [g], with --minimize peak (default: none)",
    )
    des.add_argument(
        "--vary", nargs="+", required=True, metavar="NAME", help="parameters the design may change"
    )
    des.add_argument("--out", required=True, help="output folder")
    _add_effects_from(des, "that MODEL holds")
    des.set_defaults(run=run_design)

    dis = commands.add_parser("discover", help="find, name and add the missing effects")
    _add_series_arguments(dis)
    dis.add_argument(
        "--effects",
        nargs="*",
        metavar="NAME",
        help=f"candidate effects (default: all of {', '.join(sorted(EFFECTS))}, the installed "
        "lpm.effects entry points' and those of --effects-from)",
    )
    _add_effects_from(dis, "as candidates besides the library's")
    dis.add_argument(
        "--model",
        metavar="MODEL",
        help="an identified model.json: its recorded identification and verification tests, "
        "read as it recorded them (tests, --verify and reading options given override them)",
    )
    dis.add_argument(
        "--workers",
        type=_at_least(1),
        default=1,
        help="processes for the refits, at least 1 (1: in this process)",
    )
    dis.set_defaults(run=run_discover)

    fle = commands.add_parser("fleet", help="identify every vehicle of a manifest on Dask")
    fle.add_argument(
        "manifest",
        metavar="MANIFEST",
        help="CSV: vehicle, test, role[, v0_kmh, mass_kg, barrier, time_column, accel_column, "
        "units, time_units, sign]",
    )
    fle.add_argument("--out", required=True, help="output folder")
    fle.add_argument("--workers", type=int, help="local worker processes (the number of cores)")
    fle.add_argument(
        "--scheduler", metavar="ADDRESS", help="existing Dask scheduler tcp://HOST:PORT"
    )
    fle.add_argument("--seed", type=_at_least(0), default=0, help="random seed, at least 0 (0)")
    fle.add_argument("--discover", action="store_true", help="run lpm discover per vehicle")
    fle.add_argument("--epochs", type=int, default=268, help="global-stage epochs (268)")
    fle.add_argument(
        "--starts", type=int, help="K further starts for Ipopt (2), as identify --starts"
    )
    fle.add_argument(
        "--assume-barrier",
        action="store_true",
        help="use CSV pulses and tests of unknown configuration as rigid-barrier tests",
    )
    fle.add_argument(
        "--integrator",
        choices=SCHEMES,
        help="the models' scheme, as for lpm identify (averaged); not with --discover",
    )
    fle.add_argument(
        "--cest",
        choices=CEST_RULES,
        default=CEST_RULES[0],
        help="Cest of every identification, as for lpm identify (measured)",
    )
    _add_preprocessing_arguments(fle)
    fle.set_defaults(run=run_fleet)

    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``lpm``; bad input gives one line on stderr and exit status 2, Ctrl-C one line and
    exit status 130, with no files written in either case."""
    try:
        args = build_parser().parse_args(argv)
        status = args.run(args)
        sys.stdout.flush()  # a closed pipe shows here, not at the interpreter's exit
        return status
    except LpmInputError as exc:
        print(f"lpm: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("lpm: interrupted", file=sys.stderr)
        return INTERRUPTED
    except BrokenPipeError:  # ``lpm ... | head``: the reader has gone; the outputs are written
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no error at exit
        return BROKEN_PIPE


if __name__ == "__main__":
    sys.exit(main())
