"""The averaged scheme: forward Euler with the spring and damper curves averaged over each
step's travel, against an independent quadrature, its continuously differentiable curves, and
an identification that recovers a known truth."""

from __future__ import annotations

import json
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import quad

from lpm.cli import main
from lpm.fit.identify import IdentificationProblem
from lpm.fit.local_stage import LocalSolver, default_options
from lpm.fit.objective import Measurement
from lpm.io.data import DEFAULT_IDENTIFICATION, default_tests
from lpm.model.dynamics import step_function, step_limit_s
from lpm.model.equations import averaged_forces, constants_function, crash_constants
from lpm.model.fastsim import simulate_many
from lpm.model.parameters import PAPER_CEST, PAPER_VALUES
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel, load_model
from tests.test_fastsim import _population


def _reference_averaged(theta, speed, mass=1591.0, dt=1.25e-3, n=200):
    """A loop with numpy.interp curves, each averaged over the step's travel by quadrature."""
    v0 = speed / 3.6
    cest = 0.04992 * np.exp(0.1288 * v0) + 0.09263
    s_k = np.interp(speed, [15.5, 32.4, 48.3], theta[15:18])
    s_c = np.interp(speed, [15.5, 32.4, 48.3], theta[12:15])
    nodes_k = [0, theta[8] * cest, theta[9] * cest, cest]
    nodes_c = [0, theta[10] * cest, theta[11] * cest, cest]

    def spring(u):
        return s_k * np.interp(abs(u), nodes_k, theta[0:4]) * u

    def damper(u):
        return s_c * np.interp(abs(u), nodes_c, theta[4:8])

    x, v, out = 0.0, v0, []
    for _ in range(n):
        out.append(x)
        x_next = x + dt * v
        low, high = sorted((x, x_next))
        kinks = [s * node for node in nodes_k + nodes_c for s in (1, -1) if low < s * node < high]
        length = high - low
        force = (
            quad(spring, low, high, points=kinks or None, epsabs=0, epsrel=1e-13)[0] / length
            + v * quad(damper, low, high, points=kinks or None, epsabs=0, epsrel=1e-13)[0] / length
        )
        x, v = x_next, v - dt * force / mass
    return np.array(out)


@pytest.mark.parametrize("speed", [15.5, 48.3])
def test_compiled_and_casadi_simulations_match_a_quadrature(speed):
    theta = _population(6, seed=5)[[0, 3, 4, 5]]  # the paper's values and random curves
    compiled = simulate_many(theta, speed, 200, integrator="averaged")
    vm = simulate_many(theta, speed, 200, integrator="averaged", backend="casadi")
    for row, vm_row, candidate in zip(compiled, vm, theta, strict=True):
        reference = _reference_averaged(candidate, speed)
        assert np.max(np.abs(row - reference)) < 1e-9
        assert np.max(np.abs(vm_row - reference)) < 1e-9
    model = VehicleModel(theta[0], integrator="averaged")
    pulse = simulate(model, speed, duration_s=199 * 1.25e-3)
    assert np.max(np.abs(pulse.displacement_m - compiled[0])) < 1e-12


def _node_derivative(integrator_average: bool):
    """d(spring force)/d(first spring node) at an interval [0.10, 0.12] m, as a function of
    the node, for the averaged force or the point value at the interval's end."""
    q = ca.SX.sym("q", 13)
    table = crash_constants(q, "exact")
    x0, x1 = 0.10, 0.12
    if integrator_average:
        force = averaged_forces(x0, x1, table)[0]
    else:
        force = averaged_forces(x1, x1, table)[0]  # shorter than tiny: the point value at x1
    function = ca.Function("d", [q], [ca.jacobian(force, q[8])])
    heights = [3.0e5, 6.0e5, 9.0e5, 1.2e6, 1e3, 2e3, 3e3, 4e3]

    def at(node):
        return float(function([*heights, node, 0.3, 0.2, 0.3, 0.5]))

    return at


def test_the_averaged_force_is_continuously_differentiable_in_a_node():
    averaged, point = _node_derivative(True), _node_derivative(False)
    for delta in (1e-4, 1e-6):
        # the node crossing the travel's end (0.12 m): the averaged derivative's jump shrinks
        # with delta, the point value's does not
        jump_avg = abs(averaged(0.12 + delta) - averaged(0.12 - delta))
        jump_point = abs(point(0.12 + delta) - point(0.12 - delta))
        scale = abs(averaged(0.11))
        assert jump_avg < 50 * delta / 0.02 * scale
        assert jump_point > 0.3 * abs(point(0.12 - delta))
    # the same at the travel's start
    assert abs(averaged(0.10 + 1e-6) - averaged(0.10 - 1e-6)) < 1e-2 * abs(averaged(0.11))


