"""Evidence for model choice: the Laplace evidence against exact integrals, effective samples of
AR(1) series, nested polynomials under white and correlated noise, posterior probabilities."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import dblquad, quad
from scipy.signal import lfilter
from scipy.special import gammaln
from scipy.stats import norm

from lpm.analysis.evidence import (
    DECISION_ODDS,
    effective_samples,
    log_evidence,
    not_separable,
    posterior_probabilities,
    unit_scaled,
)

SEEDS = range(20)  # fixed before the first run


def _ar1(rng: np.random.Generator, n: int, rho: float, sd: float = 1.0) -> np.ndarray:
    """A stationary AR(1) series of marginal standard deviation ``sd``."""
    shocks = rng.standard_normal(n) * sd * np.sqrt(1.0 - rho**2)
    return lfilter([1.0], [1.0, -rho], shocks, zi=[rho * sd * rng.standard_normal()])[0]


def _line_problem(seed: int, n: int = 40, sigma: float = 0.3):
    """y = 0.4 + 1.5 x + noise, its least-squares fit and the box of half-width 200 standard
    errors around the truth (so the likelihood lies well inside it)."""
    rng = np.random.default_rng(seed)
    x = np.linspace(-1.0, 1.0, n)
    design = np.column_stack([np.ones(n), x])
    y = design @ np.array([0.4, 1.5]) + sigma * rng.standard_normal(n)
    estimate, *_ = np.linalg.lstsq(design, y, rcond=None)
    standard_error = sigma * np.sqrt(np.diag(np.linalg.inv(design.T @ design)))
    truth = np.array([0.4, 1.5])
    lower, upper = truth - 200 * standard_error, truth + 200 * standard_error
    return design, y, estimate, standard_error, lower, upper


@pytest.mark.parametrize("weight", [1.0, 0.25])
def test_laplace_evidence_of_a_linear_model_equals_the_integral_over_its_box(weight):
    sigma = 0.3
    design, y, estimate, standard_error, lower, upper = _line_problem(seed=1, sigma=sigma)
    n = y.size

    def log_likelihood(a, b):
        r = design @ np.array([a, b]) - y
        return weight * (-0.5 * n * np.log(2 * np.pi * sigma**2) - 0.5 * r @ r / sigma**2)

    peak = log_likelihood(*estimate)
    # The integrand beyond 12 standard errors of the (tempered) peak is below exp(-70).
    half = 12 * standard_error / np.sqrt(weight)
    integral, _ = dblquad(
        lambda b, a: np.exp(log_likelihood(a, b) - peak),
        estimate[0] - half[0],
        estimate[0] + half[0],
        estimate[1] - half[1],
        estimate[1] + half[1],
        epsabs=0.0,
        epsrel=1e-9,
    )
    exact = peak + np.log(integral) - np.sum(np.log(upper - lower))
    jacobian, side = unit_scaled(design, estimate, lower, upper, np.ones(2, dtype=bool))
    laplace = log_evidence(
        design @ estimate - y, jacobian, weight * n, noise_variance=sigma**2, bound_side=side
    )
    assert np.all(side == 0)
    # The prior's Gaussian stand-in costs 1/2 ln(1 + 2 pi / lambda) a direction: at most 2e-4.
    assert laplace.total == pytest.approx(exact, abs=5e-4)
    assert laplace.fit == pytest.approx(peak, rel=1e-12)
    assert laplace.n_determined == 2


@pytest.mark.parametrize("truth_in_standard_errors", [-0.5, -3.0])
def test_laplace_evidence_at_a_bound_equals_the_truncated_integral(truth_in_standard_errors):
    # y = b x + noise with b in [0, width] and the data wanting b < 0: the fit sits at b = 0,
    # where the likelihood still falls inward; the evidence is the integral over [0, width].
    n, sigma = 50, 0.2
    rng = np.random.default_rng(2)
    x = np.linspace(0.1, 1.0, n)
    standard_error = sigma / np.sqrt(x @ x)
    y = truth_in_standard_errors * standard_error * x + sigma * rng.standard_normal(n)
    width = 200 * standard_error
    assert x @ y < 0  # the unconstrained estimate lies below the bound

    def log_likelihood(b):
        r = b * x - y
        return -0.5 * n * np.log(2 * np.pi * sigma**2) - 0.5 * r @ r / sigma**2

    peak = log_likelihood(0.0)
    integral, _ = quad(
        lambda b: np.exp(log_likelihood(b) - peak), 0.0, 15 * standard_error, epsrel=1e-10
    )
    exact = peak + np.log(integral / width)
    jacobian, side = unit_scaled(x[:, None], [0.0], [0.0], [width], np.array([True]))
    laplace = log_evidence(-y, jacobian, n, noise_variance=sigma**2, bound_side=side)
    assert side.tolist() == [-1]
    assert laplace.total == pytest.approx(exact, abs=5e-4)


@pytest.mark.parametrize("side", [0, -1])
def test_occam_factor_of_a_weak_direction_is_at_most_one_and_near_the_box_integral(side):
    # One parameter, the likelihood exp(-lambda u^2 / 2) about the estimate at the box's centre
    # (side 0) or at its lower edge (side -1); the exact Occam factor is its integral over [0, 1].
    precisions = np.logspace(-4, 5, 60)
    laplace = np.array(
        [
            log_evidence(
                np.zeros(1), [[np.sqrt(lam)]], 1, noise_variance=1.0, bound_side=[side]
            ).occam
            for lam in precisions
        ]
    )
    root = np.sqrt(precisions)
    mass = norm.cdf(root / 2) - norm.cdf(-root / 2) if side == 0 else norm.cdf(root) - 0.5
    exact = 0.5 * np.log(2 * np.pi / precisions) + np.log(mass)
    assert np.all(laplace <= 0.0)
    assert np.all(laplace <= exact + 1e-9)
    assert np.max(exact - laplace) < 0.13
    assert exact[-1] - laplace[-1] < 1e-4


def test_a_parameter_the_data_do_not_see_costs_nothing():
    design, y, estimate, _, lower, upper = _line_problem(seed=3)
    jacobian, _ = unit_scaled(design, estimate, lower, upper, np.ones(2, dtype=bool))
    r = design @ estimate - y
    without = log_evidence(r, jacobian, y.size)
    with_blind = log_evidence(r, np.column_stack([jacobian, np.zeros(y.size)]), y.size)
    assert with_blind.total == pytest.approx(without.total, abs=1e-12)
    assert with_blind.log_det_hessian == -np.inf
    assert with_blind.n_determined == 2


def test_profiled_noise_gives_the_bayes_factors_of_noise_integrated_out():
    # With sigma integrated out under p(sigma) ~ 1/sigma, a linear model's evidence in a wide
    # box is closed-form; its common constant cancels in the factors between models.
    n = 300
    rng = np.random.default_rng(4)
    x = np.linspace(-1.0, 1.0, n)
    y = 0.3 + 0.5 * x - 0.8 * x**2 + 0.2 * rng.standard_normal(n)
    profiled, integrated = [], []
    for degree in range(1, 5):
        design = np.vander(x, degree + 1, increasing=True) * 10.0  # box [-5, 5] a coefficient
        r = design @ np.linalg.lstsq(design, y, rcond=None)[0] - y
        k, ssr = degree + 1, r @ r
        profiled.append(log_evidence(r, design, n).total)
        integrated.append(
            -(n - k) / 2 * np.log(np.pi * ssr)
            - 0.5 * np.linalg.slogdet(design.T @ design)[1]
            + gammaln((n - k) / 2)
            - np.log(2)
        )
    np.testing.assert_allclose(np.diff(profiled), np.diff(integrated), atol=0.05)


@pytest.mark.parametrize("rho", [0.0, 0.5, 0.9])
def test_effective_samples_of_ar1_series(rho):
    # Four tests of 5000 samples; n (1 - rho) / (1 + rho) each, within 15 % for every seed.
    for seed in range(5):
        rng = np.random.default_rng(seed)
        series = [_ar1(rng, 5000, rho) for _ in range(4)]
        expected = 4 * 5000 * (1 - rho) / (1 + rho)
        assert effective_samples(series) == pytest.approx(expected, rel=0.15)


def test_effective_samples_of_short_records_are_overstated_by_about_a_fifth():
    # A crash record's length (230 samples) and correlation (tau 19): over 200 seeds the median
    # n_eff is 1.18 times n (1 - rho) / (1 + rho), the middle 80 % from 0.56 to 1.84 times.
    rho, n = 0.9, 230
    rng = np.random.default_rng(11)
    ratios = [
        effective_samples([_ar1(rng, n, rho)]) / (n * (1 - rho) / (1 + rho)) for _ in range(200)
    ]
    assert 1.0 < np.median(ratios) < 1.4


def _polynomial_fits(y: np.ndarray, x: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Residuals and unit-scaled Jacobians of polynomials of degree 1 to 4 fitted to y, every
    coefficient in [-5, 5]."""
    fits = {}
    for degree in range(1, 5):
        design = np.vander(x, degree + 1, increasing=True)
        coefficients, *_ = np.linalg.lstsq(design, y, rcond=None)
        fits[str(degree)] = (design @ coefficients - y, design * 10.0)
    return fits


