"""Two-stage identification: Firefly/HS global start, Ipopt refinement with true constraints.

The identification tests are preprocessed as in the paper; Cest is fitted through their
measured maximum crushes; stage 1 is the paper's method (:mod:`lpm.fit.global_stage`); stage 2
refines from the best and from the K best distinct fireflies (:mod:`lpm.fit.local_stage`). The
answer is the best of the candidates that satisfy every constraint of the local stage, judged
by Etot on the exact model: a failed or worse refinement never replaces a better stage-1
answer.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from lpm.errors import LpmInputError
from lpm.fit import DEFAULT_SCHEME, SINGLE_SPEED_SPREAD_STARTS, result_json
from lpm.fit.cest import EXACT_M, fit_cest
from lpm.fit.effect_fit import SCREEN_FACTOR, spread_starts
from lpm.fit.global_stage import PAPER_EPOCHS, GlobalResult, run_global
from lpm.fit.local_stage import (
    LocalOptions,
    LocalResult,
    default_options,
    distinct_starts,
    end_prior,
    run_local,
)
from lpm.fit.objective import Measurement, displacement_error
from lpm.fit.problem import IdentificationProblem, cest_name
from lpm.fit.recorded import recorded_pulse
from lpm.io.reader import ReadOptions, barrier_note, read_test, test_name
from lpm.model.effects import Effect
from lpm.model.parameters import (
    PAPER_CEST,
    PAPER_MASS_KG,
    PARAMETER_NAMES,
    UPPER_BOUNDS,
    Cest,
    ParameterInfo,
    table1_info,
)
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel
from lpm.signal.preprocess import (
    DEFAULT_DT_S,
    PreprocessedTest,
    PreprocessOptions,
    preprocess,
    require_stop,
)
from lpm.signal.pulse import Pulse

Stage = Literal["both", "global", "local"]
Bounds = Literal["auto", "data", "paper"]
SCALING = [PARAMETER_NAMES.index(name) for name in ("h1_d", "h2_d", "h3_d", "h1_k", "h2_k", "h3_k")]
HEIGHTS = slice(0, 8)
SPRING_HEIGHTS, DAMPER_HEIGHTS = range(0, 4), range(4, 8)
MIDDLE_SCALING = [PARAMETER_NAMES.index(name) for name in ("h2_d", "h2_k")]
DAMPER_SCALING_KNOTS = [PARAMETER_NAMES.index(name) for name in ("h1_d", "h2_d", "h3_d")]
SPRING_SCALING_KNOTS = [PARAMETER_NAMES.index(name) for name in ("h1_k", "h2_k", "h3_k")]
UPPER_SCALING = [PARAMETER_NAMES.index(name) for name in ("h3_d", "h3_k")]
# A parameter within this share of its bound's span is reported as on the bound.
ON_BOUND_SHARE = 1e-6
# A parameter this close to a bound (share of the span) is probed: moved as far beyond it, does
# the fit improve? Then the bound, not the data, set its value.
NEAR_BOUND_SHARE = 1e-2
# ... and it is named when Etot falls by more than this share there (the tolerance of a fixed
# point of the Ipopt stage: a restart from the answer may gain as much).
HELD_BACK_GAIN = 1e-3
ENERGY_MARGIN = 2.0
# A test's peak deceleration missed by more than this share is warned of (a quarter, as
# predict's note on a wide peak band).
PEAK_WARNING_SHARE = 0.25
FEASIBILITY_TOLERANCE = 1e-9
# Where an identified Cest may lie, as multiples of the curve through the measured crushes: at
# least the crush (the curves describe the whole crash), at most half as much again.
CEST_RANGE = (1.0, 1.5)
CestRule = Literal["measured", "identified", "absolute"]
BASIN_SHARE = 0.05


# The start of the warning a local stage whose best run did not meet Ipopt's strict tolerance
# gives (recognised by discover, whose forward-Euler baseline never meets it by design).
NOT_CONVERGED = "the Ipopt stage did not converge"


@dataclass
class TestData:
    """A preprocessed test with its name, as identification uses it."""

    name: str
    path: str
    done: PreprocessedTest
    note: str = ""
    reading: dict = field(default_factory=dict)

    def record(self, role: str) -> dict:
        """What a model records of this test
        (:attr:`lpm.model.vehicle.VehicleModel.test_records`): where it is, its role, speed,
        mass, configuration and the options it was read with."""
        test = self.done.test
        return {
            "path": str(Path(self.path).resolve()),
            "role": role,
            "impact_speed_kmh": test.impact_speed_kmh,
            "mass_kg": test.mass_kg,
            "configuration": test.test_type,
            "assumed_barrier": not test.is_barrier,
            "reading": dict(self.reading),
        }

    @property
    def notes(self) -> list[str]:
        """What was assumed or done in reading and preprocessing it."""
        offset = self.done.offset
        reported = offset.removed or offset.significant or offset.offset_g is None
        lines = [self.note] if self.note else []
        lines += [f"{self.name}: {offset.describe()}"] if reported else []
        if self.done.onset_s:
            lines.append(f"{self.name}: impact detected at t = {1e3 * self.done.onset_s:.2f} ms")
        return lines

    @property
    def warnings(self) -> list[str]:
        """What a user must know of it: a sensor that looks mis-zeroed."""
        warning = self.done.offset.warning
        return [f"{self.name}: {warning}"] if warning else []

    @property
    def measurement(self) -> Measurement:
        """The displacement on the model grid."""
        pulse = self.done.pulse
        return Measurement(self.name, self.done.test.impact_speed_kmh, pulse.displacement_m)


@dataclass
class IdentificationResult:
    """Everything an identification produced. One read back from its JSON form
    (:meth:`from_dict`) has no ``problem`` and no tests' data. ``cest_rule`` is the Cest rule
    it ran with (None in a file written before it was recorded), ``cest_identified_at_kmh``
    the speeds at which the answer's Cest was identified (none where Cest is the curve through
    the measured crushes, or the global stage's answer held it there)."""

    model: VehicleModel
    problem: IdentificationProblem | None
    identification: list[TestData]
    verification: list[TestData]
    global_result: GlobalResult | None
    local_result: LocalResult | None
    chosen_stage: str
    seed: int | None
    seconds: float
    cest_note: str
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    stage_choice: dict[str, dict] = field(default_factory=dict)
    cest_rule: str | None = None
    cest_identified_at_kmh: tuple[float, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """The JSON form of a result computed in this process (its tests and problem at hand;
        result.json is it with the report's comparisons with the measurements): the answer's
        parameters, Etot per test, E per verification test, the tests, the free parameters and
        constraints, then :meth:`answer_dict`."""
        per_test = self.per_test_errors()
        total = float(np.sum(per_test))
        return {
            "parameters": self.model.parameters,
            "objective": {
                "total": total,
                "per_test": [
                    {
                        "test": data.name,
                        "impact_speed_kmh": data.done.test.impact_speed_kmh,
                        "E": float(e),
                        "share": float(e / total) if total > 0 else 0.0,
                        "share_percent": float(100 * e / total) if total > 0 else 0.0,
                    }
                    for data, e in zip(self.identification, per_test, strict=True)
                ],
            },
            "verification": [
                {
                    "test": data.name,
                    "impact_speed_kmh": data.done.test.impact_speed_kmh,
                    "E": float(e),
                }
                for data, e in zip(self.verification, self.verification_errors(), strict=True)
            ],
            "mass_kg": self.model.mass_kg,
            "dt_s": self.model.dt_s,
            "integrator": self.model.integrator,
            "tests": [data.path for data in self.identification],
            "verification_tests": [data.path for data in self.verification],
            "free_parameters": self.problem.free_names,
            "constraints": [f"{a} <= {b}" for a, b in self.problem.physics],
            **self.answer_dict(),
        }

    def answer_dict(self) -> dict[str, Any]:
        """The part of :meth:`to_dict` that needs neither the tests nor the problem: every
        stage with its points (:mod:`lpm.fit.result_json`), how the answer was chosen, Cest,
        seed, time, the model, notes and warnings. It is all :meth:`from_dict` reads, so a
        result read back gives it again."""
        cest = self.model.cest
        stages = []
        if self.global_result is not None:
            stages.append(
                result_json.global_stage(self.global_result, self.stage_choice.get("global"))
            )
        if self.local_result is not None:
            stages.append(
                result_json.local_stage(self.local_result, self.stage_choice.get("local"))
            )
        return {
            "stages": stages,
            "chosen_stage": self.chosen_stage,
            "stage_choice": self.stage_choice,
            "cest": {
                "a": cest.a,
                "b": cest.b,
                "c": cest.c,
                "r2": cest.r2,
                "note": self.cest_note,
                "rule": self.cest_rule,
                "identified_at_kmh": list(self.cest_identified_at_kmh),
            },
            "seed": self.seed,
            "seconds": self.seconds,
            "model": self.model.to_dict(),
            "notes": self.notes,
            "warnings": self.warnings,
        }

    @classmethod
    def from_dict(
        cls, data: dict[str, Any], source: str = "result.json", effects: tuple[Effect, ...] = ()
    ) -> IdentificationResult:
        """A result from :meth:`to_dict`'s form (or result.json, or :meth:`answer_dict`'s):
        every field but those of the data, which it does not hold (``problem`` None, no
        ``identification`` and ``verification`` tests; their paths are ``data["tests"]`` and
        ``data["verification_tests"]``); the model's effects as for
        :meth:`lpm.model.vehicle.VehicleModel.from_dict`. Bad content raises LpmInputError
        naming ``source``."""
        try:
            stages = {stage["name"]: stage for stage in data["stages"]}
            return cls(
                model=VehicleModel.from_dict(data["model"], source, effects),
                problem=None,
                identification=[],
                verification=[],
                global_result=result_json.global_result(stages["global"])
                if "global" in stages
                else None,
                local_result=result_json.local_result(stages["local"])
                if "local" in stages
                else None,
                chosen_stage=str(data["chosen_stage"]),
                seed=data["seed"],
                seconds=float(data["seconds"]),
                cest_note=str(data["cest"]["note"]),
                notes=list(data["notes"]),
                warnings=list(data["warnings"]),
                stage_choice=dict(data["stage_choice"]),
                cest_rule=data["cest"].get("rule"),
                cest_identified_at_kmh=tuple(
                    float(s) for s in data["cest"].get("identified_at_kmh", ())
                ),
            )
        except LpmInputError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise LpmInputError(source, f"not a valid result file (missing or bad {exc})") from None

    def per_test_errors(self) -> np.ndarray:
        """E_n of the identification tests for the answer (exact model)."""
        return self.problem.errors_of(self.model)

    def verification_errors(self) -> list[float]:
        """E of each verification test for the answer (exact model)."""
        return [verification_error(self.model, data) for data in self.verification]

    def measured(self) -> list[tuple[str, float, np.ndarray]]:
        """The identification tests as the sensitivity analysis and the predictions take them:
        (name, impact speed [km/h], displacement on the model grid)."""
        return [
            (d.name, d.done.test.impact_speed_kmh, d.done.pulse.displacement_m)
            for d in self.identification
        ]


def simulate_like(model: VehicleModel, data: TestData) -> Pulse:
    """A model's crash (with or without an effect) over the time span of a measured test."""
    measured = data.done.pulse
    return simulate(
        model, data.done.test.impact_speed_kmh, duration_s=(measured.time_s.size - 1) * model.dt_s
    )


def verification_error(model: VehicleModel, data: TestData) -> float:
    """E (Eq. 9) of a test the model was not identified from."""
    return displacement_error(
        simulate_like(model, data).displacement_m, data.done.pulse.displacement_m
    )


def load_tests(
    paths: Sequence[str], options: PreprocessOptions, role: str, read_options: ReadOptions
) -> list[TestData]:
    """Read and preprocess tests; a test that is not a rigid-barrier test is refused (one of
    blank or unknown configuration, or a CSV pulse, only without ``assume_barrier``), and so is
    one in which the car never stops (:func:`lpm.signal.preprocess.require_stop`)."""
    tests = []
    for path in paths:
        own = read_options.for_path(path)
        test = read_test(path, own)
        name = test_name(path)
        note = "; ".join(filter(None, [barrier_note(test, name, own, role), *test.warnings]))
        done = preprocess(test, replace(options, **own.preprocessing()))
        require_stop(done)
        tests.append(TestData(name, str(path), done, note, own.recorded()))
    seen: dict[str, str] = {}
    for test in tests:
        if test.name in seen:
            raise LpmInputError(
                test.path,
                f"a second test named {test.name} (the first: {seen[test.name]}); every test "
                "needs its own name",
            )
        seen[test.name] = test.path
    return tests


def energy_ratios(mass_kg: float, cest: Cest, impact_speed_kmh: float) -> tuple[float, float]:
    """How much stiffer and more damped a vehicle is than the paper's Taurus, by the energy
    balance at an impact speed: the mean crush force is about m v0^2 / (2 C), so the stiffness
    scale is m v0^2 / C^2 and the damping scale (critical damping of that stiffness) 2 m v0 / C;
    their ratios to the paper's (1591 kg, its Cest) at the same speed."""
    crush, paper_crush = float(cest(impact_speed_kmh)), float(PAPER_CEST(impact_speed_kmh))
    mass = mass_kg / PAPER_MASS_KG
    return mass * (paper_crush / crush) ** 2, mass * paper_crush / crush


def energy_factors(mass_kg: float, cest: Cest, impact_speed_kmh: float) -> tuple[float, float]:
    """How many times the spring and the damper height bounds of Table 1 are widened for
    these tests: :data:`ENERGY_MARGIN` times :func:`energy_ratios`, never below 1 (Table 1 fits
    the paper's car and anything softer). The margin: the energy scale underestimates a change
    of stiffness, since the damper takes its share (docs/decisions/search-box.md)."""
    ratios = energy_ratios(mass_kg, cest, impact_speed_kmh)
    stiffness, damping = (max(1.0, ENERGY_MARGIN * r) for r in ratios)
    return stiffness, damping


def vehicle_info(
    info: tuple[ParameterInfo, ...], mass_kg: float, cest: Cest, impact_speed_kmh: float
) -> tuple[ParameterInfo, ...]:
    """Bounds from the data: the spring and damper height bounds of ``info`` times
    :func:`energy_factors` at the middle identification speed."""
    stiffness, damping = energy_factors(mass_kg, cest, impact_speed_kmh)
    info = list(info)
    for indices, factor, kind in (
        (SPRING_HEIGHTS, stiffness, "stiffness"),
        (DAMPER_HEIGHTS, damping, "damping"),
    ):
        if factor <= 1.0:
            continue
        for i in indices:
            info[i] = replace(
                info[i],
                upper=info[i].upper * factor,
                why=(info[i].why + "; " if info[i].why else "")
                + f"bound widened {factor:.3g} times by the energy balance at "
                f"{impact_speed_kmh:g} km/h (the {kind} scale m v0^2 / C^2 or 2 m v0 / C "
                "against the paper's car)",
            )
    return tuple(info)


def knot_info(
    info: tuple[ParameterInfo, ...], scaling_speeds_kmh: Sequence[float], by_fastest: bool = False
) -> tuple[ParameterInfo, ...]:
    """Scaling knots bounded by Table 1's own rule at the tests' speeds: Table 1's bounds of
    the knots, 4.3, 9 and 13.41, are the paper's scaling speeds 15.5, 32.4 and 48.3 km/h in
    m/s, so each free knot is bounded by its scaling speed in m/s, never below its Table 1
    bound (not every knot by the largest, 13.41: docs/decisions/search-box.md). With
    ``by_fastest`` (breakpoints at one crush, where the force at a crush scales with the speed
    alone) every knot is bounded by the fastest scaling speed in m/s."""
    info = list(info)
    fastest = max(scaling_speeds_kmh)
    for group in (DAMPER_SCALING_KNOTS, SPRING_SCALING_KNOTS):
        for i, own in zip(group, scaling_speeds_kmh, strict=True):
            speed = fastest if by_fastest else own
            bound = max(info[i].upper, speed / 3.6)
            if info[i].free and bound > info[i].upper:
                info[i] = replace(
                    info[i],
                    upper=bound,
                    why=(info[i].why + "; " if info[i].why else "")
                    + f"bound {bound:.4g}: {'the fastest' if by_fastest else 'its'} scaling speed "
                    f"{speed:g} km/h in m/s, as Table 1's bounds are the paper's speeds in m/s",
                )
    return tuple(info)


def two_speed_info(low_kmh: float, high_kmh: float) -> tuple[ParameterInfo, ...]:
    """The two-speed rule: the scaling functions pass through the two speeds, linear between
    them and flat outside (the scaling speeds are low, high, high + 1 km/h, the knots at the
    high speed fixed at 1: the heights carry the scaling there); the heights are bounded as in
    :func:`single_speed_info`, and the low knots by the largest Table 1 scaling bound."""
    info = list(table1_info())
    why = (
        f"two identification speeds ({low_kmh:g}, {high_kmh:g} km/h): the scaling is linear "
        "between them and flat outside, normalised to 1 at the higher speed"
    )
    for i in MIDDLE_SCALING + UPPER_SCALING:
        info[i] = replace(info[i], free=False, why=why)
    height_bound = float(UPPER_BOUNDS[HEIGHTS].max() * UPPER_BOUNDS[SCALING].max())
    for i in range(len(PARAMETER_NAMES))[HEIGHTS]:
        info[i] = replace(
            info[i], upper=height_bound, why=f"{why}: the Table 1 height bound times 13.41"
        )
    for name in ("h1_d", "h1_k"):
        i = PARAMETER_NAMES.index(name)
        info[i] = replace(info[i], upper=float(UPPER_BOUNDS[SCALING].max()), why=why)
    return tuple(info)


def single_speed_info(impact_speed_kmh: float) -> tuple[ParameterInfo, ...]:
    """The parameter description of a single-speed identification: the speed scaling fixed
    (at 1), and the spring and damper heights bounded by the Table 1 height bound times the
    largest scaling bound, since no scaling carries that factor."""
    info = list(table1_info())
    height_bound = float(UPPER_BOUNDS[HEIGHTS].max() * UPPER_BOUNDS[SCALING].max())
    for i in SCALING:
        info[i] = replace(
            info[i],
            free=False,
            why=f"single impact speed ({impact_speed_kmh:g} km/h): the speed scaling is not "
            "identifiable and is fixed at 1",
        )
    for i in range(len(PARAMETER_NAMES))[HEIGHTS]:
        info[i] = replace(
            info[i],
            upper=height_bound,
            why="single impact speed: the Table 1 height bound times the largest scaling bound "
            "(13.41), since no scaling carries that factor",
        )
    return tuple(info)


def build_problem(
    tests: list[TestData],
    dt_s: float,
    *,
    bounds: Bounds = "auto",
    warnings: list[str] | None = None,
    integrator: str = "euler",
    cest: CestRule = "measured",
) -> tuple[IdentificationProblem, str]:
    """The problem for these identification tests: Cest, scaling speeds, bounds, fixed values.

    ``bounds``: "data" widens the Table 1 height bounds by the energy balance
    (:func:`vehicle_info`) and bounds the scaling knots of three or more speeds by their speeds
    in m/s (:func:`knot_info`), "paper" keeps Table 1, "auto" decides by the tests' energy
    scale: "paper" when no height bound needs widening (:func:`energy_factors` of 1), "data"
    otherwise; the notes say which and why. What a user must know
    about the speeds (a single speed, two speeds) is appended to ``warnings``. ``integrator``
    is the identified model's scheme (:mod:`lpm.model.dynamics`). ``cest``: "measured" holds
    Cest at the curve through the measured crushes (Eq. 7), "identified" identifies it at two
    or three identification speeds (:func:`refined_cest`; otherwise it is held, with a note),
    "absolute" holds it at the deepest measured crush at every speed
    (:meth:`lpm.model.parameters.Cest.deepest`: the breakpoints at the same crush whatever the
    speed; with one speed the same as "measured").
    """
    warnings = warnings if warnings is not None else []
    speeds = [t.done.test.impact_speed_kmh for t in tests]
    crushes = [t.done.native.summary().max_crush_m for t in tests]
    masses = [t.done.test.mass_kg for t in tests]
    notes = []
    if max(masses) > 1.01 * min(masses):
        listed = ", ".join(f"{t.name} {m:g}" for t, m in zip(tests, masses, strict=True))
        warnings.append(
            f"test masses differ ({listed} kg): "
            f"the model has one mass, the first test's {masses[0]:g} kg, and the other tests "
            "are fitted as crashes of a car of that mass"
        )
    for i, first in enumerate(tests):
        for second in tests[i + 1 :]:
            one, other = first.measurement, second.measurement
            same_speed = one.impact_speed_kmh == other.impact_speed_kmh
            if same_speed and np.array_equal(one.displacement_m, other.displacement_m):
                warnings.append(
                    f"{first.name} and {second.name} are the same measurement (speed and "
                    "displacement): it counts twice in Etot"
                )
    for t in tests:
        notes += t.notes
        warnings += t.warnings
        if t.done.pulse.note:
            notes.append(f"{t.name}: {t.done.pulse.note}")
    curve, cest_note = fit_cest(speeds, crushes)
    cest_miss_m = float(np.max(np.abs(curve(np.asarray(speeds)) - np.asarray(crushes))))
    if len(tests) == len(set(speeds)) == 3 and cest_miss_m >= EXACT_M:
        warnings.append(
            f"Cest: {cest_note}: the three crushes are not monotonic in speed (or bent beyond "
            "the exponential's range), so the breakpoints do not scale with the measured crushes"
        )
    ordered = sorted(speeds)
    distinct = sorted(set(ordered))
    theta = np.zeros(len(PARAMETER_NAMES))
    info = table1_info()
    if len(distinct) == 1:
        v = ordered[0]
        scaling_speeds = (v - 1.0, v, v + 1.0)
        theta[SCALING] = 1.0
        info = single_speed_info(v)
        height_bound = info[0].upper
        notes.append(
            "single impact speed: the scaling functions are not identifiable and are fixed at "
            "1, Cest is the measured maximum crush, and the 12 setpoint parameters are "
            f"identified with spring and damper heights up to {height_bound:.4g} (the Table 1 "
            "height bound times the largest scaling bound, 13.41)"
        )
        warnings.append(
            f"single identification speed ({v:g} km/h): any other speed is extrapolated with "
            "an unknown error"
        )
    elif len(distinct) == 2:
        low, high = distinct
        scaling_speeds = (low, high, high + 1.0)
        theta[MIDDLE_SCALING + UPPER_SCALING] = 1.0
        info = two_speed_info(low, high)
        notes.append(
            f"two identification speeds: the scaling functions are linear between {low:g} and "
            f"{high:g} km/h and flat outside (knots at {low:g}, {high:g}, {high + 1:g} km/h, "
            "fixed at 1 at the higher speed); Cest with the paper's exponent"
        )
        warnings.append(
            f"two identification speeds ({low:g}, {high:g} km/h): speeds between them are "
            "interpolated and speeds beyond extrapolated, with an unknown error"
        )
    elif len(ordered) == 3:
        scaling_speeds = tuple(ordered)
    else:
        scaling_speeds = (ordered[0], float(np.median(ordered)), ordered[-1])
        if len(set(scaling_speeds)) < 3:
            scaling_speeds = (ordered[0], 0.5 * (ordered[0] + ordered[-1]), ordered[-1])
        notes.append(
            f"{len(ordered)} identification speeds: the scaling functions pass "
            f"through {', '.join(f'{s:g}' for s in scaling_speeds)} km/h"
        )
    middle = float(np.median(ordered))
    widened = vehicle_info(info, masses[0], curve, middle)
    if len(distinct) >= 3:
        widened = knot_info(widened, scaling_speeds, by_fastest=cest == "absolute")
    changed = [
        f"{item.name} {item.upper:.4g}"
        for item, before in zip(widened, info, strict=True)
        if item.upper != before.upper
    ]
    decided = f"--bounds {bounds}"
    if bounds == "auto":
        bounds = "data" if changed else "paper"
        decided += (
            f": {'widened' if changed else 'nothing widened'} by the tests' energy and speeds"
        )
    if bounds == "data" and changed:
        info = widened
        knots = ", the scaling knots by their speeds in m/s" if len(distinct) >= 3 else ""
        box = (
            f"Table 1 widened by the energy balance at {middle:g} km/h{knots}: upper bounds "
            f"{', '.join(changed)}"
        )
    elif len(distinct) >= 3:
        box = "Table 1 (the paper's car)"
    else:
        box = "Table 1 with the heights bounded as the speeds' rule says"
    notes.append(f"bounds: {box} ({decided})")
    if len(tests) != 3:
        notes.append(f"Cest: {cest_note}")
    ends = curve
    if cest == "absolute" and len(distinct) >= 2:
        ends = Cest.deepest(max(crushes))
        cest_note = (
            f"held at the deepest measured crush, {1e3 * ends.c:.1f} mm, at every speed: the "
            "breakpoints lie at the same crush whatever the impact speed (--cest absolute)"
        )
        notes.append(f"Cest: {cest_note}")
    elif cest == "absolute":
        notes.append(
            "Cest: --cest absolute changes nothing at one speed: the curve through its crush is "
            "already at the same crush whatever the speed"
        )
    template = VehicleModel(
        theta=theta,
        mass_kg=masses[0],
        cest=ends,
        scaling_speeds_kmh=scaling_speeds,
        dt_s=dt_s,
        integrator=integrator,
        source_tests=[t.path for t in tests],
        name="identified",
        parameter_info=info,
    )
    problem = IdentificationProblem(template, [t.measurement for t in tests], notes=notes)
    if cest == "identified":
        if len(distinct) in (2, 3) and cest_miss_m < EXACT_M:
            problem = refined_cest(problem, distinct)
        else:
            notes.append(
                "Cest: --cest identified changes nothing here: Cest is identified only from two "
                "or three speeds with a curve through their crushes, so it is held at the curve "
                "through the measured crushes, as with --cest measured"
            )
    return problem, cest_note


def identified_cest(
    problem: IdentificationProblem, values: np.ndarray, tests: Sequence[TestData]
) -> str:
    """Cest at each refined speed against the measured maximum crush there, in words."""
    parts = []
    for speed, cest_m in zip(problem.cest_speeds_kmh, values[problem.n_model :], strict=True):
        crushes = [
            t.done.native.summary().max_crush_m
            for t in tests
            if t.done.test.impact_speed_kmh == speed
        ]
        measured_mm = 1e3 * float(np.mean(crushes))
        parts.append(
            f"{1e3 * cest_m:.1f} mm at {speed:g} km/h (measured crush {measured_mm:.1f} mm)"
        )
    return ", ".join(parts)


def refined_cest(
    problem: IdentificationProblem, speeds_kmh: Sequence[float]
) -> IdentificationProblem:
    """The problem with Cest identified at each of ``speeds_kmh`` (ascending), between
    :data:`CEST_RANGE` times the curve through the measured maximum crushes and non-decreasing
    with speed: the breakpoints scale with Cest and the curves end at it, and a car's crashes
    need not reach its own Cest, so holding it at the measured crushes leaves even the model's
    own family outside the identified one."""
    low, high = CEST_RANGE
    at = [float(problem.template.cest(v)) for v in speeds_kmh]
    names = [cest_name(v) for v in speeds_kmh]
    problem.notes.append(
        f"Cest: identified at {', '.join(f'{v:g}' for v in speeds_kmh)} km/h between "
        f"{low:g} and {high:g} times the curve through the measured maximum crushes, "
        "non-decreasing with speed"
    )
    return replace(
        problem,
        physics=problem.physics + tuple(zip(names[:-1], names[1:], strict=True)),
        cest_speeds_kmh=tuple(float(v) for v in speeds_kmh),
        cest_bounds_m=tuple((low * c, high * c) for c in at),
    )


def identifiable_description(model: VehicleModel) -> VehicleModel:
    """The model with its description saying what the data cannot fix: each spring height
    and the spring scaling enter only as products k_i h_j (the dampers likewise), so one
    scaling knot per function is a convention. Where the middle knots h2_k, h2_d were free,
    they are recorded as held at the value found (the representative of the equivalence class
    reported), and ``lpm sensitivity`` analyses the identifiable rest."""
    info = list(model.parameter_info)
    for i in MIDDLE_SCALING:
        if info[i].free:
            info[i] = replace(
                info[i],
                free=False,
                why="only the products of the heights and the scaling enter the model: this "
                "knot is the answer's representative value, the heights carry the scale",
            )
    return replace(model, parameter_info=tuple(info))


def bound_warnings(problem: IdentificationProblem, values: np.ndarray) -> list[str]:
    """A warning for every free parameter on a bound (within a millionth of its span), and
    for every one near a bound (within 1 % of the span) that the bound holds back: moved 1 %
    of the span beyond the bound (the others unchanged), the exact model's Etot falls by more
    than 0.1 %."""
    found = []
    etot = None
    for index, (name, free, value, low, high) in enumerate(
        zip(problem.names, problem.free, values, problem.lower, problem.upper, strict=True)
    ):
        if not free:
            continue
        span = high - low
        side, bound, outward = (
            ("lower", low, -1.0) if value - low <= high - value else ("upper", high, 1.0)
        )
        distance = abs(value - bound)
        if distance <= ON_BOUND_SHARE * span:
            found.append(f"{name} = {value:.6g} is on its {side} bound ({bound:g})")
        elif distance <= NEAR_BOUND_SHARE * span:
            beyond = np.array(values, dtype=float)
            beyond[index] = bound + outward * NEAR_BOUND_SHARE * span
            etot = float(problem.total_error(values)[0]) if etot is None else etot
            moved = float(problem.total_error(beyond)[0])
            if moved < etot * (1 - HELD_BACK_GAIN):
                found.append(
                    f"{name} = {value:.6g} is held back by its {side} bound ({bound:g}): "
                    f"{100 * distance / span:.2g} % of its range from it, and moved "
                    f"{100 * NEAR_BOUND_SHARE:g} % of the range beyond it Etot falls from "
                    f"{etot:.6g} to {moved:.6g} ({100 * (etot - moved) / etot:.2g} %)"
                )
    return found


def peak_warnings(model: VehicleModel, tests: list[TestData]) -> list[str]:
    """A warning per test whose peak deceleration the model misses by more than
    :data:`PEAK_WARNING_SHARE`, the model's continuous crash recorded and filtered as the test
    was (:func:`lpm.fit.recorded.recorded_pulse`; the model's own samples would hide a damper
    step at impact and compare an unfiltered peak with a filtered one): the fit matches
    displacements, which the peak (a maximum of their second derivative) barely moves."""
    found = []
    for data in tests:
        native = data.done.native
        recorded = recorded_pulse(model, data.done, float(native.time_s[-1]))
        (measured, measured_ms), (modelled, modelled_ms) = (
            _peak(pulse) for pulse in (native, recorded)
        )
        if measured > 0 and abs(modelled / measured - 1) > PEAK_WARNING_SHARE:
            found.append(
                f"{data.name}: the model's peak deceleration, its crash recorded and filtered "
                f"as the test was, is {modelled:.3g} g at {modelled_ms:.1f} ms against "
                f"{measured:.3g} g measured at {measured_ms:.1f} ms "
                f"({100 * (modelled / measured - 1):+.0f} %): the fit matches displacements and "
                "does not determine the peak"
            )
    return found


def _peak(pulse: Pulse) -> tuple[float, float]:
    """A pulse's peak deceleration [g] and its time [ms]."""
    at = int(np.argmin(pulse.acceleration_mps2))
    return max(0.0, -float(pulse.acceleration_g[at])), 1e3 * float(pulse.time_s[at])


def feasible(problem: IdentificationProblem, values: np.ndarray) -> bool:
    """Inside the bounds and every local-stage constraint holds (a vector, or the model's
    values alone)."""
    values = problem.vectors(values)[0]
    inside = np.all(values >= problem.lower - 1e-12) and np.all(values <= problem.upper + 1e-9)
    violation = problem.violations(values, problem.physics).max(initial=-np.inf)
    scale = max(1.0, float(np.max(np.abs(values))))
    return bool(inside and violation <= FEASIBILITY_TOLERANCE * scale)


def box_starts(problem: IdentificationProblem, rng: np.random.Generator, count: int) -> list:
    """``count`` full parameter vectors spread over the box: the best by Etot of
    ``SCREEN_FACTOR`` times as many points of a Latin hypercube of the free parameters, each
    chain of the problem's ordering constraints (k1_s <= ... <= k4_s, p1_s <= p2_s, ...) sorted
    so that every start is feasible."""
    free = problem.free
    names = problem.free_names
    points = spread_starts(rng, SCREEN_FACTOR * count, problem.lower[free], problem.upper[free])
    chains: list[list[int]] = []
    for lower, upper in problem.physics:
        if lower not in names or upper not in names:
            continue
        low, high = names.index(lower), names.index(upper)
        chain = next((c for c in chains if c[-1] == low), None)
        if chain is None:
            chains.append([low, high])
        else:
            chain.append(high)
    for chain in chains:
        points[:, chain] = np.sort(points[:, chain], axis=1)
    full = problem.full(points)
    totals = problem.total_error(full)
    order = np.argsort(np.where(np.isfinite(totals), totals, np.inf), kind="stable")
    return [full[i] for i in order[:count]]


def basin_warning(problem: IdentificationProblem, runs: Sequence) -> str | None:
    """A warning when the converged runs of the local stage end in basins more than
    :data:`BASIN_SHARE` apart in Etot: the best is kept, and another seed may find another."""
    ends = sorted(
        float(problem.total_error(run.values)[0]) for run in runs if run.usable and run.converged
    )
    basins: list[float] = []
    for end in ends:
        if not basins or end > (1.0 + BASIN_SHARE) * basins[-1]:
            basins.append(end)
    if len(basins) < 2:
        return None
    return (
        f"the {len(runs)} Ipopt runs ended in {len(basins)} basins "
        f"(Etot {', '.join(f'{b:.4g}' for b in basins)}; the next {basins[1] / basins[0] - 1:.0%}"
        " above the best): the best is kept; another seed may find another basin"
    )


def identify(
    identification_paths: Sequence[str],
    verification_paths: Sequence[str] = (),
    *,
    seed: int | None = 0,
    stage: Stage = "both",
    epochs: int = PAPER_EPOCHS,
    starts: int = 2,
    dt_s: float = DEFAULT_DT_S,
    progress: bool = False,
    local_options: LocalOptions | None = None,
    start_model: VehicleModel | None = None,
    read_options: ReadOptions | None = None,
    bounds: Bounds = "auto",
    integrator: str = DEFAULT_SCHEME,
    cest: CestRule = "measured",
) -> IdentificationResult:
    """Identify the single-mass model from crash tests.

    Parameters
    ----------
    identification_paths, verification_paths : sequences of str
        Tests (EV5 exports or CSV pulses).
    seed : int or None
        Seed of the global stage's random generator.
    stage : {"both", "global", "local"}
        Both stages, the paper's global search alone, or Ipopt alone (from ``start_model`` or,
        without it, from the centre of the box).
    epochs : int
        Epochs of the global stage (268, as in the paper).
    starts : int
        K: distinct fireflies refined besides the best.
    dt_s : float
        Model step [s].
    local_options : LocalOptions, optional
        Settings of the Ipopt stage.
    start_model : VehicleModel, optional
        A model to refine (``stage="local"``): its parameter values and its Cest at the
        identification speeds start the Ipopt stage; the fixed parameters of this problem
        keep their values.
    read_options : ReadOptions, optional
        How the tests are read (speed and mass of CSV pulses, ``assume_barrier``,
        ``keep_offset``).
    bounds : {"auto", "data", "paper"}
        The search box: Table 1 widened by the energy balance of the tests ("data"), Table 1
        as it is ("paper"), or "auto" (default): decided by the tests' energy scale
        (:func:`build_problem`).
    integrator : {"averaged", "euler"}
        The identified model's scheme: forward Euler with the spring and damper curves
        averaged over each step's travel, whose objective is continuously differentiable
        (default; :mod:`lpm.model.dynamics`), or the paper's forward Euler; both stages use it.
        The default was chosen by a rule fixed before held-out virtual series were run
        (``benchmarks/bench_integrator.py``; the docs' decisions page).
    cest : {"measured", "identified", "absolute"}
        Cest held at the curve through the measured maximum crushes, as in the paper
        (default), identified at two or three identification speeds with the parameters
        (:func:`refined_cest`), or held at the deepest measured crush at every speed
        (breakpoints at the same crush whatever the speed).

    Both stages solve one problem: the global stage penalises every constraint the Ipopt stage
    imposes. The answer is the feasible candidate with the lowest Etot (exact model); a
    refinement never ends worse than its start, so the answer is never worse than the best
    feasible stage-1 point. ``stage_choice`` says per stage whether its best was feasible and
    why it was or was not used; ``warnings`` lists what a user must know.
    """
    started = time.perf_counter()
    identified = {Path(path).resolve() for path in identification_paths}
    for path in verification_paths or ():
        if Path(path).resolve() in identified:
            raise LpmInputError(
                path,
                "given for verification and for identification: a verification test must be a "
                "crash the fit has not seen",
            )
    read_options = read_options or ReadOptions()
    options = PreprocessOptions.reading(dt_s, read_options)
    tests = load_tests(identification_paths, options, "identified", read_options)
    verification = load_tests(verification_paths, options, "verified", read_options)
    warnings: list[str] = []
    problem, cest_note = build_problem(
        tests, dt_s, bounds=bounds, warnings=warnings, integrator=integrator, cest=cest
    )
    global_result = local_result = None
    candidates: list[tuple[str, np.ndarray]] = []
    rng = np.random.default_rng(seed)
    single_speed = len({t.done.test.impact_speed_kmh for t in tests}) == 1
    if stage in ("both", "global"):
        global_result = run_global(
            problem, seed=rng, epochs=epochs, progress=progress, constraints=problem.physics
        )
        candidates.append(("global", global_result.values))
    if stage in ("both", "local"):
        if global_result is not None:
            starts_theta = distinct_starts(global_result.population, starts + 1)
            if single_speed:
                starts_theta += box_starts(problem, rng, SINGLE_SPEED_SPREAD_STARTS)
        elif start_model is not None:
            given = problem.vector_of(start_model)
            starts_theta = [problem.full(given[problem.free])[0]]
        else:
            middle = 0.5 * (problem.lower + problem.upper)
            starts_theta = [problem.full(middle[problem.free])[0]]
        local_result = run_local(problem, starts_theta, local_options)
        candidates += [("local", run.values) for run in local_result.runs if run.usable]
        best_run = local_result.best
        converged = sum(run.converged for run in local_result.runs)
        if best_run is None:
            final = sorted({run.statuses[-1] for run in local_result.runs if run.statuses})
            warnings.append(
                f"every Ipopt solve failed ({'; '.join(final) or 'not run'}): the answer is "
                "not refined"
            )
        elif best_run.kept_start and not best_run.converged and best_run.succeeded:
            warnings.append(
                "the Ipopt stage's best run kept its start (Ipopt's answer from it, "
                f"{best_run.statuses[-1]}, was worse on the exact model): the answer is not "
                "certified by a converged solve"
            )
        elif not best_run.converged:
            warnings.append(
                f"{NOT_CONVERGED} ({converged} of {len(local_result.runs)} "
                f"solves met its tolerance; the best run's last status: {best_run.statuses[-1]}, "
                f"optimality error {best_run.optimality:.3g})"
            )
        basins = basin_warning(problem, local_result.runs) if single_speed else None
        if basins:
            warnings.append(basins)
    notes = list(problem.notes) + [note for t in verification for note in t.notes]
    warnings += [warning for t in verification for warning in t.warnings]
    # The candidates are ranked by what the local stage minimises: Etot, plus its prior if
    # it has one (every objective reported stays Etot).
    prior = end_prior(problem, local_options or default_options(problem.template.integrator))
    # (stage, values, Etot, feasible, Etot plus the prior)
    scored = []
    for name, values in candidates:
        etot = float(problem.total_error(values)[0])
        penalty = 0.0 if prior is None else prior.value(values)
        scored.append((name, values, etot, feasible(problem, values), etot + penalty))
    usable = [item for item in scored if item[3]]
    if not usable:
        usable = scored
        notes.append(
            "no candidate satisfies every constraint of the local stage; the best "
            "candidate is reported as it is"
        )
        warnings.append("the answer breaks a constraint of the local stage")
    chosen_stage, values, _, _, chosen_score = min(usable, key=lambda item: item[4])
    lowest = "Etot" if prior is None else "Etot plus the local stage's end prior"
    stage_choice: dict[str, dict] = {}
    for name in dict.fromkeys(item[0] for item in scored):
        _, _, error, ok, _ = min((i for i in scored if i[0] == name), key=lambda i: i[4])
        choice = {"objective": error, "feasible": ok, "used": name == chosen_stage}
        if name == chosen_stage:
            choice["why"] = f"the feasible candidate with the lowest {lowest}"
        elif not ok:
            choice["why"] = "its best breaks a constraint of the local stage or a bound"
            warnings.append(
                f"the {name} stage's best point (Etot {error:.6g}) was refused: "
                "it breaks a constraint of the local stage or a bound"
            )
        else:
            choice["why"] = f"{lowest} above the {chosen_stage} stage's {chosen_score:.6g}"
        stage_choice[name] = choice
    if stage == "both" and chosen_stage == "global":
        notes.append("no refinement beat the global stage's answer, which is kept")
    model = replace(
        identifiable_description(problem.model_at(values)),
        test_records=tuple(
            [t.record("identification") for t in tests]
            + [t.record("verification") for t in verification]
        ),
    )
    if problem.cest_speeds_kmh and chosen_stage == "global":
        # The global stage holds Cest at the curve through the measured crushes.
        warnings += bound_warnings(problem.fixed_cest(), values[: problem.n_model])
        cest_note += (
            "; held there: the answer is the global stage's, which does not identify Cest "
            "(only the Ipopt stage does)"
        )
    else:
        warnings += bound_warnings(problem, values)
        if problem.cest_speeds_kmh:
            cest_note += "; then identified: " + identified_cest(problem, values, tests)
    warnings += peak_warnings(model, tests)
    warnings += [f"verification {w}" for w in peak_warnings(model, verification)]
    for data in verification:
        warning = model.extrapolation_warning(data.done.test.impact_speed_kmh)
        if warning:
            warnings.append(f"verification {data.name}: {warning}")
    return IdentificationResult(
        model,
        problem,
        tests,
        verification,
        global_result,
        local_result,
        chosen_stage,
        seed,
        time.perf_counter() - started,
        cest_note,
        notes,
        warnings,
        stage_choice,
        cest,
        problem.cest_speeds_kmh if chosen_stage != "global" else (),
    )
