"""simulate_many against a straightforward loop and against CasADi's VM."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lpm.model.dynamics import simulator
from lpm.model.effects import EFFECTS
from lpm.model.fastsim import simulate_many
from lpm.model.parameters import LOWER_BOUNDS, PAPER_VALUES, UPPER_BOUNDS
from lpm.model.vehicle import paper_model
from tests.test_model import _reference_euler


def _population(n, seed=0):
    rng = np.random.default_rng(seed)
    theta = LOWER_BOUNDS + rng.random((n, 18)) * (UPPER_BOUNDS - LOWER_BOUNDS)
    theta[:, 8:10].sort(axis=1)  # p1 <= p2 and p3 <= p4: curves numpy.interp can follow
    theta[:, 10:12].sort(axis=1)
    theta[0] = PAPER_VALUES
    theta[1] = PAPER_VALUES
    theta[1, 8:10] = 0.3  # coinciding spring breakpoints: a step
    theta[2, 8:12] = 0.0  # every breakpoint at zero
    return theta


@pytest.mark.parametrize("speed", [15.5, 29.9, 57.09])
def test_matches_a_straightforward_loop(speed):
    theta = _population(12)
    x = simulate_many(theta, speed, 200)
    assert x.shape == (12, 200)
    assert np.all(x[:, 0] == 0)
    for row, candidate in zip(x, theta, strict=True):
        assert np.allclose(row, _reference_euler(candidate, speed), rtol=1e-12, atol=1e-12)


def test_compiled_and_vm_backends_agree():
    theta = _population(40, seed=3)
    theta[3, 8:10] = (0.6, 0.1)  # p2 < p1: the constraint is violated, it must still run
    compiled = simulate_many(theta, 32.4, 150, backend="c")
    vm = simulate_many(theta, 32.4, 150, backend="casadi")
    assert np.allclose(compiled, vm, rtol=1e-12, atol=1e-12)


def test_the_answer_does_not_depend_on_the_threads():
    theta = _population(300, seed=5)  # 19 blocks: several chunks for each of two threads
    one = simulate_many(theta, 48.3, 180, threads=1)
    two = simulate_many(theta, 48.3, 180, threads=2)
    assert np.array_equal(one, two)
    assert np.allclose(one[0], _reference_euler(theta[0], 48.3)[:180], rtol=1e-12, atol=1e-12)


def test_single_vector_and_bad_shapes():
    assert simulate_many(PAPER_VALUES, 29.9, 10).shape == (1, 10)
    with pytest.raises(ValueError, match="shape"):
        simulate_many(np.zeros((3, 17)), 29.9, 10)


@pytest.mark.parametrize("integrator", ["euler", "averaged", "rk4"])
@pytest.mark.parametrize("name", sorted(EFFECTS))
def test_a_model_with_an_effect_runs_compiled_as_its_simulator(name, integrator):
    """Columns in the order of the model's parameter names; the model's mass, step, Cest and
    scaling speeds used; the compiled loop equal to CasADi's VM and to the SX simulator."""
    effect = EFFECTS[name]
    model = replace(
        paper_model().with_effects((effect,), effect.defaults()),
        mass_kg=1234.0,
        dt_s=1e-3,
        integrator=integrator,
    )
    rng = np.random.default_rng(5)
    ranges = effect.start_ranges(0.5)
    lower, upper = np.array([ranges[p.name] for p in effect.parameters], dtype=float).T
    theta = _population(9)
    values = np.hstack([theta, lower + rng.random((9, lower.size)) * (upper - lower)])
    compiled = simulate_many(values, 40.0, 120, model=model, backend="c")
    vm = simulate_many(values, 40.0, 120, model=model, backend="casadi")
    assert np.allclose(compiled, vm, rtol=1e-12, atol=1e-12)
    sim = simulator(120, model.effects, "exact", integrator)
    for row, candidate in zip(compiled, values, strict=True):
        x, _, _ = sim(candidate[:18], candidate[18:], *model.crash_inputs(40.0), 0.0)
        assert np.allclose(row, np.asarray(x).ravel(), rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(compiled - simulate_many(theta, 40.0, 120, integrator=integrator))) > 1e-3
    with pytest.raises(ValueError, match="shape"):
        simulate_many(theta, 40.0, 120, model=model)