def _choices(rho: float, corrected: bool) -> tuple[list[int], list[float]]:
    """The degree each seed's evidence picks, and P(quadratic), for a quadratic (0.3 + 0.5 x -
    0.8 x^2 on 300 points) in AR(1) noise of standard deviation 0.2. Corrected: n_eff from the
    residuals of the candidate with the smallest SSR; uncorrected: n_eff = N."""
    x = np.linspace(-1.0, 1.0, 300)
    picks, quadratic = [], []
    for seed in SEEDS:
        rng = np.random.default_rng(seed)
        y = 0.3 + 0.5 * x - 0.8 * x**2 + _ar1(rng, x.size, rho, sd=0.2)
        fits = _polynomial_fits(y, x)
        closest = min(fits.values(), key=lambda fit: fit[0] @ fit[0])[0]
        n_effective = effective_samples([closest]) if corrected else float(x.size)
        probabilities = posterior_probabilities(
            {
                name: log_evidence(r, jacobian, n_effective).total
                for name, (r, jacobian) in fits.items()
            }
        )
        picks.append(int(max(probabilities, key=probabilities.get)))
        quadratic.append(probabilities["2"])
    return picks, quadratic


def test_evidence_picks_the_quadratic_in_white_noise():
    picks, quadratic = _choices(rho=0.0, corrected=True)
    assert picks.count(2) >= 19
    assert np.median(quadratic) > 0.9


