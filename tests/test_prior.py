"""The end prior of the Ipopt stage (lpm.fit.prior): its Jacobian against finite differences,
its value against the closed form it is stated by, zero for flat curve ends and along the
model's flat directions, and a noise-free truth with flat ends recovered with it."""

from __future__ import annotations

import numpy as np
import pytest

from lpm.fit.local_stage import FLAT_DIRECTIONS, LocalSolver, default_options
from lpm.fit.prior import END_SHARE, EndPrior, prior_weight, rms_miss_etot
from lpm.model.parameters import LOWER_BOUNDS, PAPER_VALUES, PARAMETER_NAMES, UPPER_BOUNDS
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel
from tests.virtual import noise_free_problem

NAMES = list(PARAMETER_NAMES)


def _at(**changes: float) -> np.ndarray:
    values = PAPER_VALUES.copy()
    for name, value in changes.items():
        values[NAMES.index(name)] = value
    return values


def test_the_jacobian_matches_central_differences():
    """Random points of the box, every column (the six parameters the prior reads and the
    twelve it does not): central differences with a step of 1e-6 of each parameter's span."""
    prior = EndPrior(NAMES, 0.37)
    rng = np.random.default_rng(11)
    span = UPPER_BOUNDS - LOWER_BOUNDS
    for _ in range(20):
        values = LOWER_BOUNDS + span * rng.uniform(0.01, 0.99, span.size)
        _, jac = prior(values)
        for column in range(span.size):
            step = np.zeros(span.size)
            step[column] = 1e-6 * span[column]
            difference = (prior(values + step)[0] - prior(values - step)[0]) / (2 * step[column])
            np.testing.assert_allclose(jac[:, column], difference, rtol=1e-6, atol=1e-12)


def test_an_identified_cest_at_the_top_of_its_range_costs_the_stated_rms_miss():
    """Two identified Cest values after the 18 (bounds 0.2-0.3 m and 0.3-0.45 m), the curve
    ends flat (no residual from the heights): at the bottom of both ranges the prior is 0, at
    the top of one it is the Etot of a 0.03 mm miss over three tests (2.7e-6), halfway a
    quarter of that; its Jacobian columns against central differences."""
    names = [*NAMES, "cest_20", "cest_35"]
    ends = ((18, 0.2, 0.3), (19, 0.3, 0.45))
    prior = EndPrior(names, 0.0, ends, rms_miss_etot(0.03, 3))
    flat = _at(k4_s=PAPER_VALUES[2], c4_s=PAPER_VALUES[6])
    assert prior.value(np.concatenate([flat, [0.2, 0.3]])) == 0.0
    top = np.concatenate([flat, [0.2, 0.45]])
    assert prior.value(top) == pytest.approx(3 * 1000 * 0.03e-3**2, rel=1e-12)
    assert prior.value(np.concatenate([flat, [0.25, 0.3]])) == pytest.approx(2.7e-6 / 4)
    values = np.concatenate([PAPER_VALUES, [0.23, 0.41]])
    both = EndPrior(names, 0.37, ends, 0.02)
    _, jac = both(values)
    for column in (18, 19):
        step = np.zeros(values.size)
        step[column] = 1e-7
        difference = (both(values + step)[0] - both(values - step)[0]) / 2e-7
        np.testing.assert_allclose(jac[:, column], difference, rtol=1e-6, atol=1e-12)


def test_a_doubling_at_cest_costs_the_stated_rms_miss():
    """The weight's definition in closed form: the spring's last height twice the one before
    with its node at Cest (p2_s = 1) costs 1000 rms^2 per test (Eq. 9 of a constant miss),
    here 0.3 mm over three tests = 2.7e-4; the damper's end flat so it adds nothing."""
    prior = EndPrior(NAMES, prior_weight(0.3, 3))
    values = _at(p2_s=1.0, k3_s=40000.0, k4_s=80000.0, c3_s=20000.0, c4_s=20000.0)
    assert prior.value(values) == pytest.approx(3 * 1000 * 0.3e-3**2, rel=1e-12)
    # Halfway down the last segment's length: share / (1 - p + share) of that.
    values[NAMES.index("p2_s")] = 1.0 - END_SHARE
    assert prior.value(values) == pytest.approx(2.7e-4 * 0.25, rel=1e-12)


def test_zero_for_flat_ends_and_unchanged_along_the_flat_directions():
    """k3_s = k4_s and c3_s = c4_s: zero at any node position; and at the paper's values the
    prior is the same after each curve's heights are multiplied by a (scalings divided by a,
    which leave every force unchanged)."""
    prior = EndPrior(NAMES, 1.0)
    for p in (0.2, 0.9, 1.0):
        flat = _at(k4_s=PAPER_VALUES[2], c4_s=PAPER_VALUES[6], p2_s=p, p4_s=p)
        assert prior.value(flat) == 0.0
    before = prior.value(PAPER_VALUES)
    assert before > 0
    for heights, scalings, _ in FLAT_DIRECTIONS:
        moved = PAPER_VALUES.copy()
        moved[[NAMES.index(n) for n in heights]] *= 1.7
        moved[[NAMES.index(n) for n in scalings]] /= 1.7
        assert prior.value(moved) == pytest.approx(before, rel=1e-12)


@pytest.fixture(scope="module")
def flat_end_truth():
    """Three noise-free crashes of an averaged-scheme truth whose curves end flat (k3_s = k4_s,
    c3_s = c4_s: the prior is zero there) and a start 5 % off it."""
    truth_theta = _at(k3_s=PAPER_VALUES[3], c3_s=PAPER_VALUES[7]) * np.array(
        [0.8] * 4 + [1.0] * 11 + [0.8, 1.0, 1.0]
    )
    return noise_free_problem(truth_theta, truth_theta, seed=2)


def test_a_flat_end_truth_is_recovered_with_the_prior(flat_end_truth):
    """The averaged stage's default (the prior at 1 mm, the flat directions held): from 5 % off,
    the last solve ends ``Solve_Succeeded`` at Etot < 1e-9, and the answer predicts a crash at
    a speed it was not identified at (29.9 km/h) as the truth does."""
    problem, truth, start = flat_end_truth
    options = default_options("averaged")
    assert options.end_prior_mm == 1.0 and options.hold_flat
    run = LocalSolver(problem, options).solve(start)
    assert run.start_objective > 1e-3
    assert run.converged
    assert run.objective < 1e-9 and run.prior < 1e-9
    answer = VehicleModel(run.values, integrator="averaged")
    expected = simulate(truth, 29.9, duration_s=0.2).displacement_m
    predicted = simulate(answer, 29.9, duration_s=0.2).displacement_m
    assert np.max(np.abs(predicted - expected)) < 1e-3 * np.max(np.abs(expected))
