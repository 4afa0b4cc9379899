"""Pulse metrics against closed forms and an independent formulation of the OLC."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from lpm.cli import main
from lpm.io.reader import ReadOptions, read_test
from lpm.model.simulate import simulate
from lpm.model.vehicle import paper_model
from lpm.signal.metrics import METRIC_NAMES, occupant_load_criterion, pulse_metrics
from lpm.signal.preprocess import preprocess
from lpm.signal.pulse import Pulse
from lpm.units import STANDARD_GRAVITY as G
from tests.test_cli_input import assert_refused, run


def square_wave(level_g: float, impact_speed_kmh: float, dt_s: float = 1e-5) -> Pulse:
    """A constant deceleration until the vehicle stops, then at rest (a record of 0.3 s)."""
    v0, a = impact_speed_kmh / 3.6, level_g * G
    t = np.arange(0.0, 0.3, dt_s)
    moving = t < v0 / a
    v = np.where(moving, v0 - a * t, 0.0)
    x = np.where(moving, v0 * t - 0.5 * a * t**2, v0**2 / (2 * a))
    return Pulse(t, np.where(moving, -a, 0.0), v, x)


def olc_square_wave(level_g: float, impact_speed_kmh: float, d1: float, d2: float) -> float:
    """Closed form for a square wave that stops before the occupant has caught up: t1 from
    a t1^2 / 2 = d1; then v0 t1 + v0 (t2 - t1) / 2 = C + d1 + d2 with C = v0^2 / (2 a)."""
    v0, a = impact_speed_kmh / 3.6, level_g * G
    t1 = math.sqrt(2 * d1 / a)
    crush = v0**2 / (2 * a)
    restraint_time = 2 * (crush + d1 + d2 - v0 * t1) / v0
    assert t1 + restraint_time > v0 / a  # the vehicle is at rest when the occupant reaches it
    return v0 / restraint_time / G


def olc_by_deceleration(pulse: Pulse, d1: float, d2: float) -> float:
    """An independent formulation: bisection on the occupant's constant deceleration, the
    occupant simulated explicitly, until it meets the vehicle's velocity exactly d1 + d2 ahead
    of where it started relative to the vehicle."""
    t, v, x = pulse.time_s, pulse.velocity_mps, pulse.displacement_m
    v0 = v[0]
    fine = np.linspace(0, t[-1], 200001)
    vf, xf = np.interp(fine, t, v), np.interp(fine, t, x)
    rel = v0 * fine - xf
    k1 = int(np.nonzero(rel >= d1)[0][0])
    t1 = fine[k1 - 1] + (fine[k1] - fine[k1 - 1]) * (d1 - rel[k1 - 1]) / (rel[k1] - rel[k1 - 1])

    def relative_at_meeting(decel: float) -> float:
        tau = np.maximum(fine - t1, 0.0)
        occupant_v = v0 - decel * tau
        occupant_x = v0 * fine - 0.5 * decel * tau**2
        after = (fine > t1) & (occupant_v <= vf)
        k = int(np.nonzero(after)[0][0])
        return occupant_x[k] - xf[k]

    low, high = 1.0, 2000.0  # m/s^2: too gentle (travels past d1 + d2), too hard (stops short)
    for _ in range(60):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if relative_at_meeting(mid) > d1 + d2 else (low, mid)
    return 0.5 * (low + high) / G


def test_olc_of_a_square_wave_is_the_closed_form():
    pulse = square_wave(20.0, 50.0)
    assert occupant_load_criterion(pulse) == pytest.approx(22.66, abs=0.01)
    assert occupant_load_criterion(pulse) == pytest.approx(
        olc_square_wave(20.0, 50.0, 0.065, 0.235), rel=1e-4
    )
    # The two distances are options.
    assert occupant_load_criterion(pulse, 0.05, 0.2) == pytest.approx(
        olc_square_wave(20.0, 50.0, 0.05, 0.2), rel=1e-4
    )


def test_square_wave_metrics_are_their_definitions():
    metrics = pulse_metrics(square_wave(20.0, 50.0))
    v0 = 50 / 3.6
    assert metrics.max_crush_m == pytest.approx(v0**2 / (2 * 20 * G), rel=1e-5)
    assert metrics.esw_g == pytest.approx(20.0, rel=1e-4)  # a square wave is its own ESW
    assert metrics.peak_deceleration_g == pytest.approx(20.0)
    assert metrics.time_of_max_crush_s == pytest.approx(v0 / (20 * G), rel=1e-4)
    assert metrics.impact_speed_kmh == pytest.approx(50.0)
    assert metrics.rebound_speed_kmh == 0 and metrics.restitution == 0
    assert metrics.delta_v_kmh == pytest.approx(50.0)
    assert list(metrics.to_dict()) == [*METRIC_NAMES, "warnings"]


def test_rebound_metrics_of_a_simulated_crash():
    pulse = simulate(paper_model(), 48.3)
    metrics = pulse_metrics(pulse)
    rebound = -pulse.velocity_mps.min() * 3.6
    assert rebound > 1
    assert metrics.rebound_speed_kmh == pytest.approx(rebound)
    assert metrics.delta_v_kmh == pytest.approx(48.3 + rebound)
    assert metrics.restitution == pytest.approx(rebound / 48.3)
    assert metrics.esw_g == pytest.approx((48.3 / 3.6) ** 2 / (2 * G * pulse.displacement_m.max()))
    assert metrics.olc_g == pytest.approx(olc_by_deceleration(pulse, 0.065, 0.235), rel=1e-4)


def test_olc_of_a_real_pulse_against_the_independent_formulation(nhtsa_dir):
    done = preprocess(read_test(str(nhtsa_dir / "v10146"), ReadOptions()))
    olc = occupant_load_criterion(done.native)
    assert 15 < olc < 60
    assert olc == pytest.approx(olc_by_deceleration(done.native, 0.065, 0.235), rel=1e-4)


def test_preprocess_and_simulate_write_the_metrics(tmp_path, virtual_export, capsys):
    assert main(["preprocess", str(virtual_export), "--out", str(tmp_path / "pre")]) == 0
    written = json.loads((tmp_path / "pre" / "vt.json").read_text())
    assert list(written) == ["onset_s", *METRIC_NAMES, "warnings"]
    assert written["impact_speed_kmh"] == pytest.approx(32.4)
    target = tmp_path / "sim" / "crash.csv"
    assert main(["simulate", "paper", "--v0", "40", "--out", str(target)]) == 0
    simulated = json.loads(target.with_suffix(".json").read_text())
    expected = pulse_metrics(simulate(paper_model(), 40.0)).to_dict()
    assert simulated.pop("warnings") == expected.pop("warnings") == []
    assert simulated == pytest.approx(expected)
    assert "occupant load criterion" in capsys.readouterr().out


def test_set_and_scale_match_an_edited_model_json(tmp_path, capsys):
    """A variant by --set/--scale (an effect's parameter included) simulates exactly like the
    same change made by hand in model.json."""
    from lpm.model.effects import effect_named

    base = paper_model().with_effects((effect_named("unloading_hysteresis"),))
    base.save(tmp_path / "model.json")
    effect_name = base.parameter_names[18]
    edited = base.to_dict()
    edited["parameters"]["k2_s"] *= 0.8
    edited["parameters"]["p1_s"] = 0.2
    edited["effect_parameters"][effect_name] *= 0.5
    (tmp_path / "edited.json").write_text(json.dumps(edited))
    by_hand, by_option = tmp_path / "hand" / "a.csv", tmp_path / "option" / "a.csv"
    code = main(["simulate", str(tmp_path / "edited.json"), "--v0", "45", "--out", str(by_hand)])
    assert code == 0
    args = ["--scale", "k2_s=0.8", "--set", "p1_s=0.2", "--scale", f"{effect_name}=0.5"]
    code = main(
        ["simulate", str(tmp_path / "model.json"), "--v0", "45", "--out", str(by_option), *args]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "changed: k2_s" in out and f"changed: {effect_name}" in out
    assert by_hand.read_text() == by_option.read_text()
    document = json.loads(by_option.with_suffix(".json").read_text())
    assert [c["name"] for c in document["changes"]] == ["p1_s", "k2_s", effect_name]
    base_metrics = pulse_metrics(simulate(base, 45.0)).to_dict()
    assert document["base"].pop("warnings") == base_metrics.pop("warnings") == []
    assert document["base"] == pytest.approx(base_metrics)
    assert document["max_crush_m"] != pytest.approx(base_metrics["max_crush_m"])


@pytest.mark.parametrize(
    ("option", "message"),
    [
        ("--set=k9_s=1", "--set k9_s: no such parameter"),
        ("--scale=p2_s=0.1", "p1_s = 0.247 > p2_s"),
        ("--set=k2_s", "expected NAME=NUMBER"),
        ("--set=k2_s=nan", "must be finite"),
    ],
)
def test_bad_variants_are_refused(tmp_path, capsys, option, message):
    target = tmp_path / "o" / "a.csv"
    code, _, err = run(capsys, "simulate", "paper", "--v0", "40", "--out", target, option)
    assert_refused(code, err, message)
    assert not target.parent.exists()


def slowing_pulse(level_g: float, impact_speed_kmh: float, duration_s: float) -> Pulse:
    """A constant deceleration for the whole record (the car need not stop within it)."""
    v0, a = impact_speed_kmh / 3.6, level_g * G
    t = np.arange(0.0, duration_s, 1e-4)
    return Pulse(t, np.full(t.size, -a), v0 - a * t, v0 * t - 0.5 * a * t**2)


def test_a_car_that_never_stops_has_no_crush_rebound_or_delta_v():
    """5 g from 57 km/h for 0.2 s leaves 57 - 35.3 = 21.7 km/h: nothing that needs the stop
    is defined; the peak and the impact speed are."""
    metrics = pulse_metrics(slowing_pulse(5.0, 57.0, 0.2))
    document = metrics.to_dict()
    for name in (
        "max_crush_m",
        "time_of_max_crush_s",
        "rebound_speed_kmh",
        "delta_v_kmh",
        "restitution",
        "esw_g",
    ):
        assert document[name] is None, name
    assert document["peak_deceleration_g"] == pytest.approx(5.0)
    assert document["impact_speed_kmh"] == pytest.approx(57.0)
    end_kmh = 57.0 - 5.0 * G * (0.2 - 1e-4) * 3.6
    (warning,) = document["warnings"]
    assert f"still at {end_kmh:.1f} km/h" in warning and "not defined" in warning
    # The same deceleration long enough to stop: everything defined, no warning.
    stopped = pulse_metrics(slowing_pulse(5.0, 57.0, 0.4))
    assert stopped.max_crush_m == pytest.approx((57.0 / 3.6) ** 2 / (2 * 5.0 * G), rel=1e-3)
    assert stopped.warnings == ()


def test_the_olc_of_a_car_that_never_stops_is_taken_from_the_record_alone():
    """5 g from 57 km/h: the occupant meets the vehicle's speed while it still moves, at t2 =
    0.237 s, so OLC = a (1 + d1 / d2) (relative motion: a t1^2 / 2 = d1, then a t1 (t2 - t1) / 2
    = d2). A record of 0.3 s (still at 4.0 km/h) holds t2; one of 0.2 s does not, and the
    continuation at the last velocity is not used for a car that has not stopped."""
    closed_form = 5.0 * (1 + 0.065 / 0.235)
    assert pulse_metrics(slowing_pulse(5.0, 57.0, 0.3)).olc_g == pytest.approx(
        closed_form, rel=1e-3
    )
    assert math.isnan(pulse_metrics(slowing_pulse(5.0, 57.0, 0.2)).olc_g)


def test_a_pulse_that_speeds_the_car_up_is_warned_of():
    flipped = slowing_pulse(-5.0, 57.0, 0.2)  # the sign of the acceleration flipped
    warnings = pulse_metrics(flipped).warnings
    assert len(warnings) == 2 and "accelerates the car from 57.0 to 92.3 km/h" in warnings[1]


def test_preprocess_of_a_sign_flipped_pulse_writes_null_and_fitting_it_is_refused(
    tmp_path, capsys, virtual_export
):
    from tests.test_cli_input import _csv

    """A CSV pulse whose sign is flipped reads as deceleration positive (the energy balance,
    stated; tests/test_csv_conventions.py); forced to be forward positive (``--sign
    forward``), it speeds the car up: no crush, and nothing fits it."""
    test = read_test(virtual_export)
    flipped = replace(test, acceleration_mps2=-test.acceleration_mps2)
    path = _csv(tmp_path / "flip.csv", flipped, {"impact_speed_kmh": 32.4, "mass_kg": 1591})
    code, out, err = run(capsys, "preprocess", path, "--out", tmp_path / "auto")
    assert code == 0 and "deceleration positive by the energy balance" in out + err
    forward = ("--sign", "forward")
    code, out, err = run(capsys, "preprocess", path, *forward, "--out", tmp_path / "pre")
    assert code == 0 and "maximum crush [mm]               not defined" in out
    assert err.count("lpm: warning:") == 2 and "accelerates the car" in err
    document = json.loads((tmp_path / "pre" / "flip.json").read_text())
    assert document["max_crush_m"] is None and document["delta_v_kmh"] is None
    assert len(document["warnings"]) == 2
    for command in (["identify", "--epochs", "1"], ["discover"]):
        code, _, err = run(
            capsys, *command, path, *forward, "--assume-barrier", "--out", tmp_path / "x"
        )
        assert_refused(code, err, str(path), "never stops cannot be fitted")
    code, _, err = run(
        capsys, "sensitivity", "paper", "--tests", path, *forward, "--assume-barrier",
        "--out", tmp_path / "s",
    )  # fmt: skip
    assert_refused(code, err, str(path), "never stops cannot be fitted")
    assert not (tmp_path / "x").exists() and not (tmp_path / "s").exists()


def test_simulate_shorter_than_the_stop_writes_null(tmp_path, capsys):
    target = tmp_path / "short.csv"
    code, _, err = run(
        capsys, "simulate", "paper", "--v0", "40", "--duration", "0.01", "--out", target
    )
    assert code == 0 and err.count("lpm: warning:") == 1 and "still at" in err
    document = json.loads(target.with_suffix(".json").read_text())
    assert document["max_crush_m"] is None and document["esw_g"] is None


def test_a_coarse_step_is_checked_against_half_of_it(tmp_path, capsys):
    """The paper preset at 48.3 km/h: its own 1.25 ms step is the model's (no check); 20 ms
    moves the crush by more than 1 % against 10 ms, and the warning states both numbers."""
    coarse = pulse_metrics(simulate(replace(paper_model(), dt_s=0.02), 48.3)).max_crush_m
    half = pulse_metrics(simulate(replace(paper_model(), dt_s=0.01), 48.3)).max_crush_m
    assert abs(coarse / half - 1) > 0.01
    code, _, err = run(
        capsys, "simulate", "paper", "--v0", "48.3", "--dt", "0.02", "--out", tmp_path / "a.csv"
    )
    assert code == 0 and err.count("lpm: warning:") == 1
    assert f"maximum crush {coarse:.4g} m at it, {half:.4g} m at 0.01 s" in err
    code, _, err = run(capsys, "simulate", "paper", "--v0", "48.3", "--out", tmp_path / "b.csv")
    assert code == 0 and err == ""


@pytest.mark.parametrize(("c1_s", "at_impact"), [(None, False), (100000.0, True)])
def test_a_peak_at_the_impact_instant_is_said_to_depend_on_the_step(
    tmp_path, capsys, c1_s, at_impact
):
    """With a damper of 1e5 N s/m at zero crush the paper's car peaks at 197 g at the first
    sample (the damper's force c1 v0), not inside the crash: simulate says so, in the JSON too."""
    target = tmp_path / "a.csv"
    extra = ["--set", f"c1_s={c1_s}"] if c1_s else []
    assert main(["simulate", "paper", "--v0", "29.9", *extra, "--out", str(target)]) == 0
    err = capsys.readouterr().err
    pulse = pd.read_csv(target)
    at_first_sample = pulse["acceleration [g]"].idxmin() == 0
    assert at_first_sample == at_impact
    assert ("impact instant" in err) == at_impact
    written = json.loads(target.with_suffix(".json").read_text())["warnings"]
    assert any("impact instant" in w for w in written) == at_impact


def test_a_variant_whose_step_error_outgrows_the_models_is_warned_about(tmp_path, capsys):
    """The step is part of the identified model, not of a variant: springs x10 and dampers
    x0.05 make the paper's car 27 % off at half the step (the model itself 1.2 %), a 1 %
    stiffer k1_s does not change that error."""
    stiff = [f"--scale={n}=10" for n in ("k1_s", "k2_s", "k3_s", "k4_s")]
    soft = [f"--scale={n}=0.05" for n in ("c1_s", "c2_s", "c3_s", "c4_s")]
    cases = [([*stiff, *soft, "--duration", "0.3"], True), (["--scale", "k1_s=1.01"], False)]
    for k, (options, warned) in enumerate(cases):
        target = tmp_path / str(k) / "a.csv"
        assert main(["simulate", "paper", "--v0", "48.3", *options, "--out", str(target)]) == 0
        err = capsys.readouterr().err
        assert ("the variant's step of 0.00125 s is too coarse" in err) == warned
    fine = simulate(
        replace(paper_model(), dt_s=1e-5).with_theta(
            paper_model().theta * np.array([10] * 4 + [0.05] * 4 + [1] * 10)
        ),
        48.3,
        duration_s=0.3,
    )
    assert fine.summary().max_crush_m < 0.30  # the coarse step's 0.365 m is the step's error


def test_a_rebound_faster_than_the_impact_is_warned_about():
    """A pulse whose car leaves the barrier at 60 km/h after hitting it at 50 (a constant
    deceleration for longer than the stop) gains energy: warned; the same pulse cut where the
    car leaves at 10 km/h is not."""
    dt, v0 = 1e-4, 50 / 3.6
    for leave_kmh, warned in ((60.0, True), (10.0, False)):
        duration = (v0 + leave_kmh / 3.6) / (20 * 9.80665)
        t = np.arange(0, duration, dt)
        a = np.full(t.size, -20 * 9.80665)
        v = v0 + np.concatenate([[0], np.cumsum(0.5 * (a[1:] + a[:-1]) * dt)])
        x = np.concatenate([[0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
        found = pulse_metrics(Pulse(t, a, v, x)).warnings
        assert any("the car leaves faster than it hit" in w for w in found) == warned
