"""The effect library: CasADi extensions of the model against the independent virtual-test
integrator, and models with an effect in model.json."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lpm.fit.effect_fit import spread_starts
from lpm.fit.objective import Measurement
from lpm.fit.residuals import Residuals
from lpm.model.effects import EFFECTS, effect_simulator
from lpm.model.equations import model_inputs, simulate
from lpm.model.vehicle import VehicleModel, load_model, paper_model
from lpm.synth import SecondMass, Unloading, VirtualTestSpec, simulate_truth
from tests.differences import central_difference

ENGINE = SecondMass(
    mass_fraction=0.2,
    mount_stiffness_npm=3e5,
    mount_damping_nspm=3e3,
    gap_m=0.18,
    contact_stiffness_npm=4e6,
)
CASES = {
    "unloading_hysteresis": ({"unloading_factor": 5.0}, {"unloading": Unloading(5.0)}),
    "second_mass": (
        {
            "engine_fraction": 0.2,
            "mount_stiffness_npm": 3e5,
            "mount_damping_nspm": 3e3,
            "gap_m": 0.18,
            "contact_stiffness_npm": 4e6,
        },
        {"second_mass": ENGINE},
    ),
}


@pytest.mark.parametrize("name", list(CASES))
def test_effect_models_match_the_virtual_test_integrator(name):
    parameters, hidden = CASES[name]
    model = replace(paper_model(), effect=name, effect_parameters=parameters, dt_s=2.5e-5)
    ours = simulate(model, 48.3, duration_s=0.25)
    truth = simulate_truth(VirtualTestSpec(paper_model(), 48.3, record_s=0.25, **hidden))
    theirs = np.interp(ours.time_s, truth["time_s"], truth["displacement_m"])
    assert np.max(np.abs(ours.displacement_m - theirs)) < 1e-3  # Euler vs RK4 at 25 us
    plain = simulate(replace(model, effect=None, effect_parameters={}), 48.3, duration_s=0.25)
    assert np.max(np.abs(plain.displacement_m - ours.displacement_m)) > 5e-3  # it matters


@pytest.mark.parametrize("name", list(CASES))
def test_smooth_effect_tends_to_the_exact_one(name):
    model = replace(paper_model(), effect=name, effect_parameters=CASES[name][0])
    exact = simulate(model, 32.4, duration_s=0.2).displacement_m
    errors = [
        np.max(
            np.abs(
                simulate(model, 32.4, duration_s=0.2, form="smooth", eps=eps).displacement_m - exact
            )
        )
        for eps in (1e-2, 1e-3, 1e-4)
    ]
    assert errors[2] < errors[1] < errors[0] and errors[2] < 5e-4


def test_unloading_separates_without_tension():
    model = replace(
        paper_model(), effect="unloading_hysteresis", effect_parameters={"unloading_factor": 8.0}
    )
    pulse = simulate(model, 48.3, duration_s=0.3)
    after = pulse.time_s > pulse.summary().time_of_max_crush_s + 0.05
    assert np.all(pulse.acceleration_mps2[after] == 0.0)  # free flight
    assert np.all(pulse.acceleration_mps2 <= 0.0)  # the wall never pulls


def test_model_with_an_effect_round_trips_through_model_json(tmp_path):
    parameters = CASES["second_mass"][0]
    model = VehicleModel(paper_model().theta, effect="second_mass", effect_parameters=parameters)
    model.save(tmp_path / "model.json")
    loaded = load_model(tmp_path / "model.json")
    assert loaded.effect == "second_mass" and loaded.effect_parameters == parameters
    assert np.array_equal(
        simulate(loaded, 40.0).displacement_m, simulate(model, 40.0).displacement_m
    )
    with pytest.raises(ValueError, match="missing"):
        VehicleModel(paper_model().theta, effect="second_mass", effect_parameters={})
    assert set(EFFECTS) >= {"unloading_hysteresis", "second_mass"}


@pytest.mark.parametrize("name", list(CASES))
def test_compiled_effect_residuals_and_jacobian(name):
    """Residuals of a model with an effect against its simulator, and their Jacobian in
    (theta, effect parameters) against central differences."""
    parameters = CASES[name][0]
    extra = np.array([parameters[p] for p in EFFECTS[name].parameter_names])
    model = paper_model()
    measured = 0.9 * simulate(model, 32.4, duration_s=0.15).displacement_m
    residuals = Residuals(model, [Measurement("t", 32.4, measured)], "smooth", name)
    r, jac = residuals(model.theta, 1e-3, extra)
    x, _, _ = effect_simulator(name, measured.size, "smooth")(
        model.theta, extra, *model_inputs(model, 32.4), 1e-3
    )
    expected = (np.asarray(x).ravel() - measured) * np.sqrt(1000 / measured.size)
    assert np.allclose(r, expected, rtol=0, atol=1e-12)
    point = np.concatenate([model.theta, extra])
    assert jac.shape == (measured.size, point.size)
    for k in range(point.size):
        difference = central_difference(
            lambda p: residuals.residuals(p[:18], 1e-3, p[18:]), point, k, 1e-6 * abs(point[k])
        )
        scale = max(np.max(np.abs(jac[:, k])), 1e-12)
        assert np.max(np.abs(difference - jac[:, k])) < 1e-4 * scale, k


def test_effect_starts_are_a_latin_hypercube_in_log_where_bounds_span_decades():
    lower, upper = np.array([0.0, 1e4, 0.03]), np.array([5e4, 5e6, 0.45])
    points = spread_starts(np.random.default_rng(3), 8, lower, upper)
    assert points.shape == (8, 3)
    assert np.all(points >= lower) and np.all(points <= upper)
    unit = np.column_stack(
        [
            points[:, 0] / 5e4,  # from 0: linear
            np.log(points[:, 1] / 1e4) / np.log(500),  # two decades and more: logarithmic
            (points[:, 2] - 0.03) / 0.42,  # a factor 15: linear
        ]
    )
    for column in unit.T:  # one point in each eighth of every axis
        assert sorted(np.floor(column * 8).astype(int)) == list(range(8))