def test_counting_effective_samples_stops_correlated_noise_from_choosing_higher_orders():
    naive, _ = _choices(rho=0.9, corrected=False)
    corrected, quadratic = _choices(rho=0.9, corrected=True)
    naive_higher = sum(degree > 2 for degree in naive)
    corrected_higher = sum(degree > 2 for degree in corrected)
    assert naive_higher >= 10
    assert corrected_higher <= 1
    assert corrected.count(2) >= 18
    assert np.median(quadratic) > 0.8


def test_posterior_probabilities_are_normalised_and_shift_invariant():
    log_evidences = {"base": -1200.3, "unloading": -1195.1, "second_mass": -1197.8}
    probabilities = posterior_probabilities(log_evidences)
    assert sum(probabilities.values()) == pytest.approx(1.0, abs=1e-12)
    shifted = posterior_probabilities({k: v + 1e6 for k, v in log_evidences.items()})
    for name in log_evidences:
        assert shifted[name] == pytest.approx(probabilities[name], rel=1e-9)
    # Independent definition: odds are exp of the difference of log evidences.
    assert probabilities["unloading"] / probabilities["second_mass"] == pytest.approx(
        np.exp(2.7), rel=1e-9
    )


def test_posterior_probabilities_with_minus_infinity_huge_gaps_and_a_prior():
    probabilities = posterior_probabilities({"a": -np.inf, "b": 0.0, "c": -1e6})
    assert probabilities == {"a": 0.0, "b": 1.0, "c": 0.0}
    weighted = posterior_probabilities({"a": 0.0, "b": 0.0}, prior={"a": 3.0, "b": 1.0})
    assert weighted["a"] == pytest.approx(0.75, rel=1e-12)
    with pytest.raises(ValueError):
        posterior_probabilities({"a": -np.inf, "b": -np.inf})
    with pytest.raises(ValueError):
        posterior_probabilities({"a": np.nan, "b": 0.0})


def test_models_within_the_decision_odds_are_not_separable():
    assert DECISION_ODDS == 20.0
    # 0.9 / 0.05 = 18 < 20: neither other model is separated from the best.
    assert not_separable({"a": 0.05, "b": 0.9, "c": 0.05}) == ["b", "a", "c"]
    # 0.96 / 0.04 = 24 > 20: separated.
    assert not_separable({"a": 0.96, "b": 0.04}) == ["a"]
    assert not_separable({"a": 0.5, "b": 0.5}, odds=3.0) == ["a", "b"]
