"""The paper's model in CasADi: the published figures, the smooth form, the objective."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lpm.fit.objective import Measurement, displacement_error
from lpm.fit.problem import IdentificationProblem
from lpm.fit.residuals import Residuals
from lpm.model.parameters import PAPER_VALUES
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel, paper_model

# GUIDE section 1: independent implementation, exact model, forward Euler at 1.25 ms.
PAPER_FIGURES = [(15.5, 0.178, 7.6), (29.9, 0.234, 23.7), (32.4, 0.242, 27.1), (48.3, 0.377, 37.4)]


@pytest.mark.parametrize(("speed", "crush", "peak"), PAPER_FIGURES)
def test_paper_preset_reproduces_the_published_figures(speed, crush, peak):
    pulse = simulate(paper_model(), speed)
    summary = pulse.summary()
    assert summary.max_crush_m == pytest.approx(crush, abs=1e-3)
    assert summary.peak_deceleration_g == pytest.approx(peak, abs=0.1)
    assert 0.21 <= pulse.time_s[-1] <= 0.24
    assert pulse.displacement_m[-1] <= 0 < pulse.displacement_m[-2]


def _reference_euler(theta, speed, mass=1591.0, dt=1.25e-3, n=200):
    """Straightforward loop with numpy.interp through the paper's nodes."""
    v0 = speed / 3.6
    cest = 0.04992 * np.exp(0.1288 * v0) + 0.09263
    s_k = np.interp(speed, [15.5, 32.4, 48.3], theta[15:18])
    s_c = np.interp(speed, [15.5, 32.4, 48.3], theta[12:15])
    x, v, out = 0.0, v0, []
    for _ in range(n):
        out.append(x)
        u = abs(x)
        k = np.interp(u, [0, theta[8] * cest, theta[9] * cest, cest], theta[0:4])
        c = np.interp(u, [0, theta[10] * cest, theta[11] * cest, cest], theta[4:8])
        a = -(s_c * c * v + s_k * k * x) / mass
        x, v = x + dt * v, v + dt * a
    return np.array(out)


def test_exact_model_matches_an_independent_loop():
    pulse = simulate(paper_model(), 40.0, duration_s=199 * 1.25e-3)
    assert np.allclose(pulse.displacement_m, _reference_euler(PAPER_VALUES, 40.0), atol=1e-12)


def test_smooth_form_converges_to_the_exact_one():
    exact = simulate(paper_model(), 32.4, duration_s=0.2).displacement_m
    errors = [
        np.max(
            np.abs(
                simulate(paper_model(), 32.4, duration_s=0.2, form="smooth", eps=eps).displacement_m
                - exact
            )
        )
        for eps in (1e-2, 1e-3, 1e-4, 1e-5)
    ]
    assert all(later < earlier / 3 for earlier, later in zip(errors, errors[1:], strict=False))
    assert errors[-1] < 1e-5


def test_rk4_and_small_steps_approach_the_continuous_crash():
    fine = VehicleModel(PAPER_VALUES, dt_s=1e-5, integrator="rk4")
    truth = simulate(fine, 48.3, duration_s=0.1).summary().max_crush_m
    euler = simulate(paper_model(), 48.3, duration_s=0.1).summary().max_crush_m
    rk4 = simulate(VehicleModel(PAPER_VALUES, integrator="rk4"), 48.3, duration_s=0.1)
    assert abs(rk4.summary().max_crush_m - truth) < abs(euler - truth)


def test_objective_is_eq_8_9_for_both_forms():
    model = paper_model()
    measured = [
        Measurement(f"t{s}", s, simulate(model, s, duration_s=0.15).displacement_m + 0.01 * i)
        for i, s in enumerate((15.5, 32.4, 48.3))
    ]
    problem = IdentificationProblem(model, measured)
    per_test = problem.per_test_errors(PAPER_VALUES)[0]
    # Offsets of 0, 1 and 2 cm: E = offset^2 * 1000.
    assert per_test == pytest.approx([0.0, 0.1, 0.4], abs=1e-12)
    assert problem.total_error(PAPER_VALUES)[0] == pytest.approx(0.5)
    r = Residuals(model, measured, "smooth").residuals(PAPER_VALUES, 1e-5)
    assert r @ r == pytest.approx(0.5, rel=1e-2)
    assert displacement_error(np.ones(4), np.zeros(4)) == pytest.approx(1000.0)


@pytest.mark.parametrize(
    "changed",
    [
        {"mass_kg": 1800.0},
        {"dt_s": 1e-3},
        {"scaling_speeds_kmh": (15.5, 30.0, 48.3)},
        {"integrator": "euler"},
    ],
)
def test_compiled_residuals_of_another_model_are_its_own(tmp_path, monkeypatch, changed):
    """The compiled residuals are found by their recipe: a model differing in one constant
    gets residuals of its own, equal to its simulation's, not the library of the first."""
    monkeypatch.setenv("LPM_CACHE_DIR", str(tmp_path))
    first = paper_model()
    other = replace(first, **changed)
    for model in (first, other):
        measured = [Measurement("t", 32.4, np.zeros(100))]
        r = Residuals(model, measured, "exact").residuals(PAPER_VALUES, 0.0)
        direct = simulate(model, 32.4, duration_s=0.2).displacement_m[:100]
        # r = x sqrt(1000 / L) against zero data (the crash runs past 100 steps).
        assert r == pytest.approx(direct * np.sqrt(1000 / 100), rel=1e-12, abs=1e-15)


def test_an_undamped_spring_is_cropped_at_its_first_return():
    """A constant spring and no damper (forward Euler, 0.1 ms): the crash is the first half
    swing, max crush v0 / omega and return at pi / omega (to the scheme's error), not a later,
    larger swing of forward Euler's growing oscillation."""
    model = paper_model()
    theta = model.theta.copy()
    theta[0:4], theta[4:8], theta[12:18] = 2e6, 0.0, 1.0
    undamped = replace(model, theta=theta, integrator="euler", dt_s=1e-4)
    omega, v0 = np.sqrt(2e6 / model.mass_kg), 12.0 / 3.6
    pulse = simulate(undamped, 12.0)
    assert pulse.summary().max_crush_m == pytest.approx(v0 / omega, rel=5e-3)
    assert pulse.time_s[-1] == pytest.approx(np.pi / omega, rel=5e-3)
