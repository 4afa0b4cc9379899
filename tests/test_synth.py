"""Virtual tests: hidden effects behave as their physics says."""

from __future__ import annotations

import numpy as np
import pytest

from lpm.model.vehicle import paper_model
from lpm.synth import SecondMass, SensorNoise, Unloading, VirtualTestSpec, record, simulate_truth


def test_clean_truth_matches_the_model_equation():
    spec = VirtualTestSpec(paper_model(), 29.9, record_s=0.15)
    truth = simulate_truth(spec)
    # No effect: the barrier force is m a (Newton) at every instant.
    assert np.allclose(truth["barrier_force_n"], -1591 * truth["acceleration_mps2"], rtol=1e-9)


def test_unloading_leaves_permanent_crush_and_no_tension():
    factor = 5.0
    spec = VirtualTestSpec(paper_model(), 48.3, unloading=Unloading(factor), record_s=0.3)
    truth = simulate_truth(spec)
    x, force = truth["displacement_m"], truth["barrier_force_n"]
    assert force.min() >= 0.0
    i_max = int(np.argmax(x))
    separated = np.nonzero(force[i_max:] == 0)[0]
    assert separated.size > 0
    at_separation = x[i_max + separated[0]]
    # Contact ends on the unloading line between the permanent crush x_max (1 - 1 / factor)
    # and x_max, earlier than the permanent crush because the damper pulls during rebound.
    assert x[i_max] * (1 - 1 / factor) <= at_separation < x[i_max]
    assert np.all(x[i_max + separated[0] :] < at_separation + 1e-12)
    v_after = truth["velocity_mps"][i_max + separated[0] :]
    assert np.ptp(v_after) < 1e-9  # free flight at constant speed


def test_second_mass_adds_a_late_force_peak():
    engine = SecondMass(mass_fraction=0.2, gap_m=0.2)
    plain = simulate_truth(VirtualTestSpec(paper_model(), 48.3, record_s=0.15))
    with_engine = simulate_truth(
        VirtualTestSpec(paper_model(), 48.3, second_mass=engine, record_s=0.15)
    )
    reached = with_engine["displacement_m"] > engine.gap_m
    assert reached.any()
    assert not np.allclose(plain["acceleration_mps2"], with_engine["acceleration_mps2"])


def test_recording_is_reproducible_and_noisy():
    spec = VirtualTestSpec(paper_model(), 15.5, noise=SensorNoise(noise_g=1.0), record_s=0.05)
    a = record(spec, np.random.default_rng(1))
    b = record(spec, np.random.default_rng(1))
    assert np.array_equal(a["acceleration_g"], b["acceleration_g"])
    pre = a["acceleration_g"][a["time_s"] < 0]
    assert pre.size == 160
    assert np.std(pre) == pytest.approx(1.0, rel=0.2)
