"""Sensitivity and Jacobian analysis of a model: how much to trust each parameter, and what each
one does to the crash.

The model is the one ``lpm simulate`` runs, effects included: the outputs are those of its exact
simulation (the numbers of :meth:`lpm.signal.pulse.Pulse.summary`), every derivative an exact
CasADi derivative of its smooth form (width ``eps``) with respect to every parameter (the 18,
then the effects') and the impact speed. Which parameters are free, and their bounds, come from
the model's parameter description. Finite differences appear only in the tests, as the
independent check.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np
from scipy.stats import t as student_t

from lpm.fit.objective import residual_weight
from lpm.model.dynamics import Effects, simulator
from lpm.model.equations import Form
from lpm.model.parameters import N_PARAMETERS
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel
from lpm.signal.pulse import Pulse, velocity_crossing
from lpm.units import STANDARD_GRAVITY

# The smoothing width of the derivatives [m]: small enough that they are the exact simulation's
# (the tests compare them with central differences; the evidence: docs/decisions/numerics.md).
ANALYSIS_SMOOTHING_M = 1e-5
OUTPUT_NAMES = ("max_crush_m", "time_of_max_crush_s", "peak_deceleration_g", "rebound_speed_kmh")
SPEED = "impact_speed_kmh"
NULL_SPACE_TOLERANCE = 1e-7  # singular values below this fraction of the largest are zero
NULL_LOADING = 0.1  # a parameter takes part in a null direction (unit vector) above this


@lru_cache(maxsize=64)
def trajectory_jacobian_function(
    n_steps: int, effects: Effects = (), form: Form = "smooth", integrator: str = "euler"
):
    """``f(theta, p, v0_kmh, mass, cest, speeds, dt, eps) -> (x, v, a, dx, dv, da)``, the d*
    being Jacobians (n_steps x (18 + len(p) + 1)) with respect to the 18 parameters, the
    effects' parameters ``p`` and the impact speed."""
    sim = simulator(n_steps, effects, form, integrator)
    theta = ca.MX.sym("theta", N_PARAMETERS)
    p = ca.MX.sym("p", sim.size1_in(1))
    v0 = ca.MX.sym("v0_kmh")
    m, dt, eps = ca.MX.sym("mass_kg"), ca.MX.sym("dt"), ca.MX.sym("eps")
    cest, speeds = ca.MX.sym("cest", 3), ca.MX.sym("speeds_kmh", 3)
    x, v, a = sim(theta, p, v0, m, cest, speeds, dt, eps)
    wrt = ca.vertcat(theta, p, v0)
    outputs = [x.T, v.T, a.T] + [ca.jacobian(y.T, wrt) for y in (x, v, a)]
    return ca.Function("trajectory_jacobian", [theta, p, v0, m, cest, speeds, dt, eps], outputs)


@dataclass
class Trajectories:
    """A simulated crash (smooth form) and its exact sensitivities (columns: every parameter of
    the model, then the impact speed)."""

    impact_speed_kmh: float
    time_s: np.ndarray
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    dx: np.ndarray
    dv: np.ndarray
    da: np.ndarray


def trajectories(
    model: VehicleModel, impact_speed_kmh: float, n_steps: int, eps: float = ANALYSIS_SMOOTHING_M
) -> Trajectories:
    """Simulate the smooth model and its Jacobians."""
    function = trajectory_jacobian_function(n_steps, model.effects, "smooth", model.integrator)
    out = function(model.theta, model.effect_vector, *model.crash_inputs(impact_speed_kmh), eps)
    x, v, a, dx, dv, da = (np.asarray(o) for o in out)
    return Trajectories(
        impact_speed_kmh,
        np.arange(n_steps) * model.dt_s,
        x.ravel(),
        v.ravel(),
        a.ravel(),
        dx,
        dv,
        da,
    )


