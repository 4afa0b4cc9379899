"""Refitting a model extended by effects: Ipopt from the model it extends (the effects at their
neutral values, which is that model exactly) and from a few starts with every effect's
parameters spread over their start ranges (picked from a larger Latin hypercube, per stratum
of a parameter that decides the basin), all free parameters at once (true constraints, exact
derivatives compiled, Gauss-Newton Hessian), judged on the exact model; optionally after a
global search."""

from __future__ import annotations

import time
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from lpm.fit.global_stage import GlobalResult, run_global
from lpm.fit.local_stage import (
    LocalOptions,
    LocalRun,
    LocalSolver,
    default_options,
    distinct_starts,
)
from lpm.fit.problem import IdentificationProblem
from lpm.model.effects import Effect
from lpm.model.parameters import N_PARAMETERS
from lpm.model.vehicle import VehicleModel

GLOBAL_STARTS = 3  # Ipopt starts from the best distinct members of the global population
# Ipopt starts with the effects' parameters spread over their start ranges, per parameter, each
# screened as the best of SCREEN_FACTOR points of a Latin hypercube.
SPREAD_STARTS_PER_PARAMETER = 1
SCREEN_FACTOR = 8
# Fits are equally good within this share of the best one's improvement on the baseline and
# within this ratio of what the best one leaves; of them the least change is taken.
EQUAL_FIT_SHARE = 0.02
EQUAL_FIT_RATIO = 0.25
FEASIBILITY_TOLERANCE = 1e-4  # of a candidate's physics constraints, as A values <= this
# Ipopt's barrier parameter at the first iterate of a warm run (its default, 0.1, suits a cold
# start: it heads for the centre of the box and discards the start).
WARM_START_MU = 1e-6


@dataclass
class EffectFitResult:
    """A refitted model with effects.

    Attributes
    ----------
    seconds : float
        Time spent on the refit: its preparation, its Ipopt runs (summed, also when they
        were shared over threads with other refits' runs) and its judgement.
    converged : bool
        Whether the Ipopt run whose answer was taken converged
        (:attr:`lpm.fit.local_stage.LocalRun.converged`); when the answer is the neutral start
        itself, whether its cold run did and ended no lower than the start (up to
        :data:`ROUND_OFF`): the model it extends is then itself a first-order point.
    optimality : float
        The same run's optimality.
    ended_at_start : bool
        The answer is the neutral start itself (the model it extends), no run having found a
        lower Etot: with the effect in the data, a search failure.
    """

    model: VehicleModel
    objective: float
    per_test: np.ndarray
    statuses: list[str]
    seconds: float
    base_objective: float
    converged: bool = False
    optimality: float = float("nan")
    ended_at_start: bool = False

    @property
    def no_worse(self) -> bool:
        """The refit ends no worse than the model it extends, up to round-off
        (:data:`ROUND_OFF`)."""
        return self.objective <= self.base_objective * (1 + ROUND_OFF)


# Etot of the same model evaluated by the compiled paper's simulator and by CasADi's virtual
# machine with neutral effects differs in the last bits only.
ROUND_OFF = 1e-9


def candidate_seed(seed: int | None, step: int, name: str) -> np.random.SeedSequence:
    """The seed of one candidate's refit, derived from the run's seed, the step and the
    effect's name, so that the answer does not depend on which refits run where or in which
    order."""
    return np.random.SeedSequence(
        entropy=0 if seed is None else seed, spawn_key=(step, zlib.crc32(name.encode()))
    )


def spread_starts(
    rng: np.random.Generator, count: int, lower: np.ndarray, upper: np.ndarray
) -> np.ndarray:
    """A Latin hypercube of ``count`` points between the bounds (rows), spread evenly in the
    logarithm where the bounds are positive and span two orders of magnitude or more (a mount
    stiffness from 1e4 to 5e6 N/m), else linearly."""
    strata = np.stack([rng.permutation(count) for _ in range(lower.size)], axis=1)
    unit = (strata + rng.uniform(size=(count, lower.size))) / count
    logarithmic = (lower > 0) & (upper >= 100 * lower)
    safe_lower = np.where(logarithmic, lower, 1.0)
    geometric = safe_lower * (upper / safe_lower) ** unit
    return np.where(logarithmic, geometric, lower + (upper - lower) * unit)


def best_per_stratum(
    totals: np.ndarray, points: np.ndarray, count: int, column: int | None
) -> np.ndarray:
    """Indices of ``count`` points, the lowest in ``totals`` (non-finite last): overall, or,
    with a ``column``, one in each of ``count`` equal strata of the points ranked by it (for a
    Latin hypercube, its strata of that parameter, grouped)."""
    order = np.argsort(np.where(np.isfinite(totals), totals, np.inf), kind="stable")
    if column is None:
        return order[:count]
    strata = np.array_split(np.argsort(points[:, column], kind="stable"), count)
    rank = np.empty(order.size, dtype=int)
    rank[order] = np.arange(order.size)
    return np.array([stratum[np.argmin(rank[stratum])] for stratum in strata])


