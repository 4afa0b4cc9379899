"""The next test to run: where two candidate models' predicted crashes differ most relative to
their bands."""

from __future__ import annotations

import numpy as np

from lpm.analysis.next_test import candidate_speeds, next_test
from lpm.model.effects import EFFECTS
from lpm.model.simulate import simulate
from lpm.model.vehicle import paper_model
from lpm.signal.metrics import pulse_metrics

SPEEDS = (15.5, 32.4, 48.3)


def _measured(model, seed=0):
    """The model's crashes at the scaling speeds with 1 mm of noise on the displacement."""
    rng = np.random.default_rng(seed)
    tests = []
    for speed in SPEEDS:
        crash = simulate(model, speed, duration_s=0.15)
        noisy = crash.displacement_m + rng.normal(0, 1e-3, crash.displacement_m.size)
        tests.append((f"t{speed}", speed, noisy))
    return tests


def test_an_engine_met_only_in_fast_crashes_is_told_apart_at_the_top_speed():
    """An engine whose gap lies past the crush of the slower crashes changes nothing below the
    speed at which the crush reaches it: the recommended test lies above that speed, where
    the two models' crushes really differ."""
    base = paper_model()
    crush = {s: pulse_metrics(simulate(base, s, duration_s=0.15)).max_crush_m for s in (30, 48)}
    gap = 0.5 * (crush[30] + crush[48])
    engine = EFFECTS["second_mass"]
    with_engine = base.with_effects((engine,), {"engine_fraction": 0.25, "gap_m": gap})
    found = next_test({"paper": base, "engine": with_engine}, _measured(base))
    assert found is not None and found["models"] == ["paper", "engine"]
    speed = found["impact_speed_kmh"]
    assert pulse_metrics(simulate(base, speed, duration_s=0.15)).max_crush_m > gap
    assert found["separation_sd"] > 0 and found["expected_difference"] > 0


def test_identical_models_are_not_separated_and_one_model_needs_no_test():
    base = paper_model()
    found = next_test({"a": base, "b": base}, _measured(base))
    assert found["separation_sd"] == 0.0
    assert next_test({"a": base}, _measured(base)) is None


def test_the_speeds_tried_stay_within_every_model_s_scaling():
    speeds = candidate_speeds([paper_model()])
    low, _, high = paper_model().scaling_speeds_kmh
    assert speeds[0] == low and speeds[-1] <= high and np.all(np.diff(speeds) == 2.0)
