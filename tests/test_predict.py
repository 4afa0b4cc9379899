"""Predictions and their bands: gradients against finite differences of the exact simulation,
the delta-method spread against Monte Carlo, the CLI's outputs, and the coverage study."""

from __future__ import annotations

import json
import warnings
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from lpm.analysis.predict import below_zero_notes, predict
from lpm.cli import main
from lpm.io.data import DEFAULT_IDENTIFICATION, default_tests
from lpm.io.reader import ReadOptions, read_test
from lpm.model.effects import effect_named
from lpm.model.parameters import PAPER_VALUES
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel, paper_model
from lpm.signal.metrics import METRIC_NAMES, pulse_metrics
from lpm.signal.preprocess import preprocess
from lpm.signal.pulse import Pulse
from lpm.synth import VirtualTestSpec, simulate_truth, write_virtual_test

CHECKED = ("max_crush_m", "time_of_max_crush_s", "esw_g", "olc_g", "rebound_speed_kmh")


@pytest.fixture(scope="module")
def embedded_tests():
    """The embedded identification tests: (name, speed, displacement) and their metrics."""
    measured, metrics = [], []
    for path in default_tests(DEFAULT_IDENTIFICATION):
        done = preprocess(read_test(str(path), ReadOptions()))
        measured.append((path.name, done.test.impact_speed_kmh, done.pulse.displacement_m))
        metrics.append(pulse_metrics(done.native))
    return measured, metrics


@pytest.fixture(scope="module")
def embedded(embedded_tests):
    return embedded_tests[0]


def test_metric_gradients_match_finite_differences_of_the_exact_model():
    """Effects included: the unloading model's parameters too (share 0.8: at share 1 the
    rebound speed is the maximum of a plateau, where the derivative is one-sided)."""
    model = paper_model().with_effects(
        (effect_named("unloading_hysteresis"),), {"unloading_share": 0.8, "unloading_factor": 5.0}
    )
    prediction = predict(model, [40.0]).predictions[0]
    values = model.values
    names = model.parameter_names
    for k in (1, 5, 13, names.index("unloading_share"), names.index("unloading_factor")):
        h = 1e-4 * abs(values[k])
        up, down = values.copy(), values.copy()
        up[k] += h
        down[k] -= h
        m_up = pulse_metrics(simulate(model.with_values(up), 40.0))
        m_down = pulse_metrics(simulate(model.with_values(down), 40.0))
        for name in CHECKED:
            difference = (getattr(m_up, name) - getattr(m_down, name)) / (2 * h)
            scale = np.max(np.abs(prediction.gradients[name] * values)) / abs(values[k])
            assert prediction.gradients[name][k] == pytest.approx(
                difference, rel=0.02, abs=1e-3 * scale
            ), (name, k)


def test_delta_method_spread_matches_monte_carlo(embedded):
    """Parameters drawn from a copy of the covariance shrunk until no parameter's spread
    exceeds 3 % of its value (so that the crash is linear in them), the exact model simulated:
    the spread of each metric is the delta method's, shrunk alike."""
    model = paper_model()
    result = predict(model, [35.0], embedded)
    prediction = result.predictions[0]
    covariance = np.nan_to_num(result.sensitivity.statistics.covariance)
    shrink = 0.03 / np.max(np.sqrt(np.diag(covariance)) / np.abs(model.values))
    covariance *= shrink**2
    rng = np.random.default_rng(3)
    draws = rng.multivariate_normal(model.values, covariance, size=300, method="eigh")
    samples = {name: [] for name in CHECKED}
    for values in draws:
        metrics = pulse_metrics(simulate(model.with_values(values), 35.0))
        for name in CHECKED:
            samples[name].append(getattr(metrics, name))
    for name in CHECKED:
        assert np.std(samples[name]) == pytest.approx(shrink * prediction.std[name], rel=0.15), name