def fit_effect(
    problem: IdentificationProblem, baseline: VehicleModel, effects: Sequence[Effect], **options
) -> EffectFitResult:
    """Refit the baseline extended by ``effects`` (none: the baseline refitted alike).

    The extended model keeps the baseline's parameter description and adds the effects'
    parameters within their bounds. Its first start is the baseline with the new effects at
    their neutral values (:meth:`lpm.model.effects.Effect.neutral`): for a nested effect that
    is the baseline exactly, so the answer, the best of every run and of the start itself, is
    never worse than the baseline (:attr:`EffectFitResult.no_worse`). The identification's
    Ipopt stage (``local_options``, default for the model's scheme) runs from it cold and warm
    (Ipopt's barrier parameter starting at :data:`WARM_START_MU`; with several smoothing
    widths also cold without the widest), then warm from ``spread_per_parameter`` starts per
    parameter of every effect, the base's included, each the lowest in Etot of
    ``screen_factor`` times as many points of a Latin hypercube of the effects' start ranges
    (:meth:`Effect.start_ranges`) with the 18 parameters at the model it extends (for an
    effect with a ``basin_parameter``, such as an engine's gap, the lowest in each of as many
    strata of it), and from any ``theta_starts`` (18 paper parameters of other fits, the
    effects neutral). ``epochs`` > 0 first runs the global stage with the neutral start in its
    first population and refines its best distinct members too. Every answer is judged on the
    exact model; of those equally good (within :data:`EQUAL_FIT_SHARE` of the best one's
    improvement and :data:`EQUAL_FIT_RATIO` of its Etot) the one that changes the baseline's
    parameters least (unit-scaled by their bounds) is taken: equally good fits can predict
    other crashes very differently.

    The keyword options are :func:`plan_refit`'s; the plan's runs are made in turn
    (:meth:`RefitPlan.fitted`).
    """
    return plan_refit(problem, baseline, effects, **options).fitted()


@dataclass(frozen=True)
class PlannedRun:
    """One Ipopt run of a refit: from ``start``, warm (barrier parameter at
    :data:`WARM_START_MU`) or cold, through the smoothing widths from index ``first_width``."""

    first_width: int
    start: np.ndarray
    warm: bool


@dataclass
class RefitPlan:
    """A refit prepared by :func:`plan_refit`: the extended problem, its neutral start, the
    global search's answer (None without one), the runs to make and the seconds spent so far."""

    problem: IdentificationProblem
    baseline: VehicleModel
    base_objective: float
    start: np.ndarray
    search: GlobalResult | None
    runs: list[PlannedRun]
    local_options: LocalOptions | None
    seconds: float

    def solvers(self) -> RefitSolvers:
        """The cold and warm Ipopt solvers of the extended problem (sharing one evaluator)."""
        cold = LocalSolver(self.problem, self.local_options)
        return RefitSolvers(cold, _warm_of(cold))

    def fitted(self) -> EffectFitResult:
        """The refit, its runs made in turn by one :meth:`solvers` (:func:`finish_refit`)."""
        solvers = self.solvers()
        return finish_refit(self, [solvers.solve(run) for run in self.runs])


def _warm_of(cold: LocalSolver) -> LocalSolver:
    """The warm solver of a cold one: its options with Ipopt's barrier parameter starting at
    :data:`WARM_START_MU`, its residuals' evaluator (used in turn, never at once)."""
    options = cold.options
    warm = replace(options, ipopt={"mu_init": WARM_START_MU, **options.ipopt})
    return LocalSolver(cold.problem, warm, cold.judge, cold.evaluator)


@dataclass
class RefitSolvers:
    """What makes a refit's runs in one thread: its cold and warm solvers."""

    cold: LocalSolver
    warm: LocalSolver

    def twin(self) -> RefitSolvers:
        """Solvers of the same problem for another thread (compiled buffers of their own, the
        code not built again)."""
        cold = self.cold.twin()
        return RefitSolvers(cold, _warm_of(cold))

    def solve(self, run: PlannedRun) -> LocalRun:
        """Make one planned run."""
        solver = self.warm if run.warm else self.cold
        return solver.solve(run.start, self.cold.options.smoothing_steps_m[run.first_width :])


