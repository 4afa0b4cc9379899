"""metaheur: defaults, optima on standard functions, constraints, budgets, reproducibility."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

import metaheur
from metaheur.base import State, improvise, replace_worst
from metaheur.firefly import attract
from metaheur.options import FireflyOptions, HarmonyOptions, HybridOptions
from metaheur.testfunctions import STANDARD

METHODS = ("hybrid", "firefly", "harmony")
PAPER = {
    "population_size": 25,
    "beta0": 1.0,
    "alpha0": 0.01,
    "delta": 0.99931,
    "hmcr": 0.85,
    "par": 0.3,
    "bw": 0.02,
}


def _documented_defaults(cls) -> dict[str, str]:
    """The '(default value)' stated in each attribute's description in the class docstring."""
    found = {}
    for name, text in re.findall(
        r"^    (\w+) : [^\n]+\n((?:        [^\n]*\n?)+)", cls.__doc__, re.M
    ):
        match = re.search(r"\(default ([^():,]+?)[):]", " ".join(text.split()))
        if match:
            found[name] = match.group(1)
    return found


@pytest.mark.parametrize("cls", [FireflyOptions, HarmonyOptions])
def test_documented_defaults_are_the_code_defaults(cls):
    documented = _documented_defaults(cls)
    fields = {f.name: f.default for f in dataclasses.fields(cls)}
    assert set(documented) == {f.name for f in dataclasses.fields(cls)}
    for name, text in documented.items():
        default = fields[name]
        if isinstance(default, bool) or default is None:
            assert text == str(default), name
        else:
            assert float(text) == pytest.approx(default), name


@pytest.mark.parametrize("cls", [FireflyOptions, HarmonyOptions, HybridOptions])
def test_defaults_are_the_crash_papers(cls):
    options = cls()
    for name, value in PAPER.items():
        if hasattr(options, name):
            assert getattr(options, name) == value, name


@pytest.mark.parametrize(
    ("cls", "bad"),
    [
        (FireflyOptions, {"population_size": 1}),
        (FireflyOptions, {"delta": 1.5}),
        (FireflyOptions, {"alpha0": -1}),
        (HarmonyOptions, {"hmcr": 1.2}),
        (HarmonyOptions, {"bw": -0.1}),
        (HybridOptions, {"par": -0.1}),
    ],
)
def test_options_validate_themselves(cls, bad):
    with pytest.raises(ValueError):
        cls(**bad)


# Budget 2000 D evaluations; tolerances from 5-seed runs of the defaults, with a margin. Random
# points score about 60 D (sphere), 1e3 D (Rosenbrock), 17 D (Rastrigin) and 21 (Ackley).
TOLERANCES = {
    (10, "sphere"): 0.01,
    (10, "rosenbrock"): 10.0,
    (10, "rastrigin"): 12.0,
    (10, "ackley"): 1.5,
    (20, "sphere"): 0.02,
    (20, "rosenbrock"): 25.0,
    (20, "rastrigin"): 40.0,
    (20, "ackley"): 4.0,
}


@pytest.mark.parametrize(("dimension", "name"), list(TOLERANCES))
def test_hybrid_approaches_known_optima(dimension, name):
    function, half_width, optimum = STANDARD[name]
    ones = np.ones(dimension)
    result = metaheur.minimize(
        function,
        -half_width * ones,
        half_width * ones,
        seed=11,
        max_evals=2000 * dimension,
        vectorized=True,
    )
    assert result.fun - optimum < TOLERANCES[(dimension, name)]
    assert result.fun == pytest.approx(float(function(result.x[None])[0]))
    assert result.nfev == 2000 * dimension


def test_sphere_position_for_every_method():
    for method in METHODS:
        result = metaheur.minimize(
            STANDARD["sphere"][0],
            -5 * np.ones(5),
            5 * np.ones(5),
            method=method,
            seed=2,
            max_evals=8000,
            vectorized=True,
        )
        assert np.max(np.abs(result.x)) < 0.1, method


def _objective(x):
    return (x[..., 0] - 0.8) ** 2 + (x[..., 1] - 0.2) ** 2


def _constraint(x):
    return x[..., 0] - x[..., 1]  # x1 >= x0  <=>  x0 - x1 <= 0


@pytest.mark.parametrize("mode", ["penalty", "feasibility"])
@pytest.mark.parametrize("method", ["hybrid", "firefly"])
def test_constrained_case(mode, method):
    result = metaheur.minimize(
        _objective,
        [0, 0],
        [1, 1],
        method=method,
        seed=0,
        max_evals=5000,
        constraints=[_constraint],
        constraint_mode=mode,
    )
    assert result.success and result.violation == 0.0
    assert result.x[1] >= result.x[0]
    assert result.fun == pytest.approx(0.18, abs=2e-4)
    assert np.allclose(result.x, [0.5, 0.5], atol=0.01)