@pytest.mark.parametrize("integrator", ["euler", "averaged"])
def test_cli_writes_predictions_with_bands(tmp_path, capsys, integrator):
    out = tmp_path / "p"
    tests = [str(p) for p in default_tests(DEFAULT_IDENTIFICATION)]
    model = replace(paper_model(), integrator=integrator)
    model.save(tmp_path / "model.json")
    code = main(
        ["predict", str(tmp_path / "model.json"), "--v0", "20", "40", "60", "--tests", *tests]
        + ["--out", str(out)]
    )
    assert code == 0
    captured = capsys.readouterr()
    assert "extrapolating: 60 km/h" in captured.err and "extrapolating: 40" not in captured.err
    frame = pd.read_csv(out / "predictions.csv")
    assert list(frame["impact_speed_kmh"]) == pytest.approx([20, 40, 60])
    for name in METRIC_NAMES:
        assert {name, f"{name}_low", f"{name}_high"} <= set(frame)
        assert np.all(frame[f"{name}_low"] <= frame[name] + 1e-12)
        assert np.all(frame[name] <= frame[f"{name}_high"] + 1e-12)
    expected = pulse_metrics(simulate(model, 40.0))
    assert frame["olc_g"][1] == pytest.approx(expected.olc_g)
    width = frame["max_crush_m_high"] - frame["max_crush_m"]
    assert np.all(width > 0)
    assert (out / "predictions.png").stat().st_size > 20000
    assert "occupant load criterion" in captured.out
    document = json.loads((out / "predictions.json").read_text())
    for entry in document["predictions"]:
        assert set(entry["cest_error"]) == set(entry["misfit"]) == set(METRIC_NAMES)
        assert set(entry["extrapolation_error"]) == set(METRIC_NAMES)
    # at 40 km/h, between the tests' speeds, Cest is uncertain; the misfit is the tests'
    assert entry["misfit"]["max_crush_m"] > 0
    assert document["predictions"][1]["cest_error"]["max_crush_m"] != [0.0, 0.0]
    # the scaling's extrapolation: none at 20 and 40 km/h (between the tests), some at 60
    crush = [entry["extrapolation_error"]["max_crush_m"] for entry in document["predictions"]]
    assert crush[0] == crush[1] == [0.0, 0.0] and crush[2] != [0.0, 0.0]


def test_band_is_the_delta_method_the_step_and_cest_errors_and_the_misfit(embedded_tests):
    measured, metrics = embedded_tests
    result = predict(paper_model(), [30.0, 60.0], measured, measured_metrics=metrics)
    covariance = np.nan_to_num(result.sensitivity.statistics.covariance)
    for p, name in ((p, name) for p in result.predictions for name in CHECKED):
        g = p.gradients[name]
        half = p.quantile * np.sqrt(g @ covariance @ g)
        value, error = getattr(p.metrics, name), p.step_error[name]
        below, above = np.add(p.cest_error[name], p.extrapolation_error[name])
        floor = p.misfit[name]
        assert p.unclipped_high(name) - value == pytest.approx(
            max(half + max(error, 0.0) + above, floor)
        )
        assert value - p.unclipped_low(name) == pytest.approx(
            max(half - min(error, 0.0) - below, floor)
        )
        # the band ends at the physical limits: no metric below 0, no restitution above 1
        assert p.low(name) == max(p.unclipped_low(name), 0.0)
        assert p.high(name) == min(p.unclipped_high(name), 1.0 if name == "restitution" else np.inf)
        assert half > 0 and below <= 0 <= above


