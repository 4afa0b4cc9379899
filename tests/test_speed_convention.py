"""One- and two-speed predictions by a convention of crash reconstruction: Campbell's linear
crush-speed relation or the energy of the force-crush curve, the band holding the plausible
conventions and the spring/damper split (and, for two speeds, the model's own
continuations)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from lpm.analysis.predict import (
    SpeedConvention,
    energy_crush,
    identification_speeds,
    no_damage_speed,
    predict,
    to_crush,
)
from lpm.cli import main
from lpm.fit.identify import identify
from lpm.io.data import DEFAULT_IDENTIFICATION, default_tests
from lpm.model.parameters import DAMPER_SCALING, PAPER_VALUES, SPRING_SCALING
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel
from lpm.signal.metrics import pulse_metrics
from lpm.signal.pulse import Pulse
from lpm.synth import VirtualTestSpec, simulate_truth, write_virtual_test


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
    assert identification_speeds(model) == (pytest.approx(57.09),)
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


def test_no_damage_speed_of_a_known_line():
    """A car on Campbell's line v0 = 6 km/h + 90 km/h per m C: through any two of its tests
    the no-damage speed is 6 km/h; a crush that does not grow with the speed has no line."""
    crush = {v: (v - 6.0) / 90.0 for v in (20.0, 35.0, 50.0)}
    assert no_damage_speed((20.0, 50.0), (crush[20.0], crush[50.0])) == pytest.approx(6.0)
    assert no_damage_speed((35.0, 50.0), (crush[35.0], crush[50.0])) == pytest.approx(6.0)
    assert no_damage_speed((20.0, 50.0), (0.5, 0.4)) is None


def line_through(speeds, crushes, speed):
    """The crush [m] at ``speed`` on the straight line through two (speed, crush) points."""
    slope, offset = np.polyfit(speeds, crushes, 1)
    return slope * speed + offset


def crush_of(model, speed):
    return pulse_metrics(simulate(model, speed)).max_crush_m


@pytest.fixture(scope="module")
def speed_independent(tmp_path_factory):
    """The paper's curves with no speed scaling (every scaling knot 1: a structure whose
    forces do not depend on the impact speed, as Campbell's relation and the energy
    convention assume), crashed by the synthesiser at 25, 40 and 56 km/h; identified from
    each end pair (60 epochs, from the global stage, not from the truth)."""
    theta = PAPER_VALUES.copy()
    theta[12:18] = 1.0
    truth = VehicleModel(theta, name="speed-independent")
    root = tmp_path_factory.mktemp("speed_independent")
    paths = {
        v: str(write_virtual_test(VirtualTestSpec(truth, v), root / f"t{v}", seed=int(10 * v)))
        for v in (25.0, 40.0, 56.0)
    }
    fits = {
        pair: identify([paths[v] for v in pair], seed=0, epochs=60)
        for pair in ((25.0, 40.0), (40.0, 56.0))
    }
    return truth, fits


@pytest.mark.parametrize(("pair", "third"), [((25.0, 40.0), 56.0), ((40.0, 56.0), 25.0)])
def test_two_speeds_predict_a_third_by_campbells_line(speed_independent, pair, third):
    """Identified at two speeds, predicted at a third beyond them: the crush is Campbell's
    line through the model's two crushes (computed here), the synthesiser's own crash at the
    third speed lies within the band, and a no-damage speed outside 0-15 km/h is warned of
    (the line through 25 and 40 km/h crosses zero crush at -1.7 km/h)."""
    truth, fits = speed_independent
    model, measured = fits[pair].model, fits[pair].measured()
    assert identification_speeds(model) == pair
    result = predict(model, [third], measured)
    (p,) = result.predictions
    crushes = [crush_of(model, v) for v in pair]
    assert p.rule == "campbell"
    assert p.metrics.max_crush_m == pytest.approx(line_through(pair, crushes, third), abs=1e-5)
    true = float(np.max(simulate_truth(VirtualTestSpec(truth, third))["displacement_m"]))
    assert p.low("max_crush_m") <= true <= p.high("max_crush_m")
    b0 = float(np.roots(np.polyfit(pair, crushes, 1))[0])
    assert f"b0 = {b0:.3g} km/h" in result.convention
    implausible = [w for w in result.warnings if "no-damage speed" in w]
    assert bool(implausible) == (not 0 <= b0 <= 15)
    if implausible:
        assert f"{b0:.3g} km/h" in implausible[0]


@pytest.fixture(scope="module")
def embedded_two_speeds():
    """The embedded series identified from its 15.5 and 32.4 km/h tests (60 epochs)."""
    paths = {p.name: str(p) for p in default_tests(DEFAULT_IDENTIFICATION)}
    fit = identify([paths["taurus_15.5"], paths["taurus_32.4"]], seed=0, epochs=60)
    return fit.model, fit.measured()


def test_between_two_speeds_the_model_interpolates(embedded_two_speeds):
    """Between and at its two speeds the model predicts by itself (no convention, no change
    of the crash); beyond them by Campbell's line through its two crushes, here with a
    no-damage speed of -30 km/h, which is warned of (the car would crush at rest)."""
    model, measured = embedded_two_speeds
    result = predict(model, [15.5, 20.0, 48.3], measured)
    at, between, beyond = result.predictions
    assert (at.rule, between.rule, beyond.rule) == ("identified", "interpolation", "campbell")
    for p in (at, between):
        assert p.metrics.max_crush_m == crush_of(model, p.impact_speed_kmh)
        assert p.convention_error["max_crush_m"] == (0.0, 0.0)
    crushes = [crush_of(model, v) for v in (15.5, 32.4)]
    line = line_through((15.5, 32.4), crushes, 48.3)
    assert beyond.metrics.max_crush_m == pytest.approx(line, abs=1e-5)
    # the band holds the model's own flat continuation
    assert beyond.low("max_crush_m") <= crush_of(model, 48.3) <= beyond.high("max_crush_m")
    (warning,) = result.warnings
    assert "crush at rest" in warning and "-30" in warning
    # the energy convention: the lower test's curve below the tests, the flat scaling above
    energy = predict(model, [10.0, 48.3], measured, convention=SpeedConvention("energy"))
    below, above = energy.predictions
    assert (below.rule, above.rule) == ("energy", "flat")
    assert above.metrics.max_crush_m == crush_of(model, 48.3)
    # less energy on the lower test's own curve: less crush than that test's
    assert 0 < below.metrics.max_crush_m < crushes[0]


def test_the_report_says_which_convention_at_each_speed(speed_independent, tmp_path, capsys):
    """predictions.json names the rule at every speed and carries the warnings (none: the
    line through 40 and 56 km/h has a no-damage speed of 2.2 km/h); the screen says the rule;
    the figure draws each rule with its own marker and names it; the no-damage speed option
    is not a two-speed model's (its line sets it): a speed below its 8 km/h is predicted."""
    import matplotlib.pyplot as plt

    from lpm.reports.predict import predictions_figure

    _, fits = speed_independent
    model = fits[(40.0, 56.0)].model
    path = tmp_path / "model.json"
    model.save(path)
    out = tmp_path / "p"
    code = main(["predict", str(path), "--v0", "5", "45", "56", "64", "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    document = json.loads((out / "predictions.json").read_text())
    rules = [p["rule"] for p in document["predictions"]]
    assert rules == ["campbell", "interpolation", "identified", "campbell"]
    assert list(pd.read_csv(out / "predictions.csv")["rule"]) == rules
    assert "Campbell's crush-speed line" in document["predictions"][0]["convention"]
    assert "two identification speeds" in document["convention"]
    assert document["warnings"] == []
    assert "64 km/h by Campbell's crush-speed line" in captured.out
    assert "45 km/h by the model's interpolation" in captured.out
    fig = predictions_figure(predict(model, [45.0, 64.0]))
    markers = {c.lines[0].get_marker() for c in fig.axes[0].containers}
    assert len(markers) == 2
    labels = " ".join(t.get_text() for legend in fig.legends for t in legend.get_texts())
    assert "interpolation" in labels and "Campbell" in labels
    plt.close(fig)
