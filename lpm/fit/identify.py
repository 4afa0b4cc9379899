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
from typing import Literal

import numpy as np

from lpm.errors import LpmInputError
from lpm.fit.cest import fit_cest
from lpm.fit.global_stage import PAPER_EPOCHS, GlobalResult, run_global
from lpm.fit.local_stage import LocalOptions, LocalResult, distinct_starts, run_local
from lpm.fit.objective import Measurement, displacement_error
from lpm.fit.problem import IdentificationProblem
from lpm.io.reader import ReadOptions, barrier_note, read_test, test_name
from lpm.model.parameters import PARAMETER_NAMES, UPPER_BOUNDS, ParameterInfo, table1_info
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel
from lpm.signal.preprocess import DEFAULT_DT_S, PreprocessedTest, PreprocessOptions, preprocess
from lpm.signal.pulse import Pulse

Stage = Literal["both", "global", "local"]
SCALING = [PARAMETER_NAMES.index(name) for name in ("h1_d", "h2_d", "h3_d", "h1_k", "h2_k", "h3_k")]
HEIGHTS = slice(0, 8)
FEASIBILITY_TOLERANCE = 1e-9


@dataclass
class TestData:
    """A preprocessed test with its name, as identification uses it."""

    name: str
    path: str
    done: PreprocessedTest
    note: str = ""

    @property
    def notes(self) -> list[str]:
        """What was assumed or done in reading and preprocessing it."""
        offset = self.done.offset
        reported = offset.removed or offset.significant or offset.offset_g is None
        lines = [self.note] if self.note else []
        lines += [f"{self.name}: {offset.describe()}"] if reported else []
        return lines + ([f"{self.name}: {offset.warning}"] if offset.warning else [])

    @property
    def measurement(self) -> Measurement:
        """The displacement on the model grid."""
        pulse = self.done.pulse
        return Measurement(self.name, self.done.test.impact_speed_kmh, pulse.displacement_m)


