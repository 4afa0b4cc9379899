"""simulate_many against a straightforward loop and against CasADi's VM (the SX simulator's
operations, which the compiled vector lanes must perform bit for bit)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np
import pytest

from lpm.model.dynamics import simulator
from lpm.model.effects import EFFECTS
from lpm.model.fastsim import PARALLEL_WORK, simulate_many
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


def _effect_values(effect, n, seed):
    rng = np.random.default_rng(seed)
    ranges = effect.start_ranges(0.5)
    lower, upper = np.array([ranges[p.name] for p in effect.parameters], dtype=float).T
    return np.hstack([_population(n, seed), lower + rng.random((n, lower.size)) * (upper - lower)])


def test_compiled_and_vm_backends_agree():
    theta = _population(40, seed=3)
    theta[3, 8:10] = (0.6, 0.1)  # p2 < p1: the constraint is violated, it must still run
    compiled = simulate_many(theta, 32.4, 150, backend="c")
    vm = simulate_many(theta, 32.4, 150, backend="casadi")
    np.testing.assert_array_equal(compiled, vm)


@pytest.mark.parametrize("integrator", ["euler", "averaged", "rk4"])
@pytest.mark.parametrize("name", [None, *sorted(EFFECTS)])
def test_every_block_size_and_step_count_equals_the_vm_bit_for_bit(name, integrator):
    """Populations that fill no block, one, and one and a bit (the lanes, chains and unrolled
    steps of the compiled loop), step counts around the unrolling, against CasADi's VM."""
    model = paper_model()
    if name is not None:
        model = model.with_effects((EFFECTS[name],), EFFECTS[name].defaults())
    values = _effect_values(EFFECTS[name], 37, 11) if name else _population(37, 11)
    for n in (1, 5, 16, 17, 37):
        for n_steps in (1, 2, 5, 6, 9):
            compiled = simulate_many(
                values[:n], 45.0, n_steps, model=model, integrator=integrator, backend="c"
            )
            vm = simulate_many(
                values[:n], 45.0, n_steps, model=model, integrator=integrator, backend="casadi"
            )
            np.testing.assert_array_equal(compiled, vm)
    long = simulate_many(values, 45.0, 151, model=model, integrator=integrator, backend="c")
    np.testing.assert_array_equal(
        long, simulate_many(values, 45.0, 151, model=model, integrator=integrator, backend="casadi")
    )


@pytest.mark.parametrize("integrator", ["euler", "averaged"])
@pytest.mark.parametrize("name", [None, *sorted(EFFECTS)])
def test_nan_and_inf_parameters_stay_in_their_own_lane(name, integrator):
    """A candidate with a NaN or infinite parameter gives what the VM gives for it (NaN where
    it does) and leaves the candidates simulated beside it exactly as they are alone."""
    model = paper_model()
    if name is not None:
        model = model.with_effects((EFFECTS[name],), EFFECTS[name].defaults())
    values = _effect_values(EFFECTS[name], 20, 4) if name else _population(20, 4)
    spoiled = values.copy()
    spoiled[1, 0] = np.nan  # a spring height
    spoiled[4, 9] = np.inf  # a breakpoint
    spoiled[6, 12] = -np.inf  # a damper scale
    spoiled[9, -1] = np.nan  # the effect's last parameter (else a spring scale)
    compiled = simulate_many(spoiled, 32.4, 80, model=model, integrator=integrator, backend="c")
    vm = simulate_many(spoiled, 32.4, 80, model=model, integrator=integrator, backend="casadi")
    np.testing.assert_array_equal(compiled, vm)  # NaN where the VM has NaN
    assert np.isnan(compiled[1]).any()
    clean = [i for i in range(20) if i not in (1, 4, 6, 9)]
    alone = simulate_many(values[clean], 32.4, 80, model=model, integrator=integrator)
    np.testing.assert_array_equal(compiled[clean], alone)


def test_a_large_population_shared_by_threads_equals_its_parts_from_concurrent_callers():
    """A population large enough for the helper threads, simulated by three callers at once
    (each with two threads, not the default of one off the main thread), equals the same
    candidates simulated in small parts (each on its caller's thread alone, equal to the VM
    above)."""
    theta = _population(1500, seed=8)
    assert theta.shape[0] * 240 >= PARALLEL_WORK
    parts = np.vstack([simulate_many(theta[i : i + 100], 32.4, 240) for i in range(0, 1500, 100)])
    with ThreadPoolExecutor(3) as pool:
        results = list(pool.map(lambda _: simulate_many(theta, 32.4, 240, threads=2), range(3)))
    for result in results:
        np.testing.assert_array_equal(result, parts)


@pytest.mark.parametrize("backend", ["c", "casadi"])
def test_zero_candidates(backend):
    assert simulate_many(np.zeros((0, 18)), 32.4, 50, backend=backend).shape == (0, 50)


def test_the_answer_does_not_depend_on_the_threads():
    theta = _population(300, seed=5)  # many blocks for each of two threads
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