def test_the_scheme_is_first_order_towards_the_continuous_crash():
    reference = simulate(
        VehicleModel(PAPER_VALUES, dt_s=1e-5, integrator="rk4"), 48.3, duration_s=0.12
    )
    truth = reference.summary().max_crush_m
    errors = [
        abs(
            simulate(
                VehicleModel(PAPER_VALUES, dt_s=dt, integrator="averaged"), 48.3, duration_s=0.12
            )
            .summary()
            .max_crush_m
            - truth
        )
        for dt in (2.5e-3, 1.25e-3, 6.25e-4, 3.125e-4)
    ]
    ratios = [a / b for a, b in zip(errors, errors[1:], strict=False)]
    assert all(1.6 < r < 2.5 for r in ratios), ratios


def test_ipopt_converges_to_a_known_truth_from_a_distant_start():
    # the paper's values, moved away from the bounds they lie near (k4_s, h1_k)
    truth_theta = PAPER_VALUES * np.array([0.8, 0.8, 0.8, 0.8] + [1.0] * 11 + [0.8, 1.0, 1.0])
    truth = VehicleModel(truth_theta, integrator="averaged")
    measurements = [
        Measurement(f"t{s}", s, simulate(truth, s, duration_s=0.2).displacement_m)
        for s in (15.5, 32.4, 48.3)
    ]
    template = VehicleModel(PAPER_VALUES, integrator="averaged")
    problem = IdentificationProblem(template, measurements)
    start = PAPER_VALUES * np.random.default_rng(1).uniform(0.95, 1.05, 18)
    start[0:4] = np.sort(start[0:4])
    # The default stage without its end prior, which is not zero at this truth (the damper's
    # last height rises 74 % from 0.93 Cest) and so moves the minimum off it by design.
    options = replace(default_options("averaged"), end_prior_mm=None)
    run = LocalSolver(problem, options).solve(start)
    assert run.statuses[-1] == "Solve_Succeeded"
    assert run.start_objective > 1e-3
    assert run.objective < 1e-10


def test_the_step_limit_is_where_the_linearised_step_turns_unstable():
    """Constant curves (a linear, overdamped model): the spectral radius of the step's Jacobian
    (CasADi, of the scheme itself) crosses 1 at the averaged scheme's step limit."""
    mass_kg, spring, damper = 1500.0, 2e5, 6e4
    theta = np.concatenate([[spring] * 4, [damper] * 4, PAPER_VALUES[8:12], [1.0] * 6])
    limit = step_limit_s(
        theta, 40.0, PAPER_CEST.as_array(), (15.5, 32.4, 48.3), mass_kg, "averaged"
    )
    state = ca.SX.sym("state", 2)
    constants = constants_function("exact")(theta, 40.0, PAPER_CEST.as_array(), [15.5, 32.4, 48.3])
    dt = ca.SX.sym("dt")
    nxt = step_function((), "exact", "averaged")(state, constants, mass_kg, dt, 0.0, ca.DM(0, 1))[0]
    jacobian = ca.Function("j", [state, dt], [ca.jacobian(nxt, state)])

    def radius(step_s):
        return max(abs(np.linalg.eigvals(np.asarray(jacobian([0.2, 5.0], step_s)))))

    assert radius(0.99 * limit) <= 1.0 < radius(1.01 * limit)


def test_the_scheme_is_recorded_and_a_preset_start_takes_the_default(tmp_path, capsys):
    """result.json, report.md and the summary name the scheme; ``--start paper`` (a preset in
    the paper's Euler) identifies with the default scheme unless --integrator says otherwise."""
    tests = [str(p) for p in default_tests(DEFAULT_IDENTIFICATION)]
    common = ["identify", *tests, "--stage", "local", "--start", "paper"]
    assert main([*common, "--out", str(tmp_path / "a")]) == 0
    assert "averaged scheme" in capsys.readouterr().out
    document = json.loads((tmp_path / "a" / "result.json").read_text())
    assert document["integrator"] == "averaged"
    assert load_model(tmp_path / "a" / "model.json").integrator == "averaged"
    assert "(averaged scheme)" in (tmp_path / "a" / "report.md").read_text()
    assert main([*common, "--integrator", "euler", "--out", str(tmp_path / "b")]) == 0
    assert json.loads((tmp_path / "b" / "result.json").read_text())["integrator"] == "euler"