def crash_outputs(exact: Pulse, t: Trajectories) -> tuple[dict[str, float], dict[str, np.ndarray]]:
    """The four outputs of the exact crash (:meth:`lpm.signal.pulse.Pulse.summary`) and their
    gradients (every parameter, then the impact speed) from the smooth trajectories on the same
    grid.

    Maximum crush, peak deceleration and rebound speed are taken at the sample where they
    occur (the discrete extremum; its derivative is that sample's). The time of maximum crush
    is where the velocity, interpolated linearly between samples, crosses 0: a smooth function
    of the parameters.
    """
    summary = exact.summary()
    i_x = int(np.argmax(exact.displacement_m))
    i_a = int(np.argmin(exact.acceleration_mps2))
    i_v = int(np.argmin(exact.velocity_mps))
    dt = t.time_s[1] - t.time_s[0]
    zero = np.zeros(t.dv.shape[1])
    grads = {
        "max_crush_m": t.dx[i_x],
        "peak_deceleration_g": -t.da[i_a] / STANDARD_GRAVITY
        if exact.acceleration_mps2[i_a] < 0
        else zero,
        "rebound_speed_kmh": -t.dv[i_v] * 3.6 if exact.velocity_mps[i_v] < 0 else zero,
    }
    crossing = velocity_crossing(exact.velocity_mps)
    if crossing is None:
        grads["time_of_max_crush_s"] = zero
    else:
        j = crossing[0]
        v_j, v_k = exact.velocity_mps[j], exact.velocity_mps[j + 1]
        # d/dv_j [v_j / (v_j - v_k)] = -v_k / (v_j - v_k)^2 ; d/dv_k = v_j / (v_j - v_k)^2
        denominator = (v_j - v_k) ** 2
        grads["time_of_max_crush_s"] = dt * (-v_k * t.dv[j] + v_j * t.dv[j + 1]) / denominator
    values = {name: float(getattr(summary, name)) for name in OUTPUT_NAMES}
    return values, {name: grads[name] for name in OUTPUT_NAMES}


def effective_sample_size(residuals: np.ndarray) -> float:
    """N (1 - rho) / (1 + rho) for lag-1 autocorrelation rho (an AR(1) view of the residuals)."""
    r = residuals - residuals.mean()
    denominator = float(r @ r)
    if r.size < 3 or denominator == 0:
        return float(r.size)
    rho = float(np.clip((r[:-1] @ r[1:]) / denominator, -0.99, 0.999))
    return float(np.clip(r.size * (1 - rho) / (1 + rho), 1.0, r.size))


LEVEL = 0.95  # the confidence of every prediction band


def band_quantile(level_dof: float) -> float:
    """The two-sided 95 % quantile of Student's t with the noise level's degrees of freedom
    (the normal's, 1.96, when they are infinite)."""
    return float(student_t.ppf(0.5 + LEVEL / 2, level_dof))


@dataclass
class Statistics:
    """Gauss-Newton statistics of a fit at its parameters.

    ``level_dof`` is the degrees of freedom of the estimated noise level behind ``covariance``
    (Satterthwaite's for the integrated-noise level, n_effective - p for ar1, n - p for white):
    a band of a given confidence uses Student's t with them.
    """

    sigma_m: float
    n_samples: int
    n_effective: float
    estimable: np.ndarray
    covariance: np.ndarray
    covariance_uncorrected: np.ndarray
    singular_values: np.ndarray
    weak_combinations: list[str]
    reasons: dict[str, str] = field(default_factory=dict)
    level_dof: float = math.inf


def _describe(vector: np.ndarray, names: list[str], share: float = 0.1) -> str:
    """A direction of parameter space in words: who moves together, who against."""
    biggest = int(np.argmax(np.abs(vector)))
    main = [
        i for i in np.argsort(-np.abs(vector)) if abs(vector[i]) >= share * abs(vector[biggest])
    ]
    if len(main) == 1:
        return f"{names[biggest]} alone barely changes the crash"
    same = [names[i] for i in main if np.sign(vector[i]) == np.sign(vector[biggest])]
    other = [names[i] for i in main if np.sign(vector[i]) != np.sign(vector[biggest])]
    text = " and ".join([", ".join(same)]) + (" move together" if len(same) > 1 else " moves")
    if other:
        text += f" against {', '.join(other)}"
    return text + " without changing the crash"


def integrated_noise_shape(n_samples: int, dt_s: float) -> np.ndarray:
    """Covariance of displacement noise that is white acceleration noise of unit variance per
    step integrated twice.

    The measured displacement comes from integrating a noisy, filtered acceleration (forward
    Euler from the known impact speed), so its error is C w with
    C[k, i] = dt^2 (k - 1 - i) for i <= k - 2 and w the acceleration noise on the model grid;
    with w white of unit variance the covariance is C C^T. Its level is set by
    :func:`statistics` from the displacement residuals.
    """
    k, i = np.meshgrid(np.arange(n_samples), np.arange(n_samples), indexing="ij")
    integrate = np.where(i <= k - 2, dt_s**2 * (k - 1 - i), 0.0)
    return integrate @ integrate.T