def test_feasibility_rule_prefers_any_feasible_point():
    # Without the constraint the optimum (0.8, 0.2) is infeasible; a feasible answer is owed.
    result = metaheur.minimize(
        _objective,
        [0, 0],
        [1, 1],
        seed=3,
        max_evals=300,
        constraints=[_constraint],
        constraint_mode="feasibility",
    )
    assert result.violation == 0.0 and result.x[1] >= result.x[0]


@pytest.mark.parametrize("method", METHODS)
def test_same_seed_same_result_bit_for_bit(method):
    def run(seed):
        return metaheur.minimize(
            STANDARD["rastrigin"][0],
            -5 * np.ones(6),
            5 * np.ones(6),
            method=method,
            seed=seed,
            max_evals=3000,
            vectorized=True,
        )

    a, b, c = run(5), run(5), run(6)
    assert np.array_equal(a.x, b.x) and a.fun == b.fun and a.history == b.history
    assert not np.array_equal(a.x, c.x)


@pytest.mark.parametrize("method", METHODS)
def test_vectorised_and_pointwise_calls_agree(method):
    f = STANDARD["ackley"][0]
    kwargs = {"method": method, "seed": 4, "max_evals": 1500}
    a = metaheur.minimize(f, -5 * np.ones(4), 5 * np.ones(4), vectorized=True, **kwargs)
    b = metaheur.minimize(lambda x: float(f(x)), -5 * np.ones(4), 5 * np.ones(4), **kwargs)
    assert np.array_equal(a.x, b.x) and a.fun == b.fun


class Recorder:
    """Counts evaluations and records every point, pointwise or vectorised."""

    def __init__(self):
        self.points = []

    def __call__(self, x):
        x = np.atleast_2d(x)
        self.points.append(x.copy())
        return STANDARD["sphere"][0](x)

    @property
    def count(self):
        return sum(len(p) for p in self.points)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("budget", [1, 24, 25, 26, 101, 1234])
def test_budget_counts_everything_and_is_never_exceeded(method, budget):
    recorder = Recorder()
    result = metaheur.minimize(
        recorder,
        -np.ones(3),
        2 * np.ones(3),
        method=method,
        seed=1,
        max_evals=budget,
        vectorized=True,
    )
    assert recorder.count == result.nfev == budget
    points = np.concatenate(recorder.points)
    assert np.all(points >= -1) and np.all(points <= 2)  # bounds always kept


def test_epoch_budget_and_history():
    result = metaheur.minimize(
        STANDARD["sphere"][0], -np.ones(3), np.ones(3), seed=0, max_epochs=7, vectorized=True
    )
    assert result.nit == 7 and len(result.history) == 7
    assert all(b <= a for a, b in zip(result.history, result.history[1:], strict=False))
    with pytest.raises(ValueError, match="budget"):
        metaheur.minimize(STANDARD["sphere"][0], -np.ones(3), np.ones(3))


def test_non_finite_values_are_worst_not_fatal():
    def nasty(x):
        return np.where(x[:, 0] > 0, np.nan, np.sum(x**2, axis=1) + 1)

    result = metaheur.minimize(
        nasty, -np.ones(2), np.ones(2), seed=0, max_evals=800, vectorized=True
    )
    assert np.isfinite(result.fun) and result.x[0] <= 0


def test_callback_stops_the_run():
    seen = []

    def stop_after_three(intermediate):
        seen.append(intermediate.fun)
        return len(seen) == 3

    result = metaheur.minimize(
        STANDARD["sphere"][0],
        -np.ones(2),
        np.ones(2),
        seed=0,
        max_epochs=50,
        vectorized=True,
        callback=stop_after_three,
    )
    assert result.nit == 3 and "callback" in result.message


@pytest.mark.parametrize("method", METHODS)
def test_resume_gives_the_uninterrupted_answer(method, tmp_path):
    f, lb, ub = STANDARD["rastrigin"][0], -5 * np.ones(4), 5 * np.ones(4)
    whole = metaheur.minimize(f, lb, ub, method=method, seed=9, max_epochs=30, vectorized=True)
    checkpoint = tmp_path / "state.pkl"
    metaheur.minimize(
        f, lb, ub, method=method, seed=9, max_epochs=12, vectorized=True, checkpoint=checkpoint
    )
    resumed = metaheur.minimize(
        f, lb, ub, method=method, max_epochs=30, vectorized=True, resume=checkpoint
    )
    assert np.array_equal(whole.x, resumed.x)
    assert whole.history == resumed.history and whole.nfev == resumed.nfev


