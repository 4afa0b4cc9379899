"""Breakpoints at one crush at every speed (``--cest absolute``) and discover's choice between
them and the paper's crush-scaled breakpoints.

The series is a car of the second synthesiser (``benchmarks/synth_independent.py``: an onset
force over an e-folding crush plus a power-law hardening, viscous damping engaged over the
first centimetres, all in absolute crush and scaled with (v0 / 50 km/h)^0.1), which no
breakpoint of the paper's curves follows: the paper's breakpoints are fractions of the curve
through the measured crushes, so they move with the impact speed.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks.synth_independent import (
    IndependentSpec,
    PowerLawUnloading,
    Recording,
    Structure,
    write_independent_test,
)
from lpm.analysis.discover import Step, discover
from lpm.analysis.floor import fit_floor
from lpm.errors import LpmInputError
from lpm.fit.identify import DEFAULT_DT_S, build_problem, identify, load_tests
from lpm.io.reader import ReadOptions
from lpm.model.parameters import Cest
from lpm.model.vehicle import load_model, paper_model
from lpm.signal.preprocess import PreprocessOptions

SPEEDS_KMH = (20.0, 35.0, 56.0)
VERIFICATION_KMH = 45.0
CAR = Structure(mass_kg=1500.0, speed_exponent=0.1)
RECORDING = Recording(sample_rate_hz=5_000.0, record_s=0.15, antialias_hz=1_000.0)


def _series(root, seed: int, **hidden) -> list[str]:
    rng = np.random.default_rng(seed)
    return [
        str(
            write_independent_test(
                IndependentSpec(CAR, speed, recording=RECORDING, **hidden),
                root / f"t{speed:g}",
                rng,
            )
        )
        for speed in (*SPEEDS_KMH, VERIFICATION_KMH)
    ]


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return _series(tmp_path_factory.mktemp("clean"), seed=31)


def _times_floor(result) -> float:
    return float(np.sum(result.per_test_errors())) / fit_floor(result).total


def test_absolute_breakpoints_follow_a_car_whose_force_is_set_by_its_crush(clean):
    """Crush-scaled breakpoints leave more than ten times the floor on a clean car whose
    force-crush curve is the same at every speed; breakpoints at one crush reach the floor's
    margin, and the answer's curves end at the deepest measured crush at every speed."""
    scaled = identify(clean[:3], clean[3:], seed=0)
    absolute = identify(clean[:3], clean[3:], seed=0, cest="absolute")
    assert _times_floor(scaled) > 10.0
    assert _times_floor(absolute) < 2.0
    deepest = max(d.done.native.summary().max_crush_m for d in absolute.identification)
    assert absolute.model.cest.breakpoints == "absolute"
    for speed in (*SPEEDS_KMH, VERIFICATION_KMH, 70.0):
        assert float(absolute.model.cest(speed)) == pytest.approx(deepest, rel=1e-12)
    assert "deepest measured crush" in absolute.cest_note


def test_at_one_speed_absolute_and_identified_say_they_change_nothing(clean):
    """One test: its Cest is the measured crush at every speed whatever the rule, and the
    notes say that --cest absolute or identified had nothing to change."""
    tests = load_tests(clean[:1], PreprocessOptions(), "identification", ReadOptions())
    problem, _ = build_problem(tests, DEFAULT_DT_S, cest="absolute")
    held, _ = build_problem(tests, DEFAULT_DT_S)
    assert problem.template.cest == held.template.cest
    assert any("changes nothing at one speed" in note for note in problem.notes)
    assert not any("changes nothing" in note for note in held.notes)
    refined, _ = build_problem(tests, DEFAULT_DT_S, cest="identified")
    assert refined.template.cest == held.template.cest and not refined.cest_speeds_kmh
    assert any("--cest identified changes nothing" in note for note in refined.notes)


def test_discover_chooses_the_breakpoints_and_claims_no_effect_on_a_clean_car(clean, tmp_path):
    """From the paper's breakpoints, the switch to breakpoints at one crush is the step's
    choice, and no effect is claimed; model.json records the breakpoints and reads back."""
    result = discover(clean[:3], clean[3:], seed=0, workers=1)
    assert result.verdict == "none" and result.effects == []
    assert result.steps[0].added == "absolute_breakpoints"
    assert result.model.cest.breakpoints == "absolute"
    assert result.baseline.model.cest.breakpoints == "scaled"
    assert result.confidence > 0.5
    path = tmp_path / "model.json"
    path.write_text(json.dumps(result.model.to_dict()))
    back = load_model(path)
    assert back.cest == result.model.cest


def test_model_json_refuses_unknown_breakpoints(tmp_path):
    """A model.json whose cest.breakpoints is neither rule is refused naming the key."""
    model = paper_model()
    data = model.to_dict()
    data["cest"]["breakpoints"] = "sideways"
    path = tmp_path / "model.json"
    path.write_text(json.dumps(data))
    with pytest.raises(LpmInputError, match="cest.breakpoints"):
        load_model(path)
    del data["cest"]["breakpoints"]
    path.write_text(json.dumps(data))
    assert load_model(path).cest.breakpoints == "scaled"
    assert (
        Cest.deepest(0.4).breakpoints == "absolute" and Cest.constant(0.4).breakpoints == "scaled"
    )


@pytest.mark.slow
def test_a_hidden_unloading_of_an_absolute_car_is_explained(tmp_path):
    """The same car with a power-law unloading: explained by the unloading, with the
    breakpoints at one crush."""
    series = _series(
        tmp_path, seed=32, unloading=PowerLawUnloading(recovery_fraction=0.2, exponent=2.0)
    )
    result = discover(series[:3], series[3:], seed=0, workers=1)
    assert result.verdict == "explained"
    assert result.effects == ["unloading_hysteresis"]
    assert result.model.cest.breakpoints == "absolute"


@pytest.mark.parametrize(
    ("added", "not_separable", "sets"),
    [
        # an extension of the model selected, within the odds: an effect not claimed
        (
            "absolute_breakpoints",
            ["none@absolute_breakpoints", "maxwell_element@absolute_breakpoints"],
            ["none"],
        ),
        # the same effects with either breakpoints: no question of effects
        (
            "unloading_hysteresis@absolute_breakpoints",
            ["unloading_hysteresis@absolute_breakpoints", "unloading_hysteresis"],
            ["unloading_hysteresis"],
        ),
        # two effects the data cannot tell apart
        (
            "second_mass",
            ["unloading_hysteresis+second_mass", "unloading_hysteresis+restrained_occupant"],
            ["unloading_hysteresis+second_mass", "unloading_hysteresis+restrained_occupant"],
        ),
    ],
)
def test_a_step_is_ambiguous_only_between_effect_sets_that_do_not_extend_the_choice(
    added, not_separable, sets
):
    step = Step(added, 1.0, 0.5, [], {}, not_separable=not_separable)
    assert step.effect_sets == sets
    assert step.ambiguous == (len(sets) > 1)
