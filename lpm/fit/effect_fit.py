"""Refitting the model with an effect: a global search over all parameters, started from the
baseline, then Ipopt from many starts over all of them (true constraints, exact derivatives
compiled, Gauss-Newton Hessian), judged on the exact model."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import lru_cache

import casadi as ca
import numpy as np

import metaheur
from lpm.fit.local_stage import LocalOptions, LocalSolver, distinct_starts
from lpm.fit.problem import IdentificationProblem
from lpm.model.effects import CONTROL, EFFECTS, effect_named, effect_simulator
from lpm.model.equations import model_inputs
from lpm.model.vehicle import VehicleModel

GLOBAL_STARTS = 3  # Ipopt starts from the best distinct members of the global population
DESIGN_STARTS = 8  # Ipopt starts from the baseline with the effect's parameters spread
EQUAL_FIT_SHARE = 0.02  # fits this close to the best one's improvement are equally good


@dataclass
class EffectFitResult:
    """A refitted model with an effect."""

    model: VehicleModel
    objective: float
    per_test: np.ndarray
    statuses: list[str]
    seconds: float


def effect_errors(model: VehicleModel, problem: IdentificationProblem) -> np.ndarray:
    """E_n of each identification test for a model with an effect (exact form)."""
    if model.effect is None:
        return problem.per_test_errors(model.theta)[0]
    extra = [model.effect_parameters[n] for n in EFFECTS[model.effect].parameter_names]
    return batch_errors(problem, model, model.effect, model.theta[None, :], np.array([extra]))[0]


def _with_effect(baseline: VehicleModel, name: str, theta: np.ndarray, extra: np.ndarray):
    if name == CONTROL.name:
        return replace(baseline, theta=theta, effect=None, effect_parameters={})
    names = EFFECTS[name].parameter_names
    return replace(
        baseline,
        theta=theta,
        effect=name,
        effect_parameters={n: float(v) for n, v in zip(names, extra, strict=True)},
    )


@lru_cache(maxsize=64)
def _batch_simulator(name: str, n_steps: int) -> ca.Function:
    """The exact effect simulator as SX, for many candidates per call (columns)."""
    return effect_simulator(name, n_steps, "exact").expand()


def batch_errors(
    problem: IdentificationProblem,
    baseline: VehicleModel,
    name: str,
    theta: np.ndarray,
    extra: np.ndarray,
) -> np.ndarray:
    """E_n of many candidates (rows of theta (P, 18) and extra (P, e)), exact model: (P, tests),
    +inf where a simulation is not finite."""
    errors = np.zeros((theta.shape[0], len(problem.measurements)))
    for column, meas in enumerate(problem.measurements):
        n = meas.displacement_m.size
        x, _, _ = _batch_simulator(name, n)(
            theta.T, extra.T, *model_inputs(baseline, meas.impact_speed_kmh), 0.0
        )
        x = np.asarray(x).reshape(theta.shape[0], n)
        with np.errstate(over="ignore", invalid="ignore"):
            errors[:, column] = np.mean((x - meas.displacement_m) ** 2, axis=1) * 1000
    return np.where(np.isfinite(errors), errors, np.inf)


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
    name: str,
    *,
    seed: int | np.random.Generator | None,
    epochs: int = 150,
    local_options: LocalOptions | None = None,
    use_baseline: bool = True,
    theta_starts: Sequence[np.ndarray] = (),
) -> EffectFitResult:
    """Refit with effect ``name``.

    Stage 1 (hybrid Firefly/HS) searches every parameter, with the baseline and the effect's
    start values in the first population (``use_baseline``). Stage 2 is the identification's
    Ipopt stage (``local_options``, default :class:`lpm.fit.local_stage.LocalOptions`) over the
    free and the effect's parameters, from many starts: the best distinct members of the final
    population, the baseline with the effect's start values, and the baseline with the
    effect's parameters spread over a Latin hypercube of their bounds (an effect's parameters
    are poorly known a priori, and a start in the wrong basin, say an engine gap past the
    maximum crush, stays there), and any ``theta_starts`` (full parameter vectors, with the
    effect's start values). Every start runs the whole smoothing schedule and, again, the
    schedule without its widest width: measured on two virtual tests with a hidden engine, each
    reached the true basin (Etot 1e-4 against a baseline of 0.1-0.16) only with one of them.
    Every answer is judged on the exact model; among those that are equally good (within
    :data:`EQUAL_FIT_SHARE` of the best one's improvement on the baseline) the one that changes
    the baseline's parameters least (unit-scaled by their bounds) is taken. Equally good fits
    can predict other crashes very differently (GUIDE section 7); measured on two virtual
    series with hidden unloading, the lowest Etot predicted the verification crash with E
    0.113 and 0.046, the least change with 0.014 and 0.019 (baselines: 0.027 and 0.016).
    Compiled residuals and exact Jacobians
    (:class:`lpm.fit.residuals.Residuals`) make the starts affordable.

    The schedule matters: measured on a virtual test with hidden unloading, Ipopt at widths
    1e-2 and 1e-3 to its strict tolerance reached Etot 3.7e-4 but predicted the verification
    crash with E 0.09 (the baseline: 0.004); the identification's schedule from the same
    starts reached 3.9e-4 and predicted it with E 6e-4, from all ten starts.
    """
    started = time.perf_counter()
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    effect = effect_named(name)
    lower_e = np.array([p.lower for p in effect.parameters])
    upper_e = np.array([p.upper for p in effect.parameters])
    free = problem.free
    n_free = int(free.sum())
    lower = np.concatenate([problem.lower[free], lower_e])
    upper = np.concatenate([problem.upper[free], upper_e])

    def split(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        values = np.atleast_2d(values)
        return problem.full(values[:, :n_free]), values[:, n_free:]

    def objective(values: np.ndarray) -> np.ndarray:
        return np.sum(batch_errors(problem, baseline, name, *split(values)), axis=1)

    def physics(values: np.ndarray) -> np.ndarray:
        return problem.violations(split(values)[0], problem.physics)

    start = np.concatenate([baseline.theta[free], effect.start_values()])
    search = metaheur.minimize(
        objective,
        lower,
        upper,
        method="hybrid",
        seed=rng,
        max_epochs=epochs,
        vectorized=True,
        constraints=[physics],
        initial=start[None, :] if use_baseline else None,
    )
    ranked = np.lexsort((search.state.fitness[:, 1], search.state.fitness[:, 0]))
    starts = [split(row) for row in distinct_starts(search.state.positions[ranked], GLOBAL_STARTS)]
    if effect.parameters:
        spread = spread_starts(rng, DESIGN_STARTS, lower_e, upper_e)
        starts += [(baseline.theta[None, :], e[None, :]) for e in (start[n_free:], *spread)]
    starts += [(np.asarray(t)[None, :], start[None, n_free:]) for t in theta_starts]

    def judge(theta: np.ndarray, extra: np.ndarray) -> float:
        return float(np.sum(batch_errors(problem, baseline, name, theta[None], extra[None])))

    local = LocalSolver(problem, local_options, effect=name, judge=judge)
    widths = local.options.smoothing_steps_m
    runs = [
        local.solve(theta[0], extra[0], widths[first:])
        for first in range(min(2, len(widths)))
        for theta, extra in starts
    ]
    pool = [(search.x[:n_free], search.x[n_free:])]
    pool += [(run.theta[free], run.extra) for run in runs if run.usable]
    pool = [values for values in pool if np.all(physics(np.concatenate(values)) <= 1e-4)] or pool
    per_tests = [batch_errors(problem, baseline, name, *split(np.concatenate(v)))[0] for v in pool]
    totals = np.array([np.sum(e) for e in per_tests])
    # Equally good fits (within EQUAL_FIT_SHARE of the best one's improvement on the baseline):
    # the one that changes the baseline least.
    reference = float(np.sum(effect_errors(baseline, problem)))
    tolerance = EQUAL_FIT_SHARE * max(reference - float(totals.min()), 0.0)
    span = problem.upper[free] - problem.lower[free]
    change = [np.linalg.norm((theta - baseline.theta[free]) / span) for theta, _ in pool]
    best = min(np.nonzero(totals <= totals.min() + tolerance)[0], key=lambda i: change[i])
    theta_fit, extra_fit = split(np.concatenate(pool[best]))
    statuses = [f"global: {search.message}", *(", ".join(run.statuses) for run in runs)]
    return EffectFitResult(
        _with_effect(baseline, name, theta_fit[0], extra_fit[0]),
        float(np.sum(per_tests[best])),
        per_tests[best],
        statuses,
        time.perf_counter() - started,
    )