def test_progress_bar_shows_the_best(capsys):
    metaheur.minimize(
        STANDARD["sphere"][0],
        -np.ones(2),
        np.ones(2),
        seed=0,
        max_epochs=3,
        vectorized=True,
        progress=True,
    )
    assert "best=" in capsys.readouterr().err


def test_attraction_is_the_closed_form():
    positions = np.array([[0.2, 0.2, 0.2, 0.2], [0.6, 0.8, 0.2, 0.4]])
    fitness = np.array([[0.0, 1.0], [0.0, 2.0]])  # firefly 0 is brighter
    for normalise, scale in ((True, 0.25), (False, 1.0)):
        moved, attracted = attract(
            positions,
            fitness,
            np.random.default_rng(0),
            beta0=0.7,
            gamma=2.0,
            alpha=0.0,
            normalise_distance=normalise,
        )
        r2 = np.sum((positions[1] - positions[0]) ** 2) * scale
        expected = positions[1] + 0.7 * np.exp(-2.0 * r2) * (positions[0] - positions[1])
        assert np.allclose(moved[1], expected) and np.array_equal(moved[0], positions[0])
        assert attracted.tolist() == [False, True]


def test_improvisation_draws_from_memory_or_uniformly():
    rng = np.random.default_rng(0)
    memory = np.array([[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]])
    pure = improvise(memory, 200, rng, hmcr=1.0, par=0.0, bw=0.02)
    assert set(pure[:, 0]) <= {0.1, 0.3, 0.5} and set(pure[:, 1]) <= {0.2, 0.4, 0.6}
    excluded = improvise(memory, 200, rng, 1.0, 0.0, 0.02, exclude=np.zeros(200, dtype=int))
    assert 0.1 not in set(excluded[:, 0])
    pitched = improvise(memory, 2000, rng, hmcr=1.0, par=1.0, bw=0.02)
    offsets = pitched[:, 0] - memory[np.argmin(np.abs(pitched[:, :1] - memory[:, 0]), axis=1), 0]
    assert np.max(np.abs(offsets)) <= 0.02 and np.std(offsets) > 0.005
    uniform = improvise(memory, 4000, rng, hmcr=0.0, par=0.0, bw=0.02)
    assert abs(np.mean(uniform) - 0.5) < 0.02 and len(set(uniform[:, 0])) == 4000


def test_mutant_replaces_the_worst_only_when_better():
    state = State(
        "hybrid",
        np.array([[0.1], [0.2], [0.3]]),
        np.array([[0.0, 1.0], [0.0, 3.0], [0.0, 2.0]]),
        0.0,
    )
    replace_worst(state, np.array([[0.9], [0.8]]), np.array([[0.0, 5.0], [0.0, 2.5]]))
    assert state.positions.ravel().tolist() == [0.1, 0.8, 0.3]
    assert state.fitness[:, 1].tolist() == [1.0, 2.5, 2.0]


def test_greedy_moves_never_worsen_the_population():
    def sorted_costs(result_state):
        return np.sort(result_state.fitness[:, 1])

    f, lb, ub = STANDARD["rastrigin"][0], -5 * np.ones(3), 5 * np.ones(3)
    for greedy, should_worsen in ((True, False), (False, True)):
        options = FireflyOptions(alpha0=0.2, greedy=greedy)
        previous, worsened = None, False
        for epochs in range(1, 15):
            state = metaheur.minimize(
                f,
                lb,
                ub,
                method="firefly",
                seed=1,
                max_epochs=epochs,
                vectorized=True,
                options=options,
            ).state
            costs = sorted_costs(state)
            if previous is not None:
                worsened |= bool(np.any(costs > previous + 1e-12))
            previous = costs
        assert worsened == should_worsen


def test_initial_points_join_the_first_population():
    start = np.array([[0.3, -0.2]])
    recorder = Recorder()
    metaheur.minimize(
        recorder, -np.ones(2), np.ones(2), seed=0, max_evals=25, vectorized=True, initial=start
    )
    assert np.allclose(recorder.points[0][0], start[0])
    result = metaheur.minimize(
        STANDARD["sphere"][0],
        -np.ones(2),
        np.ones(2),
        seed=0,
        max_epochs=0,
        vectorized=True,
        initial=np.zeros((1, 2)),
    )
    assert result.fun == 0.0 and np.array_equal(result.x, [0.0, 0.0])
