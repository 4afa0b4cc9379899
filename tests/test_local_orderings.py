"""The Ipopt stage's orderings as bounds (``LocalOptions.orderings="bounds"``): the change of
variables must describe exactly the feasible set of the constraints ``a <= b`` and the box, and
the solves must recover a known truth, also one where an ordering is active."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lpm.fit.identify import IdentificationProblem
from lpm.fit.local_stage import DecisionVariables, LocalSolver, default_options
from lpm.fit.objective import Measurement
from lpm.model.parameters import PAPER_VALUES
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel

DEFAULT = default_options("averaged")
# The orderings as bounds, Ipopt's barrier started at mu 1e-3: at its default 0.1, from 5 % off
# the noise-free truth below, every solve ended Solve_Succeeded at a wrong point (k1_s at 0,
# k3_s = k4_s, Etot 7.8e-4), where the orderings as rows recover the truth.
BOUNDS = replace(DEFAULT, orderings="bounds", ipopt={**DEFAULT.ipopt, "mu_init": 1e-3})


def _problem(template: VehicleModel, truth: VehicleModel | None = None) -> IdentificationProblem:
    """Three noise-free virtual crashes of ``truth`` (default the template)."""
    truth = truth or template
    measurements = [
        Measurement(f"t{s}", s, simulate(truth, s, duration_s=0.2).displacement_m)
        for s in (15.5, 32.4, 48.3)
    ]
    return IdentificationProblem(template, measurements)


def _uneven(template: VehicleModel) -> VehicleModel:
    """The template with uneven bounds along the spring chain and p3_s fixed: k2_s's lower
    bound above k1_s's, k3_s's upper bound below k4_s's (both rows the chain does not imply)."""
    info = list(template.parameter_info)
    names = template.parameter_names
    changes = {"k2_s": {"lower": 2e4}, "k3_s": {"upper": 9e4}, "k4_s": {"upper": 1.2e5}}
    for name, change in changes.items():
        info[names.index(name)] = replace(info[names.index(name)], **change)
    info[names.index("p3_s")] = replace(info[names.index("p3_s")], free=False)
    return replace(template, parameter_info=tuple(info))


@pytest.mark.parametrize("uneven", [False, True])
def test_the_variables_describe_the_feasible_set_of_the_constraints(uneven):
    """Random points of the box: inside y's bounds and rows exactly where every constraint
    ``a <= b`` holds (the problem's own violations, an independent definition), and the map
    from y back to the values is the identity."""
    template = VehicleModel(PAPER_VALUES, integrator="averaged")
    template = _uneven(template) if uneven else template
    problem = _problem(template)
    variables = DecisionVariables.of(problem, "bounds")
    rng = np.random.default_rng(3)
    values = rng.uniform(problem.lower, problem.upper, (4000, problem.lower.size))
    # Half the points ordered, so that both sides of the test are well represented; those the
    # sorting took out of the box are dropped.
    for chain in (slice(0, 4), slice(8, 10), slice(10, 12)):
        values[::2, chain] = np.sort(values[::2, chain], axis=1)
    values[:, ~problem.free] = template.values[~problem.free]
    values = values[np.all((values >= problem.lower) & (values <= problem.upper), axis=1)]
    expected = problem.violations(values, problem.physics).max(axis=1) <= 0
    assert len(values) > 3000 and 0.2 < expected.mean() < 0.8
    for point, feasible in zip(values[:, problem.free], expected, strict=True):
        y = np.linalg.solve(variables.matrix, point - variables.offset)
        found = (
            np.all(y >= variables.lower - 1e-12)
            and np.all(y <= variables.upper + 1e-12)
            and np.all(variables.rows @ y + variables.constants <= 1e-12)
        )
        assert found == feasible
        assert np.allclose(variables.values(y), point, rtol=1e-13, atol=1e-9)
    # Table 1's box: one row per chain (k4_s <= 1e5, p2_s <= 1, p4_s <= 1); uneven: also
    # k2_s >= 2e4 and k3_s <= 9e4, and p4_s <= 1 only (p3_s is fixed: p3_s <= p4_s a row).
    assert variables.rows.shape[0] == (5 if uneven else 3)


@pytest.mark.parametrize("active", [False, True])
def test_the_solves_recover_a_known_truth(active):
    """From 5 % off a noise-free truth (start Etot about 1.5e-2), the averaged stage with the
    orderings as bounds (and the barrier started at mu 1e-3) ends ``Solve_Succeeded`` at the
    truth's floor (Etot below 1e-8), every constraint holding; with ``active`` the truth has
    k2_s = k3_s, so the ordering holds the answer."""
    theta = PAPER_VALUES * np.array([0.8, 0.8, 0.8, 0.8] + [1.0] * 11 + [0.8, 1.0, 1.0])
    if active:
        theta[1] = theta[2] = 0.5 * (theta[1] + theta[2])
    truth = VehicleModel(theta, integrator="averaged")
    problem = _problem(VehicleModel(PAPER_VALUES, integrator="averaged"), truth)
    start = theta * np.random.default_rng(1).uniform(0.95, 1.05, 18)
    start[0:4] = np.sort(start[0:4])
    run = LocalSolver(problem, BOUNDS).solve(start)
    assert run.start_objective > 1e-3
    assert run.converged and run.objective < 1e-8
    assert np.all(problem.violations(run.values, problem.physics) <= 1e-9 * 1e5)
