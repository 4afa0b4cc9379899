"""The second synthesiser (benchmarks/synth_independent.py) recovers known truths: energy and
momentum balances, closed forms of the plain structure, the rebound its unloading curve's
energy gives, and a recording chain that keeps the pulse's velocity change."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid, quad
from scipy.optimize import brentq

from benchmarks.synth_independent import (
    BilinearBelt,
    EngineOnNonlinearMount,
    Faults,
    ForcePlateau,
    IndependentSpec,
    JohnsonCookRate,
    PowerLawUnloading,
    Recording,
    Structure,
    TwoMaxwell,
    record_independent,
    simulate_independent,
    write_independent_test,
)
from lpm.io.reader import read_test
from lpm.units import STANDARD_GRAVITY

CAR = Structure(mass_kg=1400.0)
UNDAMPED = replace(CAR, damping_per_s=0.0)


def _kinetic_j(truth: dict) -> np.ndarray:
    m_body, m_engine, m_occupant = truth["masses_kg"]
    return 0.5 * (
        m_body * truth["velocity_mps"] ** 2
        + m_engine * truth["engine_v_mps"] ** 2
        + m_occupant * truth["occupant_v_mps"] ** 2
    )


@pytest.mark.parametrize(
    "hidden",
    [
        {},
        {"unloading": PowerLawUnloading(), "rate": JohnsonCookRate(0.12)},
        {"viscoelastic": TwoMaxwell(), "plateau": ForcePlateau(2.0e5)},
    ],
    ids=["clean", "unloading+rate", "maxwell+plateau"],
)
def test_the_work_of_the_barrier_force_over_the_crush_is_the_kinetic_energy_lost(hidden):
    truth = simulate_independent(IndependentSpec(CAR, 48.0, **hidden), duration_s=0.2)
    work = cumulative_trapezoid(truth["barrier_force_n"], truth["displacement_m"], initial=0.0)
    lost = _kinetic_j(truth)[0] - _kinetic_j(truth)
    assert np.max(np.abs(work - lost)) < 1e-5 * lost.max()


def test_with_an_engine_and_occupants_every_force_s_work_and_the_impulse_balance():
    engine = EngineOnNonlinearMount(gap_m=0.12, contact_n_per_m15=8e6)
    belt = BilinearBelt()
    truth = simulate_independent(IndependentSpec(CAR, 56.0, engine=engine, belt=belt), 0.2)
    assert truth["contact_n"].max() > 0 and truth["belt_n"].max() > 0  # both act
    t, v = truth["time_s"], truth["velocity_mps"]
    ve, vo = truth["engine_v_mps"], truth["occupant_v_mps"]
    power = (
        truth["structure_n"] * v
        + truth["mount_n"] * (ve - v)
        + truth["contact_n"] * ve
        + truth["belt_n"] * (vo - v)
    )
    lost = _kinetic_j(truth)[0] - _kinetic_j(truth)
    assert np.max(np.abs(cumulative_trapezoid(power, t, initial=0.0) - lost)) < 1e-5 * lost.max()
    # The wall's impulse is the whole car's momentum lost (body, engine and occupants).
    m_body, m_engine, m_occupant = truth["masses_kg"]
    momentum = m_body * v + m_engine * ve + m_occupant * vo
    impulse = cumulative_trapezoid(truth["barrier_force_n"], t, initial=0.0)
    assert np.max(np.abs(impulse - (momentum[0] - momentum))) < 1e-5 * momentum[0]


def test_the_undamped_structure_crushes_to_where_its_work_is_the_impact_energy():
    speed_kmh = 40.0
    energy_j = 0.5 * CAR.mass_kg * (speed_kmh / 3.6) ** 2
    # The closed-form work agrees with a quadrature of the force it integrates.
    assert UNDAMPED.static_work_j(0.3, speed_kmh) == pytest.approx(
        quad(lambda x: UNDAMPED.static_force_n(x, speed_kmh), 0.0, 0.3, epsabs=1e-9)[0], rel=1e-9
    )
    expected_m = brentq(lambda x: UNDAMPED.static_work_j(x, speed_kmh) - energy_j, 1e-6, 3.0)
    truth = simulate_independent(IndependentSpec(UNDAMPED, speed_kmh), duration_s=0.2)
    assert truth["displacement_m"].max() == pytest.approx(expected_m, abs=2e-6)
    # Elastic: the car comes back to the barrier's face at its impact speed.
    back = np.nonzero(np.diff(np.sign(truth["displacement_m"][1:])) < 0)[0][0] + 1
    assert truth["velocity_mps"][back] == pytest.approx(-speed_kmh / 3.6, rel=1e-4)


def test_at_a_crawl_the_structure_is_a_damped_linear_oscillator():
    # The viscous term engaged within a micrometre: a constant damper at this crush.
    soft = Structure(
        mass_kg=1200.0, onset_g=3.0, onset_crush_m=0.3, hardening_g=0.0, damping_crush_m=1e-6
    )
    speed_mps = 0.1
    spec = IndependentSpec(soft, speed_mps * 3.6)
    truth = simulate_independent(spec, duration_s=0.3)
    k = (
        soft.mass_kg
        * STANDARD_GRAVITY
        * soft.onset_g
        / soft.onset_crush_m
        * (spec.impact_speed_kmh / 50.0) ** soft.speed_exponent
    )
    omega = math.sqrt(k / soft.mass_kg)
    zeta = soft.damping_per_s / (2 * omega)
    omega_d = omega * math.sqrt(1 - zeta**2)
    t_max = math.atan(omega_d / (zeta * omega)) / omega_d
    x_max = speed_mps / omega_d * math.exp(-zeta * omega * t_max) * math.sin(omega_d * t_max)
    i = int(np.argmax(truth["displacement_m"]))
    # The linearisation leaves x / (2 x0) of the force, about 0.2 % here.
    assert truth["displacement_m"][i] == pytest.approx(x_max, rel=5e-3)
    assert truth["time_s"][i] == pytest.approx(t_max, rel=5e-3)


def test_power_law_unloading_rebounds_with_the_energy_its_curve_returns():
    unloading = PowerLawUnloading(recovery_fraction=0.2, exponent=3.0)
    speed_kmh = 50.0
    truth = simulate_independent(IndependentSpec(UNDAMPED, speed_kmh, unloading=unloading), 0.25)
    x = truth["displacement_m"]
    x_m = x.max()
    f_m = UNDAMPED.static_force_n(x_m, speed_kmh)
    x_p = (1 - unloading.recovery_fraction) * x_m
    returned_j = f_m * (x_m - x_p) / (unloading.exponent + 1)
    rebound_mps = math.sqrt(2 * returned_j / UNDAMPED.mass_kg)
    assert truth["velocity_mps"][-1] == pytest.approx(-rebound_mps, rel=1e-5)
    free = truth["barrier_force_n"] == 0
    left = np.argmax(free & (np.arange(x.size) > np.argmax(x)))
    assert x[left] <= x_p < x[left - 1]  # it leaves the barrier at the permanent crush
    assert truth["barrier_force_n"].min() >= 0.0  # the barrier never pulls


def _recording(**changes) -> Recording:
    return replace(Recording(record_s=0.2), **changes)


def test_a_recording_keeps_the_velocity_change_and_each_fault_shows_where_it_should():
    spec = IndependentSpec(CAR, 35.0, recording=_recording())
    truth = simulate_independent(spec)
    data = record_independent(spec, np.random.default_rng(3))
    t, a = data["time_s"], data["acceleration_g"]
    assert t[0] == pytest.approx(-0.02) and np.any(t == 0.0)
    assert np.allclose(np.diff(t), 1e-4)
    dv = np.trapezoid(a, t) * STANDARD_GRAVITY  # anti-aliasing and noise keep the mean
    assert dv == pytest.approx(truth["velocity_mps"][-1] - truth["velocity_mps"][0], abs=0.02)
    shifted = replace(spec, faults=Faults(zero_shift_g=0.8))
    moved = record_independent(shifted, np.random.default_rng(3))["acceleration_g"]
    assert np.allclose(moved[t < 0], a[t < 0])  # the same noise before impact...
    assert np.mean(moved[t >= 0] - a[t >= 0]) == pytest.approx(0.8, abs=0.01)  # ...shifted after
    clipped = record_independent(
        replace(spec, faults=Faults(clip_g=10.0)), np.random.default_rng(3)
    )["acceleration_g"]
    half_lsb = Recording().adc_range_g / 2 ** Recording().adc_bits  # the ADC rounds the clip
    assert np.abs(clipped).max() <= 10.0 + half_lsb and np.abs(a).max() > 12.0


@pytest.mark.parametrize("rate_hz", [16_000.0, 20_000.0])
def test_a_rate_that_does_not_divide_the_fine_grid_is_sampled_as_one_that_does(rate_hz):
    """16 kHz (which does not divide the 200 kHz grid, so its grid is 208 kHz) and 20 kHz:
    samples 1/rate apart with one at impact, and the velocity change kept."""
    spec = IndependentSpec(CAR, 35.0, recording=_recording(sample_rate_hz=rate_hz))
    truth = simulate_independent(spec)
    data = record_independent(spec, np.random.default_rng(3))
    t, a = data["time_s"], data["acceleration_g"]
    assert np.any(t == 0.0) and np.allclose(np.diff(t), 1.0 / rate_hz)
    dv = np.trapezoid(a, t) * STANDARD_GRAVITY
    assert dv == pytest.approx(truth["velocity_mps"][-1] - truth["velocity_mps"][0], abs=0.02)


def test_an_export_reads_back_with_its_speed_and_mass_and_a_seed_reproduces_it(tmp_path):
    spec = IndependentSpec(
        CAR, 30.0, recording=_recording(noise_g=0.3), faults=Faults(reported_speed_kmh=32.0)
    )
    one = write_independent_test(spec, tmp_path / "a" / "t30", np.random.default_rng(11))
    two = write_independent_test(spec, tmp_path / "b" / "t30", np.random.default_rng(11))
    other = write_independent_test(spec, tmp_path / "c" / "t30", np.random.default_rng(12))
    for name in ("t30.EV5", "t30.001", "t30.002", "truth.json"):
        assert (one / name).read_bytes() == (two / name).read_bytes()
    test = read_test(one)
    assert test.impact_speed_kmh == pytest.approx(32.0)  # the header's, misreported
    assert test.mass_kg == pytest.approx(1400.0)
    before = test.time_s < 0
    other_pre = read_test(other).acceleration_mps2[before]
    # Another seed draws other noise of the same size: the difference of two is sqrt(2) noise.
    spread = np.std(test.acceleration_mps2[before] - other_pre) / STANDARD_GRAVITY
    assert spread == pytest.approx(math.sqrt(2) * 0.3, rel=0.15)
