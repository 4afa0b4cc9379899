"""Single-speed predictions by a convention of crash reconstruction: Campbell's linear
crush-speed relation or the energy of the force-crush curve, the band holding the plausible
conventions and the spring/damper split."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lpm.analysis.predict import (
    SpeedConvention,
    energy_crush,
    identified_speed,
    predict,
    to_crush,
)
from lpm.cli import main
from lpm.fit.identify import identify
from lpm.model.parameters import DAMPER_SCALING, SPRING_SCALING
from lpm.model.simulate import simulate
from lpm.signal.metrics import pulse_metrics
from lpm.signal.pulse import Pulse


def test_energy_crush_of_a_linear_spring_is_proportional_to_speed():
    """A linear spring F = k x absorbs k C^2 / 2: below the identified speed the crush is
    C v / v_id (the closed form); beyond the curve's end the end force k C goes on, so the
    crush is C + (W' - W) / (k C)."""
    mass, crush, speed = 1500.0, 0.6, 50.0
    omega = speed / 3.6 / crush
    t = np.linspace(0.0, np.pi / (2 * omega), 2001)
    x = crush * np.sin(omega * t)
    pulse = Pulse(t, -(omega**2) * x, crush * omega * np.cos(omega * t), x)
    for v in (20.0, 35.0, 49.0):
        assert energy_crush(pulse, mass, speed, v) == pytest.approx(crush * v / speed, rel=1e-5)
    # beyond the end: the work k C^2 / 2 grows at the end force k C, C + (W' - W) / (k C)
    k = mass * omega**2
    beyond = crush + 0.5 * k * crush**2 * ((60.0 / speed) ** 2 - 1) / (k * crush)
    assert energy_crush(pulse, mass, speed, 60.0) == pytest.approx(beyond, rel=1e-5)


@pytest.fixture(scope="module")
def v10146_model(nhtsa_dir):
    result = identify([str(nhtsa_dir / "v10146")], seed=0, epochs=60, starts=0)
    measured = result.identification[0].done.native.summary().max_crush_m
    return result.model, result.measured(), measured


def test_to_crush_reaches_the_crush_it_is_asked_for(v10146_model):
    model, _, _ = v10146_model
    for groups in ((DAMPER_SCALING, SPRING_SCALING), (SPRING_SCALING,), (DAMPER_SCALING,)):
        made = to_crush(model, 40.0, 0.49, groups)
        assert made is not None
        assert pulse_metrics(simulate(made, 40.0)).max_crush_m == pytest.approx(0.49, abs=1e-4)


def test_v10146_at_40_kmh_lands_within_campbells_range(v10146_model):
    """The v10146 model (57.09 km/h, 0.747 m) at 40 km/h: Campbell's crush for no-damage
    speeds of 5-11 km/h is 0.747 (40 - b0) / (57.09 - b0), 0.470-0.502 m (the flat scaling
    gave 0.666 m); the prediction lies within it, and its band holds that whole range."""
    model, measured, crush = v10146_model
    assert identified_speed(model) == pytest.approx(57.09)
    assert crush == pytest.approx(0.747, abs=0.003)
    low, high = (crush * (40 - b0) / (57.09 - b0) for b0 in (11.0, 5.0))
    result = predict(model, [40.0], measured)
    (p,) = result.predictions
    assert low <= p.metrics.max_crush_m <= high
    assert p.low("max_crush_m") <= low and p.high("max_crush_m") >= high
    assert "Campbell" in result.convention and "b0 = 8 km/h" in result.convention
    # the no-damage speed is an assumption the user may change: 11 km/h gives Campbell's
    at_11 = predict(model, [40.0], measured, convention=SpeedConvention("campbell", 11.0))
    assert at_11.predictions[0].metrics.max_crush_m == pytest.approx(low, abs=2e-3)
    energy = predict(model, [40.0], measured, convention=SpeedConvention("energy"))
    assert "energy" in energy.convention
    assert p.low("max_crush_m") <= energy.predictions[0].metrics.max_crush_m
    assert energy.predictions[0].metrics.max_crush_m <= p.high("max_crush_m")


def test_at_the_identified_speed_nothing_changes(v10146_model):
    model, measured, _ = v10146_model
    (p,) = predict(model, [57.09], measured).predictions
    assert p.convention_error["max_crush_m"] == (0.0, 0.0)
    flat = pulse_metrics(simulate(model, 57.09)).max_crush_m
    assert p.metrics.max_crush_m == flat


def test_the_report_says_which_convention(v10146_model, tmp_path, capsys):
    model, _, _ = v10146_model
    path = tmp_path / "model.json"
    model.save(path)
    out = tmp_path / "p"
    code = main(["predict", str(path), "--v0", "40", "--no-damage-speed", "6", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    document = json.loads((out / "predictions.json").read_text())
    assert "b0 = 6 km/h" in document["convention"] and "envelope" in document["band"]
    assert document["measured"][0]["impact_speed_kmh"] == pytest.approx(57.09)
    code = main(["predict", str(path), "--v0", "40", "--no-damage-speed", "45", "--out", str(out)])
    assert code == 2 and "--no-damage-speed" in capsys.readouterr().err