@dataclass
class IdentificationResult:
    """Everything an identification produced."""

    model: VehicleModel
    problem: IdentificationProblem
    identification: list[TestData]
    verification: list[TestData]
    global_result: GlobalResult | None
    local_result: LocalResult | None
    chosen_stage: str
    seed: int | None
    seconds: float
    cest_note: str
    notes: list[str] = field(default_factory=list)

    def per_test_errors(self) -> np.ndarray:
        """E_n of the identification tests for the answer (exact model)."""
        return self.problem.errors_of(self.model)

    def verification_errors(self) -> list[float]:
        """E of each verification test for the answer (exact model)."""
        return [verification_error(self.model, data) for data in self.verification]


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
    blank or unknown configuration, or a CSV pulse, only without ``assume_barrier``)."""
    tests = []
    for path in paths:
        test = read_test(path, read_options)
        name = test_name(path)
        note = barrier_note(test, name, read_options, role)
        tests.append(TestData(name, str(path), preprocess(test, options), note))
    names = [t.name for t in tests]
    if len(set(names)) != len(names):
        raise LpmInputError(paths[0], "two tests have the same name")
    return tests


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


def build_problem(tests: list[TestData], dt_s: float) -> tuple[IdentificationProblem, str]:
    """The problem for these identification tests: Cest, scaling speeds, bounds, fixed values."""
    speeds = [t.done.test.impact_speed_kmh for t in tests]
    crushes = [t.done.native.summary().max_crush_m for t in tests]
    masses = [t.done.test.mass_kg for t in tests]
    notes = []
    if max(masses) > 1.01 * min(masses):
        notes.append(
            f"test masses differ ({', '.join(f'{m:g}' for m in masses)} kg); "
            f"the first, {masses[0]:g} kg, is used"
        )
    for t in tests:
        notes += t.notes
        if t.done.pulse.note:
            notes.append(f"{t.name}: {t.done.pulse.note}")
    cest, cest_note = fit_cest(speeds, crushes)
    ordered = sorted(speeds)
    theta = np.zeros(len(PARAMETER_NAMES))
    info = table1_info()
    if len(set(ordered)) == 1:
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
    elif len(ordered) == 3 and len(set(ordered)) == 3:
        scaling_speeds = tuple(ordered)
    else:
        scaling_speeds = (ordered[0], float(np.median(ordered)), ordered[-1])
        if len(set(scaling_speeds)) < 3:
            scaling_speeds = (ordered[0], 0.5 * (ordered[0] + ordered[-1]), ordered[-1])
        notes.append(
            f"{len(ordered)} identification speeds: the scaling functions pass "
            f"through {', '.join(f'{s:g}' for s in scaling_speeds)} km/h"
        )
    if len(tests) != 3:
        notes.append(f"Cest: {cest_note}")
    template = VehicleModel(
        theta=theta,
        mass_kg=masses[0],
        cest=cest,
        scaling_speeds_kmh=scaling_speeds,
        dt_s=dt_s,
        source_tests=[t.path for t in tests],
        name="identified",
        parameter_info=info,
    )
    problem = IdentificationProblem(template, [t.measurement for t in tests], notes=notes)
    return problem, cest_note


def feasible(problem: IdentificationProblem, values: np.ndarray) -> bool:
    """Inside the bounds and every local-stage constraint holds."""
    inside = np.all(values >= problem.lower - 1e-12) and np.all(values <= problem.upper + 1e-9)
    violation = problem.violations(values, problem.physics).max(initial=-np.inf)
    scale = max(1.0, float(np.max(np.abs(values))))
    return bool(inside and violation <= FEASIBILITY_TOLERANCE * scale)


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
    start_theta: np.ndarray | None = None,
    read_options: ReadOptions | None = None,
) -> IdentificationResult:
    """Identify the single-mass model from crash tests.

    Parameters
    ----------
    identification_paths, verification_paths : sequences of str
        Tests (EV5 exports or CSV pulses).
    seed : int or None
        Seed of the global stage's random generator.
    stage : {"both", "global", "local"}
        Both stages, the paper's global search alone, or Ipopt alone (from ``start_theta`` or,
        without it, from the centre of the box).
    epochs : int
        Epochs of the global stage (268, as in the paper).
    starts : int
        K: distinct fireflies refined besides the best.
    dt_s : float
        Model step [s].
    read_options : ReadOptions, optional
        How the tests are read (speed and mass of CSV pulses, ``assume_barrier``,
        ``keep_offset``).
    """
    started = time.perf_counter()
    read_options = read_options or ReadOptions()
    options = PreprocessOptions(dt_s=dt_s, remove_offset=not read_options.keep_offset)
    tests = load_tests(identification_paths, options, "identified", read_options)
    verification = load_tests(verification_paths, options, "verified", read_options)
    problem, cest_note = build_problem(tests, dt_s)
    global_result = local_result = None
    candidates: list[tuple[str, np.ndarray]] = []
    if stage in ("both", "global"):
        global_result = run_global(problem, seed=seed, epochs=epochs, progress=progress)
        candidates.append(("global", global_result.values))
    if stage in ("both", "local"):
        if global_result is not None:
            starts_theta = distinct_starts(global_result.population, starts + 1)
        elif start_theta is not None:
            starts_theta = [problem.full(np.asarray(start_theta)[problem.free])[0]]
        else:
            middle = 0.5 * (problem.lower + problem.upper)
            starts_theta = [problem.full(middle[problem.free])[0]]
        local_result = run_local(problem, starts_theta, local_options)
        candidates += [("local", run.values) for run in local_result.runs if run.usable]
    notes = list(problem.notes) + [note for t in verification for note in t.notes]
    usable = [(name, values) for name, values in candidates if feasible(problem, values)]
    if not usable:
        usable = candidates
        notes.append(
            "no candidate satisfies every constraint of the local stage; the best "
            "candidate is reported as it is"
        )
    errors = [float(problem.total_error(values)[0]) for _, values in usable]
    best = int(np.nanargmin(errors))
    chosen_stage, values = usable[best]
    if stage == "both" and chosen_stage == "global":
        notes.append("no refinement beat the global stage's answer, which is kept")
    model = problem.model_at(values)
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
    )