def test_cest_interpolants_recover_a_known_crush_curve():
    """Nodes on C = k v0^2: the quadratic and the broken power law are the curve itself,
    between the nodes and beyond them; the broken line is the chord of the neighbours (its
    end segment extended beyond). On C = k v0 all three are the curve."""
    from lpm.analysis.predict import cest_interpolants

    speeds = np.array([15.5, 32.4, 48.3])
    k = 1.2e-4
    for v in (20.0, 40.0, 60.0):
        values = cest_interpolants(speeds, k * speeds**2, v)
        assert values["quadratic"] == pytest.approx(k * v**2, rel=1e-10)
        assert values["power"] == pytest.approx(k * v**2, rel=1e-10)
        low, high = (15.5, 32.4) if v < 32.4 else (32.4, 48.3)
        chord = k * low**2 + k * (high**2 - low**2) / (high - low) * (v - low)
        assert values["linear"] == pytest.approx(chord, rel=1e-12)
        for value in cest_interpolants(speeds, 6e-3 * speeds, v).values():
            assert value == pytest.approx(6e-3 * v, rel=1e-10)
    # two nodes: no quadratic; one node: none
    assert set(cest_interpolants(speeds[:2], k * speeds[:2] ** 2, 40.0)) == {"linear", "power"}
    assert cest_interpolants(speeds[:1], k * speeds[:1] ** 2, 40.0) == {}


def test_cest_error_is_zero_where_cest_is_known_or_does_not_matter():
    """At an identification speed every interpolant is Cest: the term is 0. A vehicle whose
    spring and damper are the same at every crush (and every speed) crashes alike whatever
    Cest is (its breakpoints move along flat curves): the term is 0 although the interpolants
    are millimetres apart there; the paper's vehicle, whose curves rise, gets a term."""
    from lpm.analysis.predict import cest_errors, cest_interpolants

    speeds = (15.5, 32.4, 48.3)
    paper = paper_model()
    theta = paper.theta.copy()
    theta[0:4] = 6.0e4
    theta[4:8] = 1.0e4
    theta[12:18] = 1.0
    flat = replace(paper, theta=theta)
    spread = cest_interpolants(speeds, paper.cest(np.array(speeds)), 40.0)
    assert max(abs(v - paper.cest(40.0)) for v in spread.values()) > 2e-3
    for model, speed, zero in ((paper, 32.4, True), (flat, 40.0, True), (paper, 40.0, False)):
        at_step = pulse_metrics(simulate(model, speed))
        errors = cest_errors(model, speed, at_step, speeds)
        for name in CHECKED:
            below, above = errors[name]
            if zero:
                assert below == pytest.approx(0.0, abs=1e-12 * abs(getattr(at_step, name)))
                assert above == pytest.approx(0.0, abs=1e-12 * abs(getattr(at_step, name)))
        if not zero:
            assert errors["max_crush_m"][1] - errors["max_crush_m"][0] > 1e-3


def test_scaling_continuations_recover_known_scalings():
    """Knots on S = a v0^p: the power law continues the curve itself, below and above the
    knots; on S = a + b v0 both do. At and between the knots there is no continuation."""
    from lpm.analysis.predict import scaling_continuations

    speeds = np.array([25.0, 40.0, 56.0])
    for v in (12.0, 70.0):
        power = scaling_continuations(speeds, 2.0 * (speeds / 30.0) ** 1.2, v)
        assert power["power"] == pytest.approx(2.0 * (v / 30.0) ** 1.2, rel=1e-12)
        line = scaling_continuations(speeds, 0.5 + 0.1 * speeds, v)
        assert line["linear"] == pytest.approx(0.5 + 0.1 * v, rel=1e-12)
        assert line["power"] != pytest.approx(0.5 + 0.1 * v, rel=1e-3)  # not a power law
    for v in (25.0, 33.0, 56.0):
        assert scaling_continuations(speeds, 0.5 + 0.1 * speeds, v) == {}
    assert "power" not in scaling_continuations(speeds, np.array([0.0, 1.0, 2.0]), 15.0)