def residual_level(
    jacobian: np.ndarray, residuals: np.ndarray, weights: np.ndarray, shape: np.ndarray
) -> tuple[float, float]:
    """Level q of the noise covariance q S (``shape`` S) from the residuals of a weighted fit,
    and its degrees of freedom.

    The method of moments: E[r^T W r] = q tr(B), B = W M S M^T, M = I - J (J^T W J)^-1 J^T W
    the weighted least-squares residual maker (RSS / (n - p) generalised to correlated noise).
    Twice-integrated noise puts nearly all its energy in a few slow modes, so the estimate is
    worth few independent squares: Satterthwaite's nu = 2 tr(B)^2 / tr(B^2), with
    q nu / E[q] approximately chi-squared with nu degrees of freedom.
    """
    weighted = jacobian * weights[:, None]
    maker = np.eye(residuals.size) - jacobian @ np.linalg.solve(jacobian.T @ weighted, weighted.T)
    b = (maker * weights[:, None]) @ shape @ maker.T
    trace = float(np.trace(b))
    if trace <= 0:
        return 0.0, float(residuals.size)
    level = float(residuals @ (weights * residuals)) / trace
    return level, 2 * trace**2 / float(np.sum(b * b.T))


def statistics(
    jacobian: np.ndarray,
    residuals: list[np.ndarray],
    model: VehicleModel,
    noise: str = "integrated",
) -> Statistics:
    """Fisher information J^T J / sigma^2, covariance, null space and weak combinations.

    Parameters held fixed or sitting on a bound get no standard error (lmfit's habit), with the
    reason; directions the data do not determine (singular values below a tolerance of the
    scaled Jacobian) are named and their parameters get no standard error either. The plain
    covariance assumes independent residuals; integrated-noise residuals are strongly
    correlated. The corrected covariance (``noise``): "integrated", the sandwich of the
    objective's weighted least squares for white acceleration noise integrated twice, its level
    from the residuals by :func:`residual_level` (so the residuals must be those of a fit at its
    optimum, and a misfit counts as noise); "ar1", the plain one inflated by N / N_eff
    (effective sample size of each test's residuals, lag-1 autocorrelation); "white", the plain
    one. Which parameters are free, and their bounds, are the model's (its parameter
    description); ``jacobian`` has a column for each.
    """
    names = model.parameter_names
    theta, free, lower, upper = model.values, model.free, model.lower, model.upper
    n_all = len(names)
    span = np.where(upper > lower, upper - lower, 1.0)
    reasons: dict[str, str] = {}
    on_bound = np.zeros(n_all, dtype=bool)
    for i, (name, info) in enumerate(zip(names, model.parameter_info, strict=True)):
        if not free[i]:
            reasons[name] = f"fixed, not identified: {info.why}" if info.why else "fixed"
        elif theta[i] <= lower[i] + 1e-6 * span[i]:
            reasons[name] = "at its lower bound: the uncertainty cannot be estimated"
            on_bound[i] = True
        elif theta[i] >= upper[i] - 1e-6 * span[i]:
            reasons[name] = "at its upper bound: the uncertainty cannot be estimated"
            on_bound[i] = True
    active = free & ~on_bound
    all_r = np.concatenate(residuals)
    n = all_r.size
    p = int(active.sum())
    sigma2 = float(all_r @ all_r) / max(1, n - p)
    n_eff = float(sum(effective_sample_size(r) for r in residuals))
    scaled = jacobian[:, active] * span[active]
    _, singular, vt = np.linalg.svd(scaled, full_matrices=False)
    null = singular < NULL_SPACE_TOLERANCE * singular[0] if singular.size else np.array([], bool)
    active_names = [names[i] for i in np.nonzero(active)[0]]
    weak = [
        f"{_describe(vt[k], active_names)} (singular value {singular[k]:.3g})"
        for k in np.argsort(singular)[: min(3, singular.size)]
    ]
    estimable = active.copy()
    null_vectors = vt[null]
    for j, name in enumerate(active_names):
        loadings = np.abs(null_vectors[:, j]) if null_vectors.size else np.zeros(0)
        if loadings.size and loadings.max() > NULL_LOADING:
            k = int(np.argmax(loadings))
            estimable[names.index(name)] = False
            reasons[name] = f"not identifiable: {_describe(null_vectors[k], active_names)}"
    covariance_plain = np.full((n_all, n_all), np.nan)
    covariance = covariance_plain.copy()
    index = np.nonzero(estimable)[0]
    level_dof = float(max(1, n - p))
    if index.size:
        block = np.ix_(index, index)
        # In range-scaled coordinates, where the null-space test was made; back in units below.
        scale = span[index]
        j = jacobian[:, index] * scale
        inverse = np.linalg.inv(j.T @ j) * np.outer(scale, scale)
        j = jacobian[:, index]
        covariance_plain[block] = sigma2 * inverse
        if noise == "ar1":
            covariance[block] = sigma2 * inverse * (n / n_eff)
            level_dof = max(1.0, n_eff - p)
        elif noise == "integrated":
            # Sandwich for the objective's weighted least squares (1000 / L per test) on
            # displacement whose noise is white acceleration noise integrated twice, its level
            # from the displacement residuals (the misfit counted as noise).
            weights = np.concatenate(
                [np.full(r.size, residual_weight(r.size) ** 2) for r in residuals]
            )
            shape = np.zeros((n, n))
            start = 0
            for r in residuals:
                stop = start + r.size
                shape[start:stop, start:stop] = integrated_noise_shape(r.size, model.dt_s)
                start = stop
            level, level_dof = residual_level(j * scale, all_r, weights, shape)
            weighted_j = j * weights[:, None]
            weighted_inverse = np.linalg.inv((j * scale).T @ (weighted_j * scale))
            weighted_inverse *= np.outer(scale, scale)
            sandwich = weighted_inverse @ (weighted_j.T @ shape @ weighted_j) @ weighted_inverse
            covariance[block] = level * 0.5 * (sandwich + sandwich.T)
        else:
            covariance[block] = covariance_plain[block]
    return Statistics(
        float(np.sqrt(sigma2)),
        n,
        n_eff,
        estimable,
        covariance,
        covariance_plain,
        singular,
        weak,
        reasons,
        level_dof,
    )


