"""Refitting the model with an effect: a global search over all parameters, started from the
baseline, then Ipopt over all of them (true constraints, exact derivatives, Gauss-Newton
Hessian), judged on the exact model."""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from functools import lru_cache

import casadi as ca
import numpy as np

import metaheur
from lpm.effects import CONTROL, EFFECTS, effect_named, effect_simulator
from lpm.model import model_inputs
from lpm.problem import IdentificationProblem, constraint_matrix
from lpm.vehicle import VehicleModel

EFFECT_SMOOTHING_STEPS_M = (1e-2, 1e-3)
STARTS = 2  # Ipopt runs from the best distinct members of the global population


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


def fit_effect(
    problem: IdentificationProblem,
    baseline: VehicleModel,
    name: str,
    *,
    seed: int | None,
    epochs: int = 150,
    max_iter: int = 100,
    use_baseline: bool = True,
) -> EffectFitResult:
    """Refit with effect ``name``: stage 1 (hybrid Firefly/HS) over every parameter with the
    baseline and the effect's start values in the first population (``use_baseline``), stage 2
    Ipopt from the best distinct members of the final population, judged on the exact model.

    Ipopt runs to its strict tolerance here: an effect changes the shape of the crash, and the
    local stage's early stop on stagnation would leave it half-fitted.
    """
    started = time.perf_counter()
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
        seed=seed,
        max_epochs=epochs,
        vectorized=True,
        constraints=[physics],
        initial=start[None, :] if use_baseline else None,
    )
    span = upper - lower
    z = ca.SX.sym("z", lower.size)
    eps = ca.SX.sym("eps")
    values = ca.DM(lower) + ca.DM(span) * z
    theta = ca.SX(ca.DM(baseline.theta))
    for position, index in enumerate(np.nonzero(free)[0]):
        theta[int(index)] = values[position]
    extra = values[n_free:]
    residuals = []
    for meas in problem.measurements:
        sim = effect_simulator(name, meas.displacement_m.size, "smooth").expand()
        x, _, _ = sim(theta, extra, *model_inputs(baseline, meas.impact_speed_kmh), eps)
        residuals.append((x.T - ca.DM(meas.displacement_m)) * np.sqrt(1000.0 / x.numel()))
    r = ca.vertcat(*residuals)
    rows = constraint_matrix(problem.physics)
    g = ca.mtimes(ca.DM(rows), theta)
    jac = ca.jacobian(r, z)
    sigma, lam = ca.SX.sym("sigma"), ca.SX.sym("lam", rows.shape[0])
    damping = 1e-4 * ca.SX.eye(z.numel())
    hess = ca.Function(
        "hess_effect",
        [z, eps, sigma, lam],
        [ca.triu(2 * sigma * (ca.mtimes(jac.T, jac) + damping))],
        ["x", "p", "lam_f", "lam_g"],
        ["triu_hess_gamma_x_x"],
    )
    solver = ca.nlpsol(
        "effect",
        "ipopt",
        {"x": z, "p": eps, "f": ca.sumsqr(r), "g": g},
        {
            "print_time": False,
            "hess_lag": hess,
            "ipopt": {"print_level": 0, "sb": "yes", "max_iter": max_iter, "tol": 1e-8},
        },
    )
    statuses = []
    ranked = np.lexsort((search.state.fitness[:, 1], search.state.fitness[:, 0]))
    pop = search.state.positions[ranked]
    candidates = [search.x]
    for row in pop[:STARTS]:
        current = np.clip(row, 0, 1)
        for width in EFFECT_SMOOTHING_STEPS_M:
            solution = solver(x0=current, p=width, lbx=0, ubx=1, lbg=-np.inf, ubg=0)
            statuses.append(str(solver.stats().get("return_status")))
            candidate = np.clip(np.asarray(solution["x"]).ravel(), 0, 1)
            if np.all(np.isfinite(candidate)):
                current = candidate
        candidates.append(lower + span * current)

    pool = [c for c in candidates if np.all(physics(c) <= 1e-9 * 1e5)] or candidates
    per_tests = [batch_errors(problem, baseline, name, *split(c))[0] for c in pool]
    best = int(np.argmin([np.sum(e) for e in per_tests]))
    theta_fit, extra_fit = split(pool[best])
    model = _with_effect(baseline, name, theta_fit[0], extra_fit[0])
    per_test = per_tests[best]
    return EffectFitResult(
        model,
        float(np.sum(per_test)),
        per_test,
        [f"global: {search.message}", *statuses],
        time.perf_counter() - started,
    )