def test_extrapolation_error_is_the_change_to_a_car_that_scales_on():
    """The known truth: the paper's vehicle whose scaling functions continue beyond 48.3 km/h
    along their end segment (its last knot moved out to 70 km/h on that line). At 64 km/h the
    term holds that car's change of every metric from the model's (flat beyond 48.3 km/h);
    at and between the tests' speeds it is 0 without a simulation."""
    from lpm.analysis.predict import extrapolation_errors

    model = paper_model()
    speeds = model.scaling_speeds_kmh
    theta = model.theta.copy()
    for group in (slice(12, 15), slice(15, 18)):
        s = theta[group]
        theta[group.stop - 1] = s[2] + (s[2] - s[1]) / (speeds[2] - speeds[1]) * (70 - speeds[2])
    truth = replace(model, theta=theta, scaling_speeds_kmh=(speeds[0], speeds[1], 70.0))
    at_step = pulse_metrics(simulate(model, 64.0))
    errors = extrapolation_errors(model, 64.0, at_step, speeds)
    true = pulse_metrics(simulate(truth, 64.0))
    for name in CHECKED:
        change = getattr(true, name) - getattr(at_step, name)
        assert abs(change) > 1e-3 * abs(getattr(at_step, name)), name
        below, above = errors[name]
        assert below * (1 + 1e-9) <= change <= above * (1 + 1e-9), name
    for speed in (15.5, 20.0, 32.4, 48.3):
        at = pulse_metrics(simulate(model, speed))
        assert extrapolation_errors(model, speed, at, speeds) == dict.fromkeys(
            METRIC_NAMES, (0.0, 0.0)
        )
    # one test speed: no term
    assert extrapolation_errors(model, 64.0, at_step, [48.3]) == dict.fromkeys(
        METRIC_NAMES, (0.0, 0.0)
    )


def test_scaling_kept_to_cest_recovers_the_closed_form_stiffness():
    """A linear spring without damper crushes v0 sqrt(m / k) at most: the factor that keeps
    the crash to Cest(v0) is m v0^2 / (k Cest^2) (RK4 at 0.1 ms)."""
    from lpm.analysis.predict import scaled_to_cest

    theta = PAPER_VALUES.copy()
    theta[0:4], theta[4:8], theta[12:18] = 1.0e5, 0.0, 1.0
    model = replace(paper_model(), theta=theta, integrator="rk4", dt_s=1e-4)
    for speed in (12.0, 70.0):
        scaled = scaled_to_cest(model, speed)
        factor = scaled.theta[15] / model.theta[15]
        v0 = speed / 3.6
        expected = model.mass_kg * v0**2 / (1.0e5 * model.cest(speed) ** 2)
        assert abs(np.log(expected)) > 0.1  # the model's crash is not at Cest
        assert factor == pytest.approx(expected, rel=5e-3)
        assert scaled.theta[12] / model.theta[12] == pytest.approx(factor)
        crush = pulse_metrics(simulate(scaled, speed)).max_crush_m
        assert crush == pytest.approx(model.cest(speed), rel=1e-5)


def test_misfit_floor_grows_with_the_prediction_beyond_the_tests():
    """Tests measured 10 % above the model's crush at 20 km/h and 5 % above at 40 km/h: the
    floor is the largest gap at and between the tests' speeds, 5 % of the prediction above
    them and 10 % below."""
    from lpm.analysis.predict import misfit_floor, misfits

    model = paper_model()
    measured, observed = [], []
    for speed, share in ((20.0, 0.10), (40.0, 0.05)):
        metrics = pulse_metrics(simulate(model, speed))
        measured.append(("t", speed, np.zeros(1)))
        observed.append(replace(metrics, max_crush_m=(1 + share) * metrics.max_crush_m))
    tested = misfits(model, measured, observed)
    gaps = [t.gap["max_crush_m"] for t in tested]
    for speed, expected in ((20.0, None), (30.0, None), (40.0, None), (60.0, 0.05), (12.0, 0.10)):
        predicted = pulse_metrics(simulate(model, speed))
        floor = misfit_floor(tested, speed, predicted)["max_crush_m"]
        if expected is None:
            assert floor == pytest.approx(max(gaps), rel=1e-12)
        else:
            wanted = max(max(gaps), expected * predicted.max_crush_m)
            assert floor == pytest.approx(wanted, rel=1e-9)
            assert floor > max(gaps) or speed < 20
        assert misfit_floor(tested, speed, predicted)["olc_g"] == 0.0


