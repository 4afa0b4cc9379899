"""The Ipopt stage's flat directions: each curve's heights times a and its speed scalings
divided by a leave every force unchanged. Held (``hold_flat``), the centring must keep Etot and
the identifiable products, and the solves must recover a known truth and converge."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lpm.fit.identify import IdentificationProblem, identify
from lpm.fit.local_stage import (
    FLAT_DIRECTIONS,
    LocalSolver,
    _StructuredSecant,
    default_options,
    run_local,
)
from lpm.fit.objective import Measurement
from lpm.io.data import DEFAULT_IDENTIFICATION, DEFAULT_VERIFICATION, default_tests
from lpm.model.parameters import PAPER_VALUES
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel
from tests.virtual import noise_free_problem

# The flat directions held on their own (the default's end prior off: it is not zero at these
# truths, so it would move the minimum off them).
HOLD = replace(
    default_options("averaged"),
    hold_flat=True,
    hessian="structured-secant",
    damping=1e-4,
    end_prior_mm=None,
)


def _products(names: list[str], values: np.ndarray) -> np.ndarray:
    """Every height times every scaling of its curve: what the forces depend on."""
    found = []
    for heights, scalings, _ in FLAT_DIRECTIONS:
        for h in heights:
            found += [values[names.index(h)] * values[names.index(s)] for s in scalings]
    return np.array(found)


@pytest.fixture(scope="module")
def known_truth():
    """Three virtual crashes of a known averaged-scheme truth (no noise) and a start 5 % off."""
    truth_theta = PAPER_VALUES * np.array([0.8, 0.8, 0.8, 0.8] + [1.0] * 11 + [0.8, 1.0, 1.0])
    problem, _, start = noise_free_problem(truth_theta, PAPER_VALUES, seed=1)
    return problem, truth_theta, start


def test_centring_keeps_etot_and_the_products(known_truth):
    """Random points: the centred point has the same Etot and the same height-scaling
    products, and its largest height and largest scaling are equally far (as shares of their
    upper bounds, the lower bounds being 0) from their bounds: the geometric centre."""
    problem, _, _ = known_truth
    solver = LocalSolver(problem, HOLD)
    names = problem.names
    rng = np.random.default_rng(7)
    for _ in range(5):
        z = rng.uniform(0.05, 0.95, problem.free.sum())
        before, after = solver.evaluator.full(z), solver.evaluator.full(solver.centred(z))
        etot_before = float(problem.total_error(before)[0])
        assert float(problem.total_error(after)[0]) == pytest.approx(etot_before, rel=1e-10)
        np.testing.assert_allclose(_products(names, after), _products(names, before), rtol=1e-12)
        for heights, scalings, _ in FLAT_DIRECTIONS:
            share = [
                max(after[names.index(n)] / problem.upper[names.index(n)] for n in group)
                for group in (heights, scalings)
            ]
            assert share[0] == pytest.approx(share[1], rel=1e-12)


def test_held_flat_directions_recover_a_known_truth(known_truth):
    """From 5 % off, every solve ends ``Solve_Succeeded`` at Etot < 1e-10, and the answer
    predicts a crash at a speed it was not identified at (29.9 km/h) as the truth does: the
    parameters themselves are not all identifiable, the crashes are."""
    problem, truth_theta, start = known_truth
    run = LocalSolver(problem, HOLD).solve(start)
    assert run.start_objective > 1e-3
    assert run.converged and all(status == "Solve_Succeeded" for status in run.statuses)
    assert run.objective < 1e-10
    truth = VehicleModel(truth_theta, integrator="averaged")
    answer = VehicleModel(run.values, integrator="averaged")
    expected = simulate(truth, 29.9, duration_s=0.2).displacement_m
    predicted = simulate(answer, 29.9, duration_s=0.2).displacement_m
    assert np.max(np.abs(predicted - expected)) < 1e-4 * np.max(np.abs(expected))


def test_held_flat_directions_converge_on_the_embedded_series():
    """The embedded series (seed 0, both stages): at least 90 % of the solves meet Ipopt's
    strict tolerance, and a restart of the stage from the answer gains at most 0.1 %."""
    tests = [str(p) for p in default_tests(DEFAULT_IDENTIFICATION)]
    verify = [str(p) for p in default_tests(DEFAULT_VERIFICATION)]
    result = identify(tests, verify, seed=0, local_options=HOLD)
    runs = result.local_result.runs
    assert sum(run.converged for run in runs) >= 0.9 * len(runs)
    etot = float(result.per_test_errors().sum())
    again = identify(tests, stage="local", start_model=result.model, local_options=HOLD)
    assert float(again.per_test_errors().sum()) >= etot * (1 - 1e-3)


def test_the_structured_secant_meets_the_secant_condition():
    """Quadratic residuals r_i = a_i + b_i z + z C_i z / 2: after a step s from z0 to z1 with
    y^T s > 0 (y = J1^T r1 - J0^T r0, from the residuals themselves), the estimate of the
    second-order term S reproduces y# = (J1 - J0)^T r1, the change of the gradient the
    Gauss-Newton part misses, and stays symmetric; a step with y^T s <= 0 leaves S as it was."""
    rng = np.random.default_rng(3)
    n, m = 4, 9
    a, b = rng.normal(size=m), rng.normal(size=(m, n))
    c = rng.normal(size=(m, n, n))
    c = c + c.transpose(0, 2, 1)

    def residuals(z):
        return a + b @ z + 0.5 * np.einsum("j,ijk,k->i", z, c, z), b + np.einsum("ijk,k->ij", c, z)

    secant = _StructuredSecant(n)
    z0 = rng.normal(size=n)
    secant.update(z0, *residuals(z0))
    for _ in range(10):
        z1 = z0 + 0.1 * rng.normal(size=n)
        (r0, j0), (r1, j1) = residuals(z0), residuals(z1)
        y, y_sharp = j1.T @ r1 - j0.T @ r0, (j1 - j0).T @ r1
        assert y @ (z1 - z0) > 0
        s = secant.update(z1, r1, j1)
        np.testing.assert_allclose(s @ (z1 - z0), y_sharp, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(s, s.T, atol=1e-12)
        z0 = z1
    # r = 1 - z^2 / 2: half of (r^2)'' is -1 at z = 0, so y^T s < 0 for a short step
    secant = _StructuredSecant(1)
    for z in (0.0, 0.1):
        point = np.array([z])
        s = secant.update(point, 1 - point**2 / 2, -point.reshape(1, 1))
    np.testing.assert_array_equal(s, np.zeros((1, 1)))


def test_the_starts_stop_once_two_agree():
    """Noisy virtual crashes (so the minimum is not 0): two starts in the truth's basin end at
    the same minimum, so with ``agree_rtol`` the third start is not run (two runs and the
    restart from the best), and the answer is the one every start gives without it."""
    truth = VehicleModel(PAPER_VALUES * 0.9, integrator="averaged")
    rng = np.random.default_rng(5)
    measurements = []
    for speed in (15.5, 32.4, 48.3):
        x = simulate(truth, speed, duration_s=0.2).displacement_m
        measurements.append(Measurement(f"n{speed}", speed, x + rng.normal(0, 2e-3, x.size)))
    problem = IdentificationProblem(VehicleModel(PAPER_VALUES, integrator="averaged"), measurements)
    starts = [truth.values * rng.uniform(0.97, 1.03, 18) for _ in range(3)]
    for start in starts:
        start[0:4] = np.sort(start[0:4])
    # Every parameter free, no prior: with the flat directions held these starts end in two
    # basins (Etot 0.010696 and 0.010669, p2_s 0.57 and 0.49), so they would not all agree.
    options = replace(default_options("averaged"), hold_flat=False, end_prior_mm=None)
    every = run_local(problem, starts, options)
    agreed = run_local(problem, starts, replace(options, agree_rtol=1e-6))
    objectives = [run.objective for run in every.runs]
    assert max(objectives) - min(objectives) <= 1e-6 * min(objectives)
    assert len(every.runs) == 4 and len(agreed.runs) == 3
    assert agreed.best.objective == pytest.approx(every.best.objective, rel=1e-6)
