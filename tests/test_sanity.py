"""Physical sanity warnings: each limit against an independent definition, and a real pulse in
m/s^2 labelled as g caught where the same pulse labelled right passes."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from lpm import paper_model, simulate
from lpm.cli import main
from lpm.signal.metrics import pulse_metrics
from lpm.signal.pulse import Pulse
from lpm.signal.sanity import implausible_metrics
from lpm.units import STANDARD_GRAVITY


def square_wave(impact_speed_kmh: float, deceleration_g: float, dt_s: float = 1e-5) -> Pulse:
    """A constant deceleration until the car stops: its crush is v0^2 / (2 a) exactly."""
    v0 = impact_speed_kmh / 3.6
    a = deceleration_g * STANDARD_GRAVITY
    t = np.arange(0.0, v0 / a + dt_s, dt_s)
    acceleration = np.where(t <= v0 / a, -a, 0.0)
    v = v0 + np.concatenate([[0], np.cumsum(0.5 * (acceleration[1:] + acceleration[:-1]) * dt_s)])
    x = np.concatenate([[0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt_s)])
    return Pulse(t, acceleration, v, x)


@pytest.mark.parametrize(("deceleration_g", "warned"), [(55.0, False), (65.0, True)])
def test_crush_too_small_for_the_speed_by_the_energy_balance(deceleration_g, warned):
    """A square wave of 55 g stops a car from 56 km/h in 224 mm, one of 65 g in 190 mm: the
    limit is a mean deceleration of 60 g over the crush (206 mm at 56 km/h); the peak (the
    square wave's level) and the restitution (0) stay within theirs."""
    metrics = pulse_metrics(square_wave(56.0, deceleration_g))
    expected_crush_m = (56 / 3.6) ** 2 / (2 * deceleration_g * STANDARD_GRAVITY)
    assert metrics.max_crush_m == pytest.approx(expected_crush_m, rel=1e-3)
    said = [w for w in metrics.warnings if "too small for 56.0 km/h" in w]
    assert len(said) == int(warned) and len(metrics.warnings) == int(warned)
    if warned:
        assert "at least 206 mm" in said[0]


def test_each_limit_separately():
    """Each metric alone beyond its limit gives one sentence naming it; at the limit, none."""
    sound = {"impact_speed_kmh": 56.0, "max_crush_m": 0.6, "peak_deceleration_g": 40.0}
    assert implausible_metrics(**sound, restitution=1.0) == ()
    assert implausible_metrics(**{**sound, "peak_deceleration_g": 150.0}, restitution=0.1) == ()
    (rebound,) = implausible_metrics(**sound, restitution=1.169)
    assert "restitution 1.17 is above 1" in rebound and "121.5 km/h" in rebound
    (peak,) = implausible_metrics(**{**sound, "peak_deceleration_g": 369.0}, restitution=0.1)
    assert peak.startswith("peak deceleration 369 g is above 150 g")
    assert implausible_metrics(56.0, float("nan"), float("nan"), float("nan")) == ()


def _write_pulse(folder, name: str, pulse: Pulse, column: str, factor: float) -> str:
    path = folder / f"{name}.csv"
    frame = pd.DataFrame({"time [s]": pulse.time_s, column: pulse.acceleration_mps2 * factor})
    frame.to_csv(path, index=False)
    path.with_suffix(".json").write_text(
        json.dumps({"impact_speed_kmh": 56.0, "mass_kg": paper_model().mass_kg}),
        encoding="utf-8",
    )
    return str(path)


def test_a_pulse_in_m_per_s2_labelled_as_g_is_warned_of(tmp_path, capsys):
    """The paper's model's crash at 56 km/h written as a CSV pulse: labelled in g it passes
    every check; the same numbers in m/s^2 under the header ``acceleration [g]`` (every value
    9.81 times too large) are warned of on all three counts, on stderr and in the JSON."""
    crash = simulate(replace(paper_model(), dt_s=1e-4), 56.0)  # 10 kHz, as a sensor
    right = _write_pulse(tmp_path, "right", crash, "acceleration [g]", 1 / STANDARD_GRAVITY)
    wrong = _write_pulse(tmp_path, "wrong", crash, "acceleration [g]", 1.0)
    assert main(["preprocess", right, wrong, "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    right_json = json.loads((tmp_path / "out" / "right.json").read_text(encoding="utf-8"))
    wrong_json = json.loads((tmp_path / "out" / "wrong.json").read_text(encoding="utf-8"))
    assert not any("m/s^2 read as g" in w for w in right_json["warnings"])
    assert "right:" not in err
    assert wrong_json["peak_deceleration_g"] > 150 and wrong_json["restitution"] > 1
    found = [w for w in wrong_json["warnings"] if "m/s^2 read as g" in w]
    assert len(found) == 3, wrong_json["warnings"]
    for start in ("restitution", "peak deceleration", "maximum crush"):
        assert any(w.startswith(start) for w in found)
        assert f"lpm: warning: wrong: {start}" in err


def test_identify_on_a_pulse_in_m_per_s2_labelled_as_g_warns(tmp_path, capsys):
    """The mislabelled pulse given to ``lpm identify`` (the issue's case: it was fitted with no
    word): its measured pulse's implausible metrics are named in result.json's warnings and on
    screen, whatever the fit."""
    crash = simulate(replace(paper_model(), dt_s=1e-4), 56.0)
    wrong = _write_pulse(tmp_path, "wrong", crash, "acceleration [g]", 1.0)
    out = tmp_path / "id"
    args = ["identify", wrong, "--assume-barrier", "--epochs", "3", "--starts", "0"]
    assert main([*args, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    document = json.loads((out / "result.json").read_text(encoding="utf-8"))
    measured = [w for w in document["warnings"] if w.startswith("wrong (measured): ")]
    for start in ("restitution", "peak deceleration", "maximum crush"):
        (said,) = [w for w in measured if w.startswith(f"wrong (measured): {start}")]
        assert f"warning: {said}" in printed