def test_band_at_an_identification_speed_holds_its_test(embedded_tests):
    """The misfit floor: the paper's model against the embedded series (whose hidden unloading
    the model lacks), without parameter uncertainty (a zero covariance). At each test's speed
    the band holds every metric the test measured; the step's error alone misses some."""
    measured, metrics = embedded_tests
    speeds = [speed for _, speed, _ in measured]
    zero = np.zeros((18, 18))
    floored = predict(
        paper_model(), speeds, measured, covariance=zero, measured_metrics=metrics
    ).predictions
    bare = predict(paper_model(), speeds, measured, covariance=zero).predictions
    missed = 0
    for with_floor, without, observed in zip(floored, bare, metrics, strict=True):
        for name in CHECKED:
            value = getattr(observed, name)
            assert with_floor.low(name) <= value <= with_floor.high(name), name
            missed += not without.low(name) <= value <= without.high(name)
    assert missed > 0


@pytest.mark.parametrize("integrator", ["averaged", "euler"])
def test_step_error_is_the_continuous_crash_minus_the_prediction(integrator):
    """The known truth is the paper's vehicle integrated by the synthesiser (RK4 at 1/40 ms):
    Richardson's estimate from the step and its half recovers the step's error of every metric
    but the peak (a maximum over samples) within 5 % of that error (measured: within 1.5 %;
    the time of maximum crush is 2.2-2.5 % early at the step)."""
    model = replace(paper_model(), integrator=integrator)
    truth = simulate_truth(VirtualTestSpec(model, 40.0))
    continuous = pulse_metrics(
        Pulse(
            truth["time_s"],
            truth["acceleration_mps2"],
            truth["velocity_mps"],
            truth["displacement_m"],
        )
    )
    p = predict(model, [40.0]).predictions[0]
    for name in CHECKED + ("delta_v_kmh", "restitution"):
        actual = getattr(continuous, name) - getattr(p.metrics, name)
        assert abs(actual) > 0.002 * abs(getattr(continuous, name)), name
        assert p.step_error[name] == pytest.approx(actual, rel=0.05), name


@pytest.mark.slow
def test_band_covers_held_out_crashes_at_about_its_nominal_rate():
    """The development family (the held-out families are run by the benchmark, once)."""
    from benchmarks.bench_coverage import FAMILIES, STUDIED, coverage_study

    coverage = coverage_study(20, FAMILIES["development"])
    assert coverage.predicted["olc_g"].size == 20
    # At least the nominal rate over every metric (99 % measured) ...
    assert coverage.pooled_rate(STUDIED) >= 0.85
    # ... the time of maximum crush too (100 % measured; 55 % without the step's error) ...
    assert coverage.rate("time_of_max_crush_s") >= 0.75
    # ... the crush's band wider than a calibrated one (0.34; Cest's term is the envelope of
    # the interpolants, not a 95 % quantile: measured 0.16) but not far too
    # narrow or vacuous ...
    assert 0.1 <= coverage.median_normalised_error("max_crush_m") <= 0.68
    # ... and not vacuous: the crush, the ESW, the OLC and delta-v within 3 % (1.2-1.9 %).
    for name in ("max_crush_m", "esw_g", "olc_g", "delta_v_kmh"):
        assert coverage.relative_width(name) < 0.03, name


def test_a_given_covariance_with_known_parameters(embedded):
    """A design variant's band: the base model's covariance, less the chosen parameters'."""
    base = predict(paper_model(), [30.0], embedded)
    covariance = np.nan_to_num(base.sensitivity.statistics.covariance)
    same = predict(paper_model(), [30.0], covariance=covariance).predictions[0]
    for name in CHECKED:
        assert same.std[name] == pytest.approx(base.predictions[0].std[name])
    names = paper_model().parameter_names
    known = ["c2_s", "p1_s"]
    reduced = predict(paper_model(), [30.0], covariance=covariance, known=known).predictions[0]
    keep = [i for i, n in enumerate(names) if n not in known]
    block = covariance[np.ix_(keep, keep)]
    for name in CHECKED:
        g = same.gradients[name][keep]
        assert reduced.std[name] == pytest.approx(np.sqrt(g @ block @ g))


