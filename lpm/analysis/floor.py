"""The floor of a fit: the Etot that the model's scheme, the filter and the sensor noise would
leave had the model the right physics. Discovery compares what a fit leaves with it."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import block_diag

from lpm.fit.identify import IdentificationResult
from lpm.fit.local_stage import LocalSolver
from lpm.fit.objective import residual_weight
from lpm.fit.problem import IdentificationProblem
from lpm.fit.recorded import recorded_pulse
from lpm.fit.residuals import Residuals
from lpm.model.vehicle import VehicleModel

MIN_PRE_IMPACT_SAMPLES = 20  # fewer samples before impact: no estimate of the sensor noise
FLOOR_SMOOTHING_M = 3e-4  # the Jacobian of the floor: the last width of the Ipopt stage
FLOOR_MAX_ITER = 300  # Ipopt iterations a width of the floor's longer refit
FLOOR_RESUMES = 3  # at most this many resumptions of a refit stopped by the iteration limit
FLOOR_RESUME_GAIN = 0.01  # resumed again only while a resumption gained this share of Etot


@dataclass
class Floor:
    """What a fit of the right physics would still leave, as Etot: the model's scheme at its step
    after a refit (``scheme``), and the sensor noise outside the span of the baseline's
    residual Jacobian, which a fit absorbs (``noise``; None without records before impact)."""

    noise: float | None
    scheme: float

    @property
    def total(self) -> float:
        """Noise and scheme together."""
        return self.scheme + (self.noise or 0.0)


def integrated_noise_covariance(time_s: np.ndarray, density: float) -> np.ndarray:
    """Covariance of white acceleration noise integrated twice from t = 0 [m^2].

    ``density`` is the noise variance times its sample interval [m^2/s^3]; then
    cov(x(t), x(u)) = density (t u m - (t + u) m^2 / 2 + m^3 / 3) with m = min(t, u), whose
    diagonal is density t^3 / 3.
    """
    t, u = np.meshgrid(time_s, time_s, indexing="ij")
    m = np.minimum(t, u)
    return density * (t * u * m - (t + u) * m**2 / 2 + m**3 / 3)


def _outside(basis: np.ndarray, covariance: np.ndarray) -> float:
    """trace((I - P) S (I - P)) for the projection P onto an orthonormal ``basis``."""
    return float(np.trace(covariance) - np.trace(basis.T @ covariance @ basis))


def recorded_crash(model: VehicleModel, data, length: int) -> np.ndarray:
    """The displacement [m] a test's recording and preprocessing would give of a model's
    continuous crash (:func:`lpm.fit.recorded.recorded_pulse`) on the model grid."""
    recorded = recorded_pulse(model, data.done, (length - 1) * model.dt_s)
    grid = np.arange(length) * model.dt_s
    return np.interp(grid, recorded.time_s, recorded.displacement_m)


def _floor_refit(problem: IdentificationProblem, start: np.ndarray) -> float:
    """The lowest Etot (exact model) the Ipopt stage reaches from ``start`` through the schedule
    without its widest width, with the identification's iterations a width and with
    :data:`FLOOR_MAX_ITER`; the longer run is resumed from where it ended while a width was
    stopped by the iteration limit and the run gained at least :data:`FLOOR_RESUME_GAIN` (at
    most :data:`FLOOR_RESUMES` times). Every run is an upper bound of the floor's minimum, and
    a longer one is not always lower on the exact model (it minimises the smooth one)."""
    short = LocalSolver(problem)
    widths = short.options.smoothing_steps_m[1:] or short.options.smoothing_steps_m
    found = [short.solve(start, widths).objective]
    solver = LocalSolver(problem, replace(short.options, max_iter=FLOOR_MAX_ITER))
    run = solver.solve(start, widths)
    found.append(run.objective)
    for _ in range(FLOOR_RESUMES):
        if "Maximum_Iterations_Exceeded" not in run.statuses:
            break
        resumed = solver.solve(run.values, widths)
        gained = run.objective - resumed.objective
        run = resumed
        found.append(run.objective)
        if gained < FLOOR_RESUME_GAIN * (run.objective + gained):
            break
    return min(found)


def fit_floor(result: IdentificationResult) -> Floor:
    """The floor of the baseline's fit (see :class:`Floor`).

    Scheme: the baseline's model refitted by the Ipopt stage (:func:`_floor_refit`), from the
    baseline, to the continuous crash of that same model as the tests' recording and
    preprocessing would give it (:func:`recorded_crash`): what the model's scheme and the
    filter leave on a crash the model describes exactly; with Cest identified, the lower of
    that refit and the same with Cest held at the model's. Noise: the raw acceleration before
    t = 0 is noise; integrated twice from the impact, white noise of variance s^2 sampled every
    h has the covariance of :func:`integrated_noise_covariance`, nearly all of which a fit
    absorbs (a twice-integrated random walk is mostly one smooth bend): its part outside the
    span of the baseline's residual Jacobian counts. Both parts weigh the residuals as Eq. 9.
    """
    model = result.model
    problem = result.problem
    measurements = problem.measurements
    continuous = [
        replace(meas, displacement_m=recorded_crash(model, data, meas.displacement_m.size))
        for meas, data in zip(measurements, result.identification, strict=True)
    ]
    scheme_problem = replace(problem, template=model, measurements=continuous)
    scheme = _floor_refit(scheme_problem, scheme_problem.vector_of(model))
    if problem.cest_speeds_kmh:
        # Identified, Cest adds a direction the crashes barely fix, along which the refit may
        # stop early; held at the model's, the refit is another upper bound of the floor.
        held = replace(scheme_problem.fixed_cest(), template=model)
        scheme = min(scheme, _floor_refit(held, held.vector_of(model)))
    blocks = []
    for data in result.identification:
        test = data.done.test
        before = test.acceleration_mps2[test.time_s < 0]
        if before.size < MIN_PRE_IMPACT_SAMPLES:
            blocks = None
            break
        t = data.done.pulse.time_s
        density = float(np.var(before)) * test.sample_interval_s
        blocks.append(integrated_noise_covariance(t, density) * residual_weight(t.size) ** 2)
    noise = None
    if blocks:
        residuals = Residuals(model, measurements, "smooth", problem.cest_speeds_kmh)
        _, jac = residuals(problem.vector_of(model), FLOOR_SMOOTHING_M)
        u, singular, _ = np.linalg.svd(jac[:, problem.free], full_matrices=False)
        basis = u[:, singular > singular[0] * 1e-10]
        noise = _outside(basis, block_diag(*blocks))
    return Floor(noise, scheme)
