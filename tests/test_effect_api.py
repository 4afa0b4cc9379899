"""An effect defined here, outside the package, runs through every consumer: the simulation
(against a closed form), the local stage (recovering a known truth) and the sensitivity
analysis (against central differences of lpm.simulate)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import expm

from lpm import Effect, EffectParameter, Motion, MotionPoint, simulate
from lpm.analysis.sensitivity import OUTPUT_NAMES, analyse
from lpm.fit.local_stage import LocalSolver
from lpm.fit.objective import Measurement
from lpm.fit.problem import IdentificationProblem
from lpm.model.vehicle import VehicleModel, paper_model
from tests.differences import central_difference


class MaxwellElement(Effect):
    """A spring in series with a damper between the car and the barrier: its force f follows
    f' = k x' - f / tau and pushes the car back."""

    name = "maxwell_test"
    description = "a Maxwell element (spring and damper in series)"
    parameters = (
        EffectParameter("maxwell_stiffness_npm", "N/m", 0.0, 1e6, 1e5, 0.0, "series spring"),
        EffectParameter("maxwell_time_s", "s", 1e-3, 0.1, 0.01, None, "relaxation time"),
    )
    states = ("maxwell_force_n",)

    def motion(self, point: MotionPoint) -> Motion:
        force = point.states["maxwell_force_n"]
        k, tau = point.parameters["maxwell_stiffness_npm"], point.parameters["maxwell_time_s"]
        return Motion(body_force_n=-force, rates={"maxwell_force_n": k * point.v - force / tau})


TRUTH = {"maxwell_stiffness_npm": 2e5, "maxwell_time_s": 0.02}


def _model(values=TRUTH, **settings) -> VehicleModel:
    return replace(paper_model().with_effects((MaxwellElement(),), values), **settings)


@pytest.mark.parametrize(
    ("integrator", "dt_s", "tolerance_m"), [("rk4", 1e-3, 1e-9), ("euler", 1e-5, 2e-5)]
)
def test_a_user_effect_simulates_its_closed_form(integrator, dt_s, tolerance_m):
    """Without the paper's spring and damper the car on a Maxwell element is linear:
    y(t) = expm(A t) y(0) for y = (x, v, f)."""
    model = replace(_model(), theta=np.zeros(18), integrator=integrator, dt_s=dt_s)
    pulse = simulate(model, 30.0, duration_s=0.1)
    k, tau, m = TRUTH["maxwell_stiffness_npm"], TRUTH["maxwell_time_s"], model.mass_kg
    a = np.array([[0, 1, 0], [0, 0, -1 / m], [0, k, -1 / tau]])
    y0 = np.array([0.0, 30.0 / 3.6, 0.0])
    closed = np.array([(expm(a * t) @ y0)[0] for t in pulse.time_s])
    assert np.max(np.abs(pulse.displacement_m - closed)) < tolerance_m
    assert np.max(np.abs(closed)) > 0.1  # the car moved: the check is not vacuous


def test_the_local_stage_recovers_a_user_effect():
    truth = _model()
    measured = simulate(truth, 32.4, duration_s=0.15).displacement_m
    start = _model(MaxwellElement().defaults())
    info = tuple(replace(i, free=False, why="known") for i in start.parameter_info[:18])
    template = replace(start, parameter_info=info + start.parameter_info[18:])
    problem = IdentificationProblem(template, [Measurement("t", 32.4, measured)])
    run = LocalSolver(problem).solve(template.values)
    assert run.usable and run.objective < 1e-3 * run.start_objective
    found = dict(zip(template.parameter_names[18:], run.values[18:], strict=True))
    for name, value in TRUTH.items():
        assert found[name] == pytest.approx(value, rel=2e-2), name


def test_sensitivity_of_a_user_effect_matches_finite_differences_of_simulate():
    model = _model()
    result = analyse(model, speeds_kmh=[32.4])
    analysis = result.speeds[0]
    summary = simulate(model, 32.4).summary()
    for name in OUTPUT_NAMES:
        assert analysis.outputs[name] == getattr(summary, name)
    point = model.values

    def outputs(values):
        found = simulate(model.with_values(values), 32.4).summary()
        return np.array([getattr(found, name) for name in OUTPUT_NAMES])

    names = model.parameter_names
    for parameter in ("k2_s", "maxwell_stiffness_npm", "maxwell_time_s"):
        j = names.index(parameter)
        fd = central_difference(outputs, point, j, 1e-4 * abs(point[j]))
        for k, output in enumerate(OUTPUT_NAMES):
            exact = analysis.gradients[output][j]
            assert exact == pytest.approx(
                fd[k], rel=3e-2, abs=1e-6 * abs(getattr(summary, output))
            ), (parameter, output)