def test_a_wide_peak_band_is_explained_in_the_notes(embedded):
    """The paper's model against the embedded series at 30 km/h: the peak's band is wider than
    a quarter of the peak; the note names the parameter whose knowledge narrows it most, and
    the narrowed width is the conditional covariance's (C - C e_k e_k^T C / C_kk), the step's
    and Cest's errors added."""
    result = predict(paper_model(), [30.0], embedded)
    p = result.predictions[0]
    peak = p.metrics.peak_deceleration_g
    assert p.high("peak_deceleration_g") - peak > 0.25 * peak
    [note] = [n for n in result.notes if n.startswith("peak deceleration at 30 km/h")]
    covariance = np.nan_to_num(result.sensitivity.statistics.covariance)
    g = p.gradients["peak_deceleration_g"]
    names = paper_model().parameter_names
    narrowed = {}
    for k, name in enumerate(names):
        if covariance[k, k] > 0:
            conditional = covariance - np.outer(covariance[:, k], covariance[k]) / covariance[k, k]
            narrowed[name] = (
                p.quantile * np.sqrt(g @ conditional @ g)
                + max(p.step_error["peak_deceleration_g"], 0.0)
                + p.cest_error["peak_deceleration_g"][1]
            ) / peak
    best = min(narrowed, key=narrowed.get)
    assert f"with {best} known" in note
    assert note.endswith(f"it would be +-{100 * narrowed[best]:.0f} %")
    # A band ten times narrower (a hundredth of the covariance) gets no such note.
    assert not any(
        n.startswith("peak deceleration at")
        for n in predict(paper_model(), [30.0], embedded, covariance=covariance * 0.01).notes
    )


def test_a_band_below_zero_is_said_to_be_undetermined(embedded):
    """Every metric is non-negative: a band reaching below zero gets a note naming the metric,
    and exactly those metrics are named."""
    base = predict(paper_model(), [30.0], embedded)
    covariance = np.nan_to_num(base.sensitivity.statistics.covariance)
    for scale in (1.0, 400.0):
        result = predict(paper_model(), [30.0], embedded, covariance=covariance * scale)
        p = result.predictions[0]
        below = {name for name in p.std if p.unclipped_low(name) < 0}
        assert all(p.low(name) == 0.0 for name in below)
        noted = {
            name
            for name in METRIC_NAMES
            for n in result.notes
            if n.startswith(f"the 95 % band of {name} reaches below zero")
        }
        assert noted == below
        if scale > 1:
            assert "time_of_max_crush_s" in below


def test_tests_of_another_vehicle_are_warned_about(tmp_path, capsys):
    """The band's uncertainty comes from the tests given: a test of a heavier car (1719 kg
    against the model's 1591 kg) is named in a warning."""
    heavy = VehicleModel(theta=PAPER_VALUES.copy(), mass_kg=1719.0, name="heavy")
    path = write_virtual_test(VirtualTestSpec(heavy, 40.0), tmp_path / "heavy_40", seed=1)
    own = str(default_tests(DEFAULT_IDENTIFICATION)[0])
    for tests, warned in (([str(path)], True), ([own], False)):
        out = tmp_path / f"p{warned}"
        assert main(["predict", "paper", "--v0", "40", "--tests", *tests, "--out", str(out)]) == 0
        err = capsys.readouterr().err
        assert ("the test mass 1719 kg is not the model's 1591 kg" in err) is warned, err


def test_predictions_carry_the_speeds_as_given():
    """120 / 3.6 * 3.6 is 120.00000000000001: the table holds the 120 the user gave."""
    from lpm.reports.predict import predictions_frame

    assert 120 / 3.6 * 3.6 != 120.0
    result = predict(paper_model(), [120.0, 57.09])
    assert list(predictions_frame(result)["impact_speed_kmh"]) == [120.0, 57.09]


