"""Refitting a model with effects: a global search over all its free parameters, started from
the baseline, then Ipopt from many starts over all of them (true constraints, exact derivatives
compiled, Gauss-Newton Hessian), judged on the exact model."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from lpm.fit.global_stage import run_global
from lpm.fit.local_stage import LocalOptions, LocalSolver, distinct_starts
from lpm.fit.problem import IdentificationProblem
from lpm.model.effects import Effect
from lpm.model.parameters import N_PARAMETERS
from lpm.model.vehicle import VehicleModel

GLOBAL_STARTS = 3  # Ipopt starts from the best distinct members of the global population
DESIGN_STARTS = 8  # Ipopt starts from the baseline with the effects' parameters spread
# Fits are equally good within this share of the best one's improvement on the baseline, and
# within this ratio of what the best one leaves: measured on a hidden engine (baseline 0.215,
# best refit 0.00094 near the truth), the improvement's share alone admitted a fit 2.9 times
# worse, in a wrong basin (engine fraction 0.105 against 0.19-0.20 of the best fits).
EQUAL_FIT_SHARE = 0.02
EQUAL_FIT_RATIO = 0.25
FEASIBILITY_TOLERANCE = 1e-4  # of a candidate's physics constraints, as A values <= this


@dataclass
class EffectFitResult:
    """A refitted model with effects."""

    model: VehicleModel
    objective: float
    per_test: np.ndarray
    statuses: list[str]
    seconds: float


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


def fit_effect(
    problem: IdentificationProblem,
    baseline: VehicleModel,
    effects: Sequence[Effect],
    *,
    seed: int | np.random.Generator | None,
    epochs: int = 150,
    local_options: LocalOptions | None = None,
    use_baseline: bool = True,
    theta_starts: Sequence[np.ndarray] = (),
) -> EffectFitResult:
    """Refit the baseline extended by ``effects`` (none: the baseline refitted alike).

    The extended model keeps the baseline's parameter description (what is fixed and why) and
    adds the effects' parameters within their bounds. Stage 1 (hybrid Firefly/HS,
    :func:`lpm.fit.global_stage.run_global` with every physics constraint) searches every free
    parameter, with the baseline and the effects' defaults in the first population
    (``use_baseline``). Stage 2 is the identification's Ipopt stage (``local_options``, default
    :class:`lpm.fit.local_stage.LocalOptions`) from many starts: the best distinct members of
    the final population, the baseline with the effects' defaults, the baseline with the
    effects' parameters spread over a Latin hypercube of their bounds (an effect's parameters
    are poorly known a priori, and a start in the wrong basin, say an engine gap past the
    maximum crush, stays there), and any ``theta_starts`` (the 18 paper parameters of other
    fits, with the effects' defaults). Every start runs the whole smoothing schedule and,
    again, the schedule without its widest width: measured on two virtual tests with a hidden
    engine, each reached the true basin (Etot 1e-4 against a baseline of 0.1-0.16) only with
    one of them. Every answer is judged on the exact model; among those that are equally good
    (within :data:`EQUAL_FIT_SHARE` of the best one's improvement on the baseline and
    :data:`EQUAL_FIT_RATIO` of the best one's Etot) the one that changes the baseline's 18
    parameters least (unit-scaled by their bounds) is taken. Equally
    good fits can predict other crashes very differently (GUIDE section 7); measured on two
    virtual series with hidden unloading, the lowest Etot predicted the verification crash with
    E 0.113 and 0.046, the least change with 0.014 and 0.019 (baselines: 0.027 and 0.016).

    The schedule matters: measured on a virtual test with hidden unloading, Ipopt at widths
    1e-2 and 1e-3 to its strict tolerance reached Etot 3.7e-4 but predicted the verification
    crash with E 0.09 (the baseline: 0.004); the identification's schedule from the same
    starts reached 3.9e-4 and predicted it with E 6e-4, from all ten starts.
    """
    started = time.perf_counter()
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    extended = problem.for_model(
        baseline.with_effects(baseline.effects + tuple(effects), baseline.effect_parameters)
    )
    start_model = extended.template
    search = run_global(
        extended,
        seed=rng,
        epochs=epochs,
        constraints=extended.physics,
        initial=start_model.values[None, :] if use_baseline else None,
    )
    starts = distinct_starts(search.population, GLOBAL_STARTS)
    n_effect = len(start_model.parameter_names) - N_PARAMETERS
    if n_effect:
        spread = spread_starts(
            rng, DESIGN_STARTS, start_model.lower[N_PARAMETERS:], start_model.upper[N_PARAMETERS:]
        )
        starts.append(start_model.values)
        starts += [np.concatenate([start_model.theta, e]) for e in spread]
    starts += [np.concatenate([theta, start_model.effect_vector]) for theta in theta_starts]

    local = LocalSolver(extended, local_options)
    widths = local.options.smoothing_steps_m
    runs = [
        local.solve(start, widths[first:])
        for first in range(min(2, len(widths)))
        for start in starts
    ]
    pool = [search.values] + [run.values for run in runs if run.usable]
    feasible = [
        values
        for values in pool
        if np.all(extended.violations(values, extended.physics) <= FEASIBILITY_TOLERANCE)
    ]
    pool = np.array(feasible or pool)
    per_tests = extended.per_test_errors(pool)
    totals = per_tests.sum(axis=1)
    # Among equally good fits, the one that changes the baseline least.
    reference = float(np.sum(problem.errors_of(baseline)))
    best_total = float(totals.min())
    tolerance = min(
        EQUAL_FIT_SHARE * max(reference - best_total, 0.0), EQUAL_FIT_RATIO * best_total
    )
    free = extended.free[:N_PARAMETERS]
    span = extended.upper[:N_PARAMETERS][free] - extended.lower[:N_PARAMETERS][free]
    change = np.linalg.norm((pool[:, :N_PARAMETERS][:, free] - baseline.theta[free]) / span, axis=1)
    best = min(np.nonzero(totals <= best_total + tolerance)[0], key=lambda i: change[i])
    statuses = [f"global: {search.status}", *(", ".join(run.statuses) for run in runs)]
    return EffectFitResult(
        extended.model_at(pool[best]),
        float(totals[best]),
        per_tests[best],
        statuses,
        time.perf_counter() - started,
    )