def correlation(covariance: np.ndarray) -> np.ndarray:
    """Correlation matrix of a covariance (NaN where undefined)."""
    std = np.sqrt(np.diag(covariance))
    with np.errstate(invalid="ignore", divide="ignore"):
        return covariance / np.outer(std, std)


def elasticities(
    values: dict[str, float],
    grads: dict[str, np.ndarray],
    values_of_parameters: np.ndarray,
    impact_speed_kmh: float,
) -> dict[str, np.ndarray]:
    """d ln y / d ln p for every output and parameter (and the impact speed)."""
    point = np.append(values_of_parameters, impact_speed_kmh)
    # An output that is not defined (NaN: a car that never stops has no maximum crush) has no
    # elasticity either; both branches of np.where are evaluated, hence the errstate.
    with np.errstate(divide="ignore", invalid="ignore"):
        return {
            name: np.where(values[name] != 0, grads[name] * point / values[name], 0.0)
            for name in values
        }


def prediction_band(t: Trajectories, covariance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Delta-method standard deviation of displacement and acceleration over time."""
    cov = np.nan_to_num(covariance)
    n = cov.shape[0]
    jx, ja = t.dx[:, :n], t.da[:, :n]
    return (
        np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", jx, cov, jx), 0.0)),
        np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", ja, cov, ja), 0.0)),
    )


def stack_tests(
    model: VehicleModel,
    measured: Sequence[tuple[float, np.ndarray]],
    eps: float = ANALYSIS_SMOOTHING_M,
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Jacobian of the displacement (all tests stacked, every parameter; not the impact speed)
    and the residuals."""
    blocks, residuals = [], []
    for speed, displacement in measured:
        t = trajectories(model, speed, displacement.size, eps)
        blocks.append(t.dx[:, :-1])
        residuals.append(t.x - displacement)
    return np.vstack(blocks), residuals


@dataclass
class SpeedAnalysis:
    """Outputs, derivatives, elasticities and prediction band at one impact speed."""

    impact_speed_kmh: float
    trajectories: Trajectories
    outputs: dict[str, float]
    gradients: dict[str, np.ndarray]
    elasticities: dict[str, np.ndarray]
    band_x_m: np.ndarray
    band_a_mps2: np.ndarray


@dataclass
class SensitivityResult:
    """What :func:`analyse` found; :meth:`to_dict` is the content of sensitivity.json."""

    model: VehicleModel
    tests: list[str]
    statistics: Statistics | None
    speeds: list[SpeedAnalysis]
    test_jacobians: list[Trajectories]

    @property
    def band_quantile(self) -> float:
        """The multiplier of a standard deviation for a 95 % band (Student's t with the noise
        level's degrees of freedom; 1.96 without statistics)."""
        dof = self.statistics.level_dof if self.statistics is not None else math.inf
        return band_quantile(dof)

    def std_error(self, corrected: bool = True) -> dict[str, float | None]:
        """Standard error per parameter, None where it cannot be estimated."""
        names = self.model.parameter_names
        if self.statistics is None:
            return dict.fromkeys(names)
        cov = self.statistics.covariance if corrected else self.statistics.covariance_uncorrected
        std = np.sqrt(np.diag(cov))
        return {
            name: (float(s) if np.isfinite(s) else None) for name, s in zip(names, std, strict=True)
        }

    def _per_speed(self, pick) -> dict:
        keyed = {f"{s.impact_speed_kmh:g}": pick(s) for s in self.speeds}
        return next(iter(keyed.values())) if len(keyed) == 1 else keyed

    def to_dict(self) -> dict:
        """The JSON document (matrices in the order of ``parameters``; null where undefined)."""

        def clean(matrix: np.ndarray) -> list:
            return [[None if not np.isfinite(v) else float(v) for v in row] for row in matrix]

        parameter_names = self.model.parameter_names
        names = [*parameter_names, SPEED]

        def mapping(vector: np.ndarray) -> dict[str, float]:
            return {name: float(value) for name, value in zip(names, vector, strict=True)}

        stats = self.statistics
        document = {
            "parameters": parameter_names,
            "values": dict(zip(parameter_names, map(float, self.model.values), strict=True)),
            "effects": self.model.effect_names,
            "units": {info.name: info.unit for info in self.model.parameter_info},
            "tests": self.tests,
            "std_error": self.std_error(True),
            "std_error_uncorrected": self.std_error(False),
            "std_error_reason": stats.reasons
            if stats
            else dict.fromkeys(parameter_names, "no measurements given: nothing to estimate from"),
            "covariance": clean(stats.covariance) if stats else None,
            "correlation": clean(correlation(stats.covariance)) if stats else None,
            "singular_values": [float(s) for s in stats.singular_values] if stats else [],
            "weak_combinations": stats.weak_combinations if stats else [],
            "sigma_m": stats.sigma_m if stats else None,
            "n_samples": stats.n_samples if stats else 0,
            "n_effective": stats.n_effective if stats else 0,
            "noise_level_dof": stats.level_dof if stats else None,
            "speeds_kmh": [s.impact_speed_kmh for s in self.speeds],
            "outputs": self._per_speed(lambda s: s.outputs),
            "derivatives": self._per_speed(
                lambda s: {k: mapping(g) for k, g in s.gradients.items()}
            ),
            "elasticities": self._per_speed(
                lambda s: {k: mapping(e) for k, e in s.elasticities.items()}
            ),
        }
        return document


def analyse(
    model: VehicleModel,
    measured: Sequence[tuple[str, float, np.ndarray]] = (),
    speeds_kmh: Sequence[float] = (),
    eps: float = ANALYSIS_SMOOTHING_M,
    noise: str = "integrated",
) -> SensitivityResult:
    """The full analysis of a model.

    Parameters
    ----------
    model : VehicleModel
        The model, usually identified, with its effects and its parameter description (which
        parameters are free, their bounds).
    measured : sequence of (name, impact speed [km/h], displacement on the model grid)
        The measurements for the statistics (none: derivatives only).
    speeds_kmh : sequence of float
        Where to compute outputs, derivatives and prediction bands (default: the measured
        speeds, or the model's scaling speeds).
    noise : {"integrated", "ar1", "white"}
        How the corrected covariance treats the correlated residuals: displacement noise as
        acceleration noise integrated twice, its level from the displacement residuals
        (sandwich estimate, the default), an AR(1) effective sample size, or none (the plain,
        optimistic Gauss-Newton estimate).
    """
    stats = None
    test_jacobians = []
    if measured:
        jacobian, residuals = stack_tests(model, [(v, d) for _, v, d in measured], eps)
        stats = statistics(jacobian, residuals, model, noise)
        test_jacobians = [trajectories(model, v, d.size, eps) for _, v, d in measured]
    speeds = list(speeds_kmh) or [v for _, v, _ in measured] or list(model.scaling_speeds_kmh)
    n_all = len(model.parameter_names)
    covariance = stats.covariance if stats else np.zeros((n_all, n_all))
    analyses = []
    for speed in speeds:
        exact = simulate(model, speed)  # what ``lpm simulate`` runs, until x returns to 0
        t = trajectories(model, speed, max(exact.time_s.size, 2), eps)
        values, grads = crash_outputs(exact, t)
        band_x, band_a = prediction_band(t, covariance)
        analyses.append(
            SpeedAnalysis(
                speed,
                t,
                values,
                grads,
                elasticities(values, grads, model.values, speed),
                band_x,
                band_a,
            )
        )
    return SensitivityResult(
        model, [name for name, _, _ in measured], stats, analyses, test_jacobians
    )