def test_a_car_that_never_stops_is_warned_about_on_screen(tmp_path, capsys):
    """A model so soft that the car is still moving when the simulation ends: the metrics that
    need it to stop are undefined, and the warning reaches the screen (not only the JSON),
    without numpy warnings."""
    soft = paper_model().values.copy()
    soft[:8] *= 1e-4
    path = tmp_path / "soft.json"
    paper_model().with_values(soft).save(path)
    tests = [str(default_tests(DEFAULT_IDENTIFICATION)[0])]
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        code = main(
            ["predict", str(path), "--v0", "45", "--tests", *tests, "--out", str(tmp_path / "p")]
        )
    assert code == 0
    err = capsys.readouterr().err
    assert "45 km/h: the car is still at" in err


def test_a_band_below_zero_names_what_took_it_there():
    """The note blames the misfit floor when it alone exceeds the prediction (an outside
    tester's peak band [-19.3, 114.7] about 47.7 g, floor 67 g, was blamed on the linear
    propagation), else the propagation."""

    def prediction(peak_g, misfit_g, low_g):
        metrics = SimpleNamespace(**{name: 1.0 for name in METRIC_NAMES})
        metrics.peak_deceleration_g = peak_g
        return SimpleNamespace(
            impact_speed_kmh=25.0,
            metrics=metrics,
            std={"peak_deceleration_g": 1.0},
            misfit={"peak_deceleration_g": misfit_g},
            unclipped_low=lambda name: low_g if name == "peak_deceleration_g" else 1.0,
        )

    (by_floor,) = below_zero_notes([prediction(47.7, 67.0, -19.3)])
    assert "misfit of it at the tests (the band's floor) exceeds it" in by_floor
    (by_spread,) = below_zero_notes([prediction(47.7, 5.0, -19.3)])
    assert "the linear propagation does not hold there" in by_spread


def test_the_figure_shows_the_measured_tests_and_what_the_band_is(embedded_tests):
    """Each panel: the band at each requested speed as a bar within the physical limits (every
    metric is non-negative), each test's measured metric at its speed (in the unit of the
    panel's title: crush in mm, times in ms), no line drawn between
    the requested speeds; the legend calls the band an envelope, conditional on the speed
    scaling with one test speed."""
    import matplotlib.pyplot as plt

    from lpm.reports.predict import PLOTTED, predictions_figure
    from lpm.signal.metrics import in_label_unit

    measured, metrics = embedded_tests
    covariance = np.nan_to_num(
        predict(paper_model(), [30.0], measured).sensitivity.statistics.covariance
    )
    # A covariance 400 times the estimate would take some bands below 0.
    result = predict(
        paper_model(), [20.0, 40.0], measured, covariance=400 * covariance, measured_metrics=metrics
    )

    def legend(fig) -> str:
        return " ".join(t.get_text() for legend in fig.legends for t in legend.get_texts())

    fig = predictions_figure(result)
    assert "envelope" in legend(fig) and "conditional" not in legend(fig)
    for ax, name in zip(fig.axes, PLOTTED, strict=True):
        (bars,) = ax.containers
        assert bars.lines[0].get_linestyle() == "None"
        ends = np.array(bars.lines[2][0].get_segments())
        for (low, high), p in zip(ends[:, :, 1], result.predictions, strict=True):
            assert 0.0 <= low == pytest.approx(in_label_unit(name, p.low(name)))
            assert high == pytest.approx(in_label_unit(name, p.high(name)))
        (tests,) = [line for line in ax.lines if line.get_marker() == "s"]
        assert list(zip(tests.get_xdata(), tests.get_ydata(), strict=True)) == [
            (pytest.approx(speed), pytest.approx(in_label_unit(name, getattr(m, name))))
            for (_, speed, _), m in zip(measured, metrics, strict=True)
        ]
    plt.close(fig)
    one = predict(paper_model(), [40.0], measured[:1], measured_metrics=metrics[:1])
    fig = predictions_figure(one)
    assert "envelope" in legend(fig)
    plt.close(fig)
