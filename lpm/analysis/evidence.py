"""Model evidence for discovery: the Laplace approximation of the marginal likelihood.

Each candidate model is a least-squares fit, residuals r (N,) and Jacobian J (N, k) in its k free
parameters. The evidence is the likelihood integrated over a uniform prior on the parameters'
bounds, in unit-scaled coordinates u = (theta - lower) / (upper - lower), where the prior density
is 1 on the unit cube. The noise is Gaussian with a variance estimated from the fit; the N
correlated residuals count as ``n_effective`` independent ones (:func:`effective_samples`). The
formulas and their meaning are in docs/decisions/evidence.md.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import erfcx, logsumexp

# Posterior odds at which the best model counts as separated from another: it is at least this
# many times as probable given the data (20:1, a posterior probability of 0.95 between the two).
DECISION_ODDS = 20.0

# Precision of the Gaussian stand-in for the unit box prior along a free parameter, chosen so
# that its peak density is the box's density, 1: 2 pi for a full Gaussian (estimate inside its
# bounds), pi / 2 for a half Gaussian on the inner side (estimate at a bound).
INTERIOR_PRIOR_PRECISION = 2.0 * np.pi
BOUND_PRIOR_PRECISION = np.pi / 2.0


@dataclass(frozen=True)
class LogEvidence:
    """The log evidence of one fitted model and its parts [nats].

    Attributes
    ----------
    total : float
        ``fit + occam``, the log marginal likelihood.
    fit : float
        Log likelihood at the estimate, noise variance at its estimate.
    occam : float
        Log of the share of the prior the data leave (at most 0).
    log_det_hessian : float
        ln det of the Gauss-Newton Hessian in unit coordinates (-inf when singular).
    n_determined : int
        Directions whose Hessian eigenvalue exceeds the prior's precision 2 pi (the data
        determine them better than the bounds do).
    noise_variance : float
        The noise variance used [units of r squared].
    """

    total: float
    fit: float
    occam: float
    log_det_hessian: float
    n_determined: int
    noise_variance: float


def _integrated_autocorrelation_time(series: np.ndarray) -> float:
    """Geyer's initial monotone sequence estimate of 1 + 2 sum_k rho_k of one series, at least
    1 (1 for a series of fewer than 4 samples or all zero). The autocorrelation is taken about
    zero, the likelihood's noise mean."""
    x = np.asarray(series, dtype=float)
    n = x.size
    if n < 4 or not np.any(x):
        return 1.0
    spectrum = np.fft.rfft(x, 2 * n)
    autocovariance = np.fft.irfft(spectrum * np.conj(spectrum))[:n] / n
    rho = autocovariance / autocovariance[0]
    pairs = rho[: 2 * (n // 2)].reshape(-1, 2).sum(axis=1)
    ends = np.flatnonzero(pairs <= 0)
    pairs = pairs[: ends[0] if ends.size else pairs.size]
    tau = -1.0 + 2.0 * np.sum(np.minimum.accumulate(pairs))
    return max(tau, 1.0)


def effective_samples(residuals_per_test: Sequence[np.ndarray]) -> float:
    """The number of effectively independent residuals over all tests.

    Each test counts n / tau, tau its residuals' integrated autocorrelation time estimated by
    Geyer's initial monotone sequence (sums of pairs of the autocorrelation about zero, kept
    while positive and made non-increasing); tau is at least 1, so a test counts at most its n
    samples.
    """
    if len(residuals_per_test) == 0:
        raise ValueError("effective_samples needs the residuals of at least one test")
    return float(
        sum(np.size(r) / _integrated_autocorrelation_time(np.ravel(r)) for r in residuals_per_test)
    )


def unit_scaled(
    jacobian: np.ndarray,
    values: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    free: np.ndarray,
    tolerance: float = 1e-6,
) -> tuple[np.ndarray, np.ndarray]:
    """The Jacobian in the free parameters' unit coordinates and which bound each one is at.

    Returns ``J[:, free] * (upper - lower)[free]`` and, per free parameter, -1 at its lower
    bound, +1 at its upper bound, 0 inside (within ``tolerance`` of the unit width).
    """
    free = np.asarray(free, dtype=bool)
    width = (np.asarray(upper, dtype=float) - np.asarray(lower, dtype=float))[free]
    unit = (np.asarray(values, dtype=float)[free] - np.asarray(lower, dtype=float)[free]) / width
    side = np.where(unit <= tolerance, -1, np.where(unit >= 1.0 - tolerance, 1, 0))
    return np.asarray(jacobian, dtype=float)[:, free] * width, side


def log_evidence(
    residuals: np.ndarray,
    jacobian_unit: np.ndarray,
    n_effective: float,
    *,
    floor: float = 0.0,
    bound_side: np.ndarray | None = None,
    noise_variance: float | None = None,
) -> LogEvidence:
    """Laplace approximation of the log evidence of a least-squares fit.

    The likelihood of the N residuals, tempered by w = n_effective / N, is Gaussian with the
    noise variance ``max(SSR, floor) / N`` (its maximum; or ``noise_variance`` if known); the
    Gauss-Newton Hessian is ``w J^T J / variance``. A Gaussian of the box's peak density stands
    in for the prior along each free parameter (half of one at a bound, where the likelihood's
    slope enters too), so a direction the data do not determine costs nothing.

    Parameters
    ----------
    residuals : numpy.ndarray
        r (N,) at the estimate.
    jacobian_unit : numpy.ndarray
        dr/du (N, k) in the free parameters' unit coordinates (:func:`unit_scaled`).
    n_effective : float
        Effectively independent samples (:func:`effective_samples`), shared by compared models.
    floor : float
        The SSR that correct physics would leave; an SSR below it counts as the floor.
    bound_side : numpy.ndarray, optional
        Per free parameter -1 (at its lower bound), +1 (upper) or 0 (inside, the default).
    noise_variance : float, optional
        A known noise variance instead of the estimate.
    """
    r = np.ravel(np.asarray(residuals, dtype=float))
    jacobian = np.asarray(jacobian_unit, dtype=float).reshape(r.size, -1)
    n_samples, k = jacobian.shape
    if not 0.0 < n_effective <= n_samples:
        raise ValueError(f"n_effective {n_effective} must lie in (0, N = {n_samples}]")
    weight = n_effective / n_samples
    ssr = max(float(r @ r), floor)
    variance = ssr / n_samples if noise_variance is None else float(noise_variance)
    if not variance > 0.0:
        raise ValueError("the noise variance is zero: give a floor or a noise_variance")
    fit = -0.5 * n_effective * np.log(2.0 * np.pi * variance) - 0.5 * weight * ssr / variance

    side = np.zeros(k, dtype=int) if bound_side is None else np.asarray(bound_side, dtype=int)
    hessian = weight * (jacobian.T @ jacobian) / variance
    singular = np.linalg.svd(jacobian, compute_uv=False) ** 2 * weight / variance
    eigenvalues = np.concatenate([singular, np.zeros(k - singular.size)])
    log_det_hessian = float(np.sum(np.log(eigenvalues))) if np.all(eigenvalues > 0) else -np.inf

    prior_precision = np.where(side == 0, INTERIOR_PRIOR_PRECISION, BOUND_PRIOR_PRECISION)
    precision = hessian + np.diag(prior_precision)
    _, log_det_precision = np.linalg.slogdet(precision)
    occam = 0.5 * k * np.log(2.0 * np.pi) - 0.5 * log_det_precision
    at_bound = side != 0
    if np.any(at_bound):
        # Slope of -ln L inward from the bound (>= 0 at a constrained optimum).
        gradient = weight * (jacobian.T @ r) / variance
        inward = np.maximum(-side[at_bound] * gradient[at_bound], 0.0)
        spread = np.sqrt(np.diag(np.linalg.inv(precision))[at_bound])
        occam += float(np.sum(np.log(0.5 * erfcx(inward * spread / np.sqrt(2.0)))))
    return LogEvidence(
        total=float(fit + occam),
        fit=float(fit),
        occam=float(occam),
        log_det_hessian=log_det_hessian,
        n_determined=int(np.sum(eigenvalues > INTERIOR_PRIOR_PRECISION)),
        noise_variance=variance,
    )


def posterior_probabilities(
    log_evidences: Mapping[str, float], prior: Mapping[str, float] | None = None
) -> dict[str, float]:
    """Posterior probability of each model from its log evidence (equal prior odds by default;
    ``prior`` weights need not sum to 1). A log evidence of -inf gets probability 0."""
    names = list(log_evidences)
    values = np.array([log_evidences[name] for name in names], dtype=float)
    weights = np.ones(len(names)) if prior is None else np.array([prior[n] for n in names], float)
    if values.size == 0 or np.any(np.isnan(values)) or np.any(values == np.inf):
        raise ValueError("log evidences must be finite or -inf, at least one model")
    if np.any(weights < 0) or not np.any(weights > 0):
        raise ValueError("prior weights must be non-negative, at least one positive")
    with np.errstate(divide="ignore"):
        log_posterior = values + np.log(weights)
    if np.all(log_posterior == -np.inf):
        raise ValueError("every model has zero posterior weight (log evidence -inf)")
    probability = np.exp(log_posterior - logsumexp(log_posterior))
    return dict(zip(names, probability.tolist(), strict=True))


def not_separable(probabilities: Mapping[str, float], odds: float = DECISION_ODDS) -> list[str]:
    """The models the data cannot separate from the most probable one: those whose posterior
    probability is more than 1 / ``odds`` of the best's, most probable first (the best
    included; more than one name means the choice is ambiguous)."""
    if not odds > 1.0:
        raise ValueError(f"decision odds {odds} must exceed 1")
    best = max(probabilities.values())
    kept = [name for name, p in probabilities.items() if p * odds > best]
    return sorted(kept, key=lambda name: -probabilities[name])