def plan_refit(
    problem: IdentificationProblem,
    baseline: VehicleModel,
    effects: Sequence[Effect],
    *,
    seed: int | np.random.SeedSequence | np.random.Generator | None,
    epochs: int = 0,
    local_options: LocalOptions | None = None,
    spread_per_parameter: int = SPREAD_STARTS_PER_PARAMETER,
    theta_starts: Sequence[np.ndarray] = (),
    screen_factor: int = SCREEN_FACTOR,
) -> RefitPlan:
    """The extended problem, its starts (screened), the global search (``epochs`` > 0) and the
    Ipopt runs of :func:`fit_effect` (which says what each argument does), not yet made."""
    started = time.perf_counter()
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    effects = tuple(effects)
    neutral = {name: value for effect in effects for name, value in effect.neutral().items()}
    extended = problem.for_model(
        baseline.with_effects(baseline.effects + effects, {**baseline.effect_parameters, **neutral})
    )
    start = extended.template_vector
    n_model = extended.n_model
    starts = [start]
    spread_over = baseline.effects + effects
    spread = spread_per_parameter * (n_model - N_PARAMETERS)
    if spread:
        crush = max(float(np.max(m.displacement_m)) for m in problem.measurements)
        ranges = [e.start_ranges(crush)[p.name] for e in spread_over for p in e.parameters]
        lower, upper = np.array(ranges, dtype=float).T
        screened = np.array(
            [
                np.concatenate([start[:N_PARAMETERS], e, start[n_model:]])
                for e in spread_starts(rng, screen_factor * spread, lower, upper)
            ]
        )
        totals = extended.total_error(screened)
        names = [p.name for e in spread_over for p in e.parameters]
        basins = [names.index(e.basin_parameter) for e in spread_over if e.basin_parameter]
        column = N_PARAMETERS + basins[0] if basins else None
        starts += list(screened[best_per_stratum(totals, screened, spread, column)])
    starts += [np.concatenate([theta, start[theta.size :]]) for theta in theta_starts]
    search = None
    if epochs:
        search = run_global(
            extended, seed=rng, epochs=epochs, constraints=extended.physics, initial=start[None, :]
        )
        starts += distinct_starts(search.population, GLOBAL_STARTS)
    integrator = extended.template.integrator
    widths = (local_options or default_options(integrator)).smoothing_steps_m
    runs = [PlannedRun(0, start, False), PlannedRun(0, start, True)]
    runs += [PlannedRun(1, start, False)] * (len(widths) > 1)
    runs += [PlannedRun(0, s, True) for s in starts[1:]]
    base_objective = float(np.sum(problem.errors_of(baseline)))  # by the base's own simulator
    seconds = time.perf_counter() - started
    return RefitPlan(
        extended, baseline, base_objective, start, search, runs, local_options, seconds
    )


def finish_refit(plan: RefitPlan, runs: Sequence[LocalRun]) -> EffectFitResult:
    """Judge a plan's runs (made in the order of the plan's ``runs``) on the exact model
    and take the answer as :func:`fit_effect` says; its ``seconds`` are the plan's, the runs'
    and the judgement's."""
    started = time.perf_counter()
    extended, baseline, start, search = plan.problem, plan.baseline, plan.start, plan.search
    n_base = baseline.values.size
    # Each answer with the run it came from (None for the global search's best).
    answers = [(run.values, run) for run in runs if run.usable]
    answers += [(search.values, None)] if search else []
    feasible = [
        (values, run)
        for values, run in answers
        if np.all(extended.violations(values, extended.physics) <= FEASIBILITY_TOLERANCE)
    ]
    pool = np.array([start, *(values for values, _ in feasible)])
    per_tests = extended.per_test_errors(pool)
    totals = per_tests.sum(axis=1)
    base_total = float(totals[0])  # the neutral start: the baseline
    best_total = float(totals.min())
    tolerance = min(
        EQUAL_FIT_SHARE * max(base_total - best_total, 0.0), EQUAL_FIT_RATIO * best_total
    )
    free = extended.free[:n_base]
    span = extended.upper[:n_base][free] - extended.lower[:n_base][free]
    change = np.linalg.norm((pool[:, :n_base][:, free] - baseline.values[free]) / span, axis=1)
    best = min(np.nonzero(totals <= best_total + tolerance)[0], key=lambda i: change[i])
    statuses = [f"global: {search.status}"] if search else []
    statuses += [", ".join(run.statuses) for run in runs]
    if best == 0:  # the neutral start: its cold run tells whether it is an optimum
        taken = runs[0]
        converged = taken.converged and taken.objective >= base_total * (1 - ROUND_OFF)
    else:
        taken = feasible[best - 1][1]
        converged = taken is not None and taken.converged
    seconds = plan.seconds + sum(run.seconds for run in runs) + time.perf_counter() - started
    return EffectFitResult(
        extended.model_at(pool[best]),
        float(totals[best]),
        per_tests[best],
        statuses,
        seconds,
        plan.base_objective,
        converged,
        float("nan") if taken is None else taken.optimality,
        bool(best == 0),
    )
