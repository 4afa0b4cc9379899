"""The effect library: CasADi extensions of the model against the independent virtual-test
integrator, and models with an effect in model.json."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from lpm.fit.effect_fit import best_per_stratum, spread_starts
from lpm.fit.objective import Measurement
from lpm.fit.residuals import Residuals
from lpm.model.dynamics import simulator
from lpm.model.effects import EFFECTS
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel, load_model, paper_model
from lpm.synth import (
    Maxwell,
    Occupant,
    RateSensitivity,
    SecondMass,
    Unloading,
    VirtualTestSpec,
    simulate_truth,
)
from tests.differences import central_difference

ENGINE = SecondMass(
    mass_fraction=0.2,
    mount_stiffness_npm=3e5,
    mount_damping_nspm=3e3,
    gap_m=0.18,
    contact_stiffness_npm=4e6,
)
ENGINE_KG = 0.2 * paper_model().mass_kg
# Belted occupants with an undamped belt: the synthesiser's Kelvin belt and the model's
# Hunt-Crossley restraint are then the same spring.
OCCUPANT = Occupant(mass_fraction=0.1, stiffness_npm=2.5e5, damping_nspm=0.0, slack_m=0.04)
OCCUPANT_KG = 0.1 * paper_model().mass_kg
CASES = {
    "unloading_hysteresis": (
        {"unloading_share": 1.0, "unloading_factor": 5.0},
        {"unloading": Unloading(5.0)},
    ),
    "second_mass": (
        {
            "engine_fraction": 0.2,
            "mount_frequency_hz": np.sqrt(3e5 / ENGINE_KG) / (2 * np.pi),
            "mount_damping_ratio": 3e3 / (2 * np.sqrt(3e5 * ENGINE_KG)),
            "gap_m": 0.18,
            "contact_frequency_hz": np.sqrt(4e6 / ENGINE_KG) / (2 * np.pi),
        },
        {"second_mass": ENGINE},
    ),
    "rate_sensitive_crush": (
        {"rate_gain": 0.4, "rate_exponent_q": 5.0},
        {"rate_sensitivity": RateSensitivity(0.4, 5.0)},
    ),
    "maxwell_element": (
        {"maxwell_stiffness_npm": 4e5, "maxwell_time_s": 0.03},
        {"maxwell": Maxwell(4e5, 0.03)},
    ),
    "restrained_occupant": (
        {
            "occupant_fraction": 0.1,
            "belt_slack_m": 0.04,
            "restraint_frequency_hz": np.sqrt(2.5e5 / OCCUPANT_KG) / (2 * np.pi),
            "restraint_damping_spm": 0.0,
        },
        {"occupant": OCCUPANT},
    ),
}


@pytest.mark.parametrize("name", list(CASES))
def _with(name: str, **settings) -> VehicleModel:
    model = paper_model().with_effects((EFFECTS[name],), CASES[name][0])
    return replace(model, **settings)


@pytest.mark.parametrize("integrator", ["euler", "rk4", "averaged"])
@pytest.mark.parametrize("name", list(CASES))
def test_effect_models_match_the_virtual_test_integrator(name, integrator):
    hidden = CASES[name][1]
    model = _with(name, dt_s=2.5e-5, integrator=integrator)
    ours = simulate(model, 48.3, duration_s=0.25)
    truth = simulate_truth(VirtualTestSpec(paper_model(), 48.3, record_s=0.25, **hidden))
    theirs = np.interp(ours.time_s, truth["time_s"], truth["displacement_m"])
    assert np.max(np.abs(ours.displacement_m - theirs)) < 1e-3  # at 25 us against RK4 at 1 us
    plain = simulate(model.with_effects(()), 48.3, duration_s=0.25)
    assert np.max(np.abs(plain.displacement_m - ours.displacement_m)) > 5e-3  # it matters


@pytest.mark.parametrize("name", list(CASES))
def test_rk4_with_an_effect_is_rk4_and_nearer_a_fine_step_reference(name):
    reference = simulate(_with(name, dt_s=1e-5, integrator="rk4"), 48.3, duration_s=0.15)
    coarse = {
        scheme: simulate(_with(name, integrator=scheme), 48.3, duration_s=0.15)
        for scheme in ("euler", "rk4")
    }
    fine = reference.displacement_m[::125]
    errors = {s: np.max(np.abs(p.displacement_m - fine)) for s, p in coarse.items()}
    # Measured: Euler misses by 5-10 mm at the model step, RK4 by well under a millimetre.
    assert errors["rk4"] < 0.2 * errors["euler"], errors


@pytest.mark.parametrize("name", list(CASES))
def test_averaged_scheme_with_an_effect_converges_at_first_order(name):
    """Against RK4 at 10 us, the averaged scheme's largest displacement error halves with the
    step (first order) and is a few millimetres at the model step."""
    reference = simulate(_with(name, dt_s=1e-5, integrator="rk4"), 48.3, duration_s=0.15)
    errors = []
    for factor in (1, 2, 4):
        dt = 1.25e-3 / factor
        ours = simulate(_with(name, dt_s=dt, integrator="averaged"), 48.3, duration_s=0.15)
        fine = np.interp(ours.time_s, reference.time_s, reference.displacement_m)
        errors.append(np.max(np.abs(ours.displacement_m - fine)))
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert all(1.6 < ratio < 2.6 for ratio in ratios), (errors, ratios)
    assert errors[0] < 0.02, errors


@pytest.mark.parametrize("name", list(CASES))
def test_smooth_effect_tends_to_the_exact_one(name):
    model = _with(name)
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
    model = paper_model().with_effects(
        (EFFECTS["unloading_hysteresis"],), {"unloading_share": 1.0, "unloading_factor": 8.0}
    )
    pulse = simulate(model, 48.3, duration_s=0.3)
    after = pulse.time_s > pulse.summary().time_of_max_crush_s + 0.05
    assert np.all(pulse.acceleration_mps2[after] == 0.0)  # free flight
    assert np.all(pulse.acceleration_mps2 <= 0.0)  # the wall never pulls


def test_model_with_effects_round_trips_through_model_json(tmp_path):
    both = (EFFECTS["unloading_hysteresis"], EFFECTS["second_mass"])
    values = {**CASES["unloading_hysteresis"][0], **CASES["second_mass"][0]}
    assert list(CASES)[:2] == ["unloading_hysteresis", "second_mass"]
    model = paper_model().with_effects(both, values)
    model.save(tmp_path / "model.json")
    document = json.loads((tmp_path / "model.json").read_text())
    assert document["effects"] == ["unloading_hysteresis", "second_mass"]
    assert document["parameter_info"]["gap_m"]["upper"] == 3.0
    both_names = [effect.name for effect in both]
    loaded = load_model(tmp_path / "model.json")
    assert loaded.effects == both and loaded.effect_parameters == values
    assert np.array_equal(
        simulate(loaded, 40.0).displacement_m, simulate(model, 40.0).displacement_m
    )
    # Both effects act: the model differs from each with one of them alone.
    for name in both_names:
        alone = simulate(_with(name), 40.0, duration_s=0.2).displacement_m
        assert np.max(np.abs(alone - simulate(model, 40.0, duration_s=0.2).displacement_m)) > 1e-3
    with pytest.raises(ValueError, match="missing"):
        VehicleModel(paper_model().theta, effects=(EFFECTS["second_mass"],))


def test_a_model_json_of_the_one_effect_format_still_loads(tmp_path):
    document = paper_model().to_dict()
    for key in ("effects", "parameter_info"):
        del document[key]
    document["effect"] = "unloading_hysteresis"
    document["effect_parameters"] = {"unloading_factor": 4.0}
    (tmp_path / "old.json").write_text(json.dumps(document))
    loaded = load_model(tmp_path / "old.json")
    assert loaded.effect_names == ["unloading_hysteresis"]
    # The one-effect format meant the plastic unloading alone: share 1.
    assert loaded.effect_parameters == {"unloading_share": 1.0, "unloading_factor": 4.0}


@pytest.mark.parametrize("integrator", ["euler", "averaged"])
@pytest.mark.parametrize("name", list(CASES))
def test_compiled_effect_residuals_and_jacobian(name, integrator):
    """Residuals of a model with an effect against its simulator, and their Jacobian in every
    parameter (the 18, then the effect's) against central differences."""
    model = _with(name, integrator=integrator)
    measured = 0.9 * simulate(paper_model(), 32.4, duration_s=0.15).displacement_m
    residuals = Residuals(model, [Measurement("t", 32.4, measured)], "smooth")
    r, jac = residuals(model.values, 1e-3)
    x, _, _ = simulator(measured.size, model.effects, "smooth", integrator)(
        model.theta, model.effect_vector, *model.crash_inputs(32.4), 1e-3
    )
    expected = (np.asarray(x).ravel() - measured) * np.sqrt(1000 / measured.size)
    assert np.allclose(r, expected, rtol=0, atol=1e-12)
    point = model.values
    assert jac.shape == (measured.size, point.size)
    for k in range(point.size):
        difference = central_difference(
            lambda p: residuals.residuals(p, 1e-3), point, k, 1e-6 * max(abs(point[k]), 1e-3)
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


@pytest.mark.parametrize("name", list(CASES))
def test_every_library_effect_contains_its_base_model_exactly(name):
    """At its neutral values an effect is the model it extends, to the last bit, on the paper's
    model and on a model that already has another effect."""
    effect = EFFECTS[name]
    assert effect.nested
    for base in (
        paper_model(),
        _with("unloading_hysteresis" if name != "unloading_hysteresis" else "second_mass"),
    ):
        extended = base.with_effects(
            base.effects + (effect,), {**base.effect_parameters, **effect.neutral()}
        )
        for info, value in zip(extended.parameter_info, extended.values, strict=True):
            assert info.lower <= value <= info.upper, info.name
        for speed in (15.5, 48.3):
            ours = simulate(extended, speed, duration_s=0.25).displacement_m
            assert np.array_equal(ours, simulate(base, speed, duration_s=0.25).displacement_m)


def test_starts_are_the_lowest_in_etot_or_the_lowest_of_each_stratum():
    """Etot growing with one parameter: the lowest five all lie in its first fifth; taken per
    stratum, one in each fifth of that axis, the lowest there (its smallest value)."""
    points = spread_starts(np.random.default_rng(4), 40, np.zeros(3), np.ones(3))
    totals = points[:, 1] + 0.01 * points[:, 0]
    assert np.all(points[best_per_stratum(totals, points, 5, None), 1] < 0.2)
    picked = points[best_per_stratum(totals, points, 5, 1), 1]
    assert sorted(np.floor(picked * 5).astype(int)) == list(range(5))
    for k, value in enumerate(sorted(picked)):
        stratum = points[(points[:, 1] >= k / 5) & (points[:, 1] < (k + 1) / 5), 1]
        assert value == stratum.min()


def test_an_engine_acts_only_when_it_meets_the_barrier_after_a_gap():
    """A body at constant speed carries its engine along (the mount never stretches), so the
    engine's travel is the body's, v0 t: a gap inside it acts, one past it never meets the
    barrier, one shorter than a step's travel meets it at impact; of a body that turns back
    halfway, a gap past its maximum crush is not met while the car crushes."""
    effect = EFFECTS["second_mass"]
    values = dict(CASES["second_mass"][0])
    dt, v0, n = 1.25e-3, 10.0, 121
    x = v0 * dt * np.arange(n)
    crash = [(x, np.full(n, v0))]
    assert effect.inactive({**values, "gap_m": 0.5 * x[-1]}, dt, crash) is None
    never = effect.inactive({**values, "gap_m": 2.0 * x[-1]}, dt, crash)
    assert "does not meet the barrier while the car crushes" in never
    assert f"largest travel to the maximum crush {x[-1]:.3g} m" in never
    at_impact = effect.inactive({**values, "gap_m": 0.3 * v0 * dt}, dt, crash)
    assert "within the model's first step" in at_impact
    back = np.concatenate([x[:61], x[60::-1]])  # the body turns back at x[60]; the engine too
    later = effect.inactive({**values, "gap_m": 0.75 * x[-1]}, dt, [(back, np.gradient(back, dt))])
    assert "does not meet the barrier while the car crushes" in later
    # The engine of a virtual test, in the model's own crash at 48.3 km/h: it meets the wall.
    pulse = simulate(_with("second_mass"), 48.3, duration_s=0.15)
    assert (
        effect.inactive(values, pulse.time_s[1], [(pulse.displacement_m, pulse.velocity_mps)])
        is None
    )
    assert EFFECTS["maxwell_element"].inactive({}, dt, crash) is None  # always acts


def test_occupants_act_only_once_their_free_travel_takes_up_the_slack():
    """Until the belt holds them the occupants keep the impact speed, so their travel relative
    to the car is v0 t - x: none for a car at constant speed, v0 t for one stopped at once."""
    effect = EFFECTS["restrained_occupant"]
    values = dict(CASES["restrained_occupant"][0])
    dt, v0, n = 1.25e-3, 10.0, 81
    moving = [(v0 * dt * np.arange(n), np.full(n, v0))]
    never = effect.inactive({**values, "belt_slack_m": 1e-3}, dt, moving)
    assert (
        "never take up the belt's slack" in never
        and "free travel to the maximum crush 0 m" in never
    )
    # Stopped after one step, crushed 1 cm: the largest free travel is v0 t - x at the end.
    stopped = np.minimum(v0 * dt * np.arange(n), 0.01)
    stopped[-1] += 1e-9  # the maximum crush at the last sample
    travel = v0 * dt * (n - 1) - stopped[-1]
    crash = [(stopped, np.r_[v0, np.zeros(n - 1)])]  # the impact speed, then at rest
    assert effect.inactive({**values, "belt_slack_m": 0.5 * travel}, dt, crash) is None
    assert f"{travel:.3g} m" in effect.inactive({**values, "belt_slack_m": 1.1 * travel}, dt, crash)
    # The virtual occupants, in the model's own crash at 48.3 km/h: the belt holds them.
    pulse = simulate(_with("restrained_occupant"), 48.3, duration_s=0.15)
    crash = [(pulse.displacement_m, pulse.velocity_mps)]
    assert effect.inactive(values, pulse.time_s[1], crash) is None
