"""The discrepancy workflow on virtual tests with hidden effects, with disagreements no effect
describes, and on clean data. Series and runs are shared per module: a run costs 15-70 s."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from lpm.analysis.discover import _prune, discover, verification_rows
from lpm.analysis.floor import fit_floor, integrated_noise_covariance
from lpm.analysis.hint import residual_hint
from lpm.analysis.refits import RefitJob, refit_all, run_refit
from lpm.analysis.rules import DEFAULT_RULES, DecisionRules, verification_errors
from lpm.analysis.selection import select
from lpm.cli import main
from lpm.fit.effect_fit import ROUND_OFF, candidate_seed
from lpm.fit.identify import identify
from lpm.fleet_run import converged as fleet_converged
from lpm.io.data import DEFAULT_IDENTIFICATION, DEFAULT_VERIFICATION, default_tests
from lpm.model.effects import EFFECTS
from lpm.model.registry import load_effects
from lpm.model.simulate import simulate
from lpm.model.vehicle import load_model
from lpm.synth import (
    Maxwell,
    Occupant,
    RateSensitivity,
    Unloading,
)
from metaheur.progress import SilentProgress
from tests.virtual import ENGINE, paper_series

SPEEDS = (15.5, 32.4, 48.3)
VERIFY = 29.9
OCCUPANTS = Occupant(mass_fraction=0.1, stiffness_npm=2.5e5, damping_nspm=2.5e3, slack_m=0.04)

USER_EFFECT = '''
from lpm import Effect, EffectParameter, Motion


class SeriesSpringDamper(Effect):
    """A spring and damper in series beside the structure, written by a user."""

    name = "series_spring_damper"
    description = "a user's Maxwell element"
    parameters = (
        EffectParameter("series_k_npm", "N/m", 0.0, 2e6, 0.0, 0.0, "spring"),
        EffectParameter("series_tau_s", "s", 1e-3, 0.2, 0.05, None, "relaxation time"),
    )
    states = ("series_force_n",)

    def motion(self, point):
        f = point.states["series_force_n"]
        k, tau = point.parameters["series_k_npm"], point.parameters["series_tau_s"]
        return Motion(body_force_n=-f, rates={"series_force_n": k * point.v - f / tau})
'''


def _series(root: Path, seed: int = 7, per_speed=None, **hidden) -> dict[float, str]:
    return paper_series(root, (*SPEEDS, VERIFY), seed, per_speed, **hidden)


def _run(series, **options):
    return discover([series[s] for s in SPEEDS], [series[VERIFY]], seed=0, **options)


def _assert_nested(steps):
    """Every candidate of every step ends no worse than the model it extends."""
    for step in steps:
        for c in step["candidates"]:
            assert c["objective"] <= c["base_objective"] * (1 + ROUND_OFF), c["effect"]


@pytest.fixture(scope="module")
def embedded(tmp_path_factory):
    out = tmp_path_factory.mktemp("embedded") / "out"
    assert main(["discover", "--out", str(out)]) == 0
    return out, json.loads((out / "discovery.json").read_text())


def test_embedded_series_reveals_unloading(embedded, capsys):
    out, doc = embedded
    assert doc["verdict"] == "explained"
    assert doc["effects"] == ["unloading_hysteresis"] and doc["effect"] == "unloading_hysteresis"
    assert doc["gap_after"] <= 0.3 * doc["gap_before"]
    assert doc["gap_after"] < doc["floor"]["margin"] * doc["floor"]["total"]
    assert doc["verification_after"][0]["E"] < doc["verification_before"][0]["E"]
    step, *later = doc["steps"]
    assert step["added"] == "unloading_hysteresis"
    assert step["control_objective"] is None and not step["control_adopted"]  # a first step
    assert step["gap_before"] >= step["gap_after"] >= doc["gap_after"]
    assert all(s["added"] is None for s in later)  # nothing is claimed after it
    names = {c["effect"] for c in step["candidates"]}
    # every library effect was tried, with either breakpoints, and the breakpoints at one crush
    assert names == {*EFFECTS, *(f"{e}@absolute_breakpoints" for e in EFFECTS)} | {
        "absolute_breakpoints"
    }
    for c in step["candidates"]:
        expected = (
            {"chosen"} if c["effect"] == "unloading_hysteresis" else {"less probable", "excluded"}
        )
        assert c["verdict"] in expected
        # Every exclusion says why, with its numbers; the compared ones were excluded by nothing.
        assert bool(c["reasons"]) == (c["verdict"] == "excluded")
        assert all(any(ch.isdigit() for ch in reason) for reason in c["reasons"])
    # The choice is separated from the model without it and every other extension.
    assert step["not_separable"] == ["unloading_hysteresis"]
    assert step["chosen_probability"] >= DEFAULT_RULES.decision_probability
    assert 0 < doc["confidence"] <= step["chosen_probability"]
    _assert_nested(doc["steps"])
    chosen = next(c for c in step["candidates"] if c["verdict"] == "chosen")
    assert chosen["parameters"]["unloading_factor"] == pytest.approx(6.0, rel=0.2)  # the truth
    assert chosen["parameters"]["unloading_share"] > 0.9  # the plastic unloading alone
    assert sum(row["share"] for row in doc["where"]["rows"]) == pytest.approx(1.0)
    # The (descriptive) signature: the baseline pulls on the wall after separation, the
    # measurement does not.
    for s in doc["signatures"].values():
        assert s["model_tension_after_separation_kn"] > 5
        assert s["measured_force_after_separation_share"] < 0.05
    model = load_model(out / "model.json")
    assert model.effect_names == ["unloading_hysteresis"]
    assert simulate(model, 40.0).summary().max_crush_m > 0.2
    for name in ("report.md", "force_crush_loops.png", "before_after_taurus_29.9.png"):
        assert (out / name).exists(), name
    report = (out / "report.md").read_text()
    assert "| 1 | unloading_hysteresis |" in report and "chosen" in report
    assert doc["unexplained"] is None


def test_rate_maxwell_and_occupants_are_not_found_on_hidden_unloading(embedded):
    _, doc = embedded
    step = doc["steps"][0]
    chosen = next(c for c in step["candidates"] if c["verdict"] == "chosen")
    for c in step["candidates"]:
        if c["effect"] in ("rate_sensitive_crush", "maxwell_element", "restrained_occupant"):
            assert c["verdict"] in ("less probable", "excluded")
            assert c["probability"] * DEFAULT_RULES.decision_odds < chosen["probability"]


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return _run(_series(tmp_path_factory.mktemp("clean")))


def test_clean_data_gives_none(clean):
    assert clean.verdict == "none" and clean.effects == [] and clean.effect == "none"
    assert clean.gap_after < DEFAULT_RULES.floor_margin * clean.floor.total
    # The truth plus noise: the floor is below the fit it bounds.
    assert clean.floor.total <= clean.gap_before
    assert clean.unexplained is None
    assert clean.model.effects == ()


@pytest.mark.slow
@pytest.mark.parametrize("seed", [3, 4])
def test_the_floor_is_below_the_fit_of_clean_series(tmp_path, seed):
    """The truth plus noise (other noise seeds than the clean fixture's): the floor, a minimum
    over refits of the baseline to its own continuous crash, is below the baseline's fit."""
    series = _series(tmp_path, seed=seed)
    baseline = identify([series[s] for s in SPEEDS], seed=0)
    floor = fit_floor(baseline)
    assert floor.total <= float(np.sum(baseline.problem.errors_of(baseline.model)))


def test_the_floor_is_below_the_fit_of_the_real_v10146(nhtsa_dir):
    """On a stiff real test the floor's refit starts far from where the model fits its own
    continuous crash (measured: Etot 0.13 there, the baseline 2.5e-4); it still ends below the
    baseline, so a verdict none is reached with the baseline within the floor's margin."""
    result = discover([str(nhtsa_dir / "v10146")], seed=0)
    assert result.floor.total < result.gap_before < DEFAULT_RULES.floor_margin * result.floor.total
    assert result.verdict == "none"
    assert not any("no lower reference" in note for note in result.notes)


def test_a_mis_zeroed_series_gives_none_once_the_offset_is_removed(tmp_path):
    result = _run(_series(tmp_path, offset_g=0.5))
    assert result.verdict == "none" and result.effects == []
    assert all(data.done.offset for data in result.baseline.identification)


def test_a_user_effect_from_a_file_is_found_and_its_model_simulated(tmp_path, capsys):
    series = _series(tmp_path, maxwell=Maxwell(stiffness_npm=4e5, relaxation_s=0.03))
    effects = tmp_path / "my_effects.py"
    effects.write_text(USER_EFFECT)
    out = tmp_path / "out"
    argv = ["discover", *(series[s] for s in SPEEDS), "--verify", series[VERIFY]]
    argv += ["--out", str(out), "--effects-from", str(effects)]
    assert main([*argv, "--effects", "series_spring_damper", "second_mass"]) == 0
    doc = json.loads((out / "discovery.json").read_text())
    assert doc["effects"] == ["series_spring_damper"] and doc["verdict"] == "explained"
    assert {c["effect"] for c in doc["steps"][0]["candidates"]} == {
        "series_spring_damper",
        "second_mass",
        "absolute_breakpoints",
        "series_spring_damper@absolute_breakpoints",
        "second_mass@absolute_breakpoints",
    }
    _assert_nested(doc["steps"])
    found = doc["final_effect_parameters"]
    assert found["series_k_npm"] == pytest.approx(4e5, rel=0.2)
    assert found["series_tau_s"] == pytest.approx(0.03, rel=0.3)
    # model.json -> simulate: it names the file it needs, and runs with it.
    simulate_argv = ["simulate", str(out / "model.json"), "--v0", "40", "--out"]
    assert main([*simulate_argv, str(tmp_path / "a.csv")]) == 2
    assert f"pass --effects-from {effects.resolve()}" in capsys.readouterr().err
    assert main([*simulate_argv, str(tmp_path / "b.csv"), "--effects-from", str(effects)]) == 0
    model = load_model(out / "model.json", tuple(load_effects(effects)))
    assert model.effect_parameters == found
    simulated = pd.read_csv(tmp_path / "b.csv")["displacement [m]"].to_numpy()
    assert np.allclose(simulated, simulate(model, 40.0).displacement_m, atol=1e-9)


def test_bad_effect_files_are_one_line_errors(tmp_path, capsys):
    out = tmp_path / "out"
    broken = tmp_path / "broken.py"
    broken.write_text("raise RuntimeError('no')\n")
    empty = tmp_path / "empty.py"
    empty.write_text("x = 1\n")
    for path, message in (
        (broken, "RuntimeError: no"),
        (empty, "no subclass"),
        (tmp_path / "gone.py", "no such file"),
    ):
        assert main(["discover", "--out", str(out), "--effects-from", str(path)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("lpm: error: --effects-from") and message in err
        assert len(err.strip().splitlines()) == 1
    assert main(["discover", "--out", str(out), "--effects", "nothing_such"]) == 2
    assert "unknown effect(s) nothing_such" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_two_hidden_effects_are_found_in_turn(tmp_path):
    """Step 1 adds the engine in a wrong basin (measured: fraction 0.42, gap 0.206 m, 6.5 times
    the floor left, inside the margin); the search goes on while the fit is above its floor,
    and step 2 spreads the engine's parameters afresh with the unloading's and finds both near
    the truth (measured: 0.05 times the floor left)."""
    result = _run(_series(tmp_path, unloading=Unloading(5.0), second_mass=ENGINE))
    assert result.verdict == "explained"
    assert sorted(result.effects) == ["second_mass", "unloading_hysteresis"]
    assert len(result.steps) == 2
    assert result.steps[1].gap_before == result.steps[0].gap_after
    # Step 2's control refits the engine alone from step 1's model: never worse than it.
    assert result.steps[0].control_objective is None
    assert result.steps[1].control_objective <= result.steps[0].gap_after * (1 + ROUND_OFF)
    assert result.gap_after < DEFAULT_RULES.floor_margin * result.floor.total
    found = result.model.effect_parameters
    assert found["gap_m"] == pytest.approx(ENGINE.gap_m, rel=0.15)
    assert found["engine_fraction"] == pytest.approx(ENGINE.mass_fraction, rel=0.2)
    assert found["unloading_share"] > 0.9
    for c in result.candidates:  # nested: none ends worse than the model it extends
        assert c.objective <= c.base_objective * (1 + ROUND_OFF), c.effect


@pytest.mark.slow
def test_a_misreported_speed_is_unexplained_and_located(tmp_path):
    """The 32.4 km/h test's header says 35 km/h. Measured (session 8): an engine is added and
    the identification tests are fitted to 6.8 times the floor, inside the margin, but the
    verification crash's measured maximum crush (228 mm) lies outside the final model's 95 %
    band (235-270 mm): unexplained, located in the verification crash."""
    result = _run(_series(tmp_path, per_speed={32.4: {"reported_speed_kmh": 35.0}}))
    assert result.verdict == "unexplained"
    block = result.unexplained
    assert block["gap"] == result.gap_after
    (outside,) = block["verification_mispredicted"]
    verification = result.baseline.verification[0]
    assert outside["test"] == verification.name and outside["outside_band"]
    low, high = outside["band_m"]
    assert not low <= outside["measured_max_crush_m"] <= high
    # The measured crush is the verification record's own maximum displacement.
    assert outside["measured_max_crush_m"] == pytest.approx(
        float(np.max(verification.done.native.displacement_m)), rel=1e-3
    )
    # Where: the worst phase of a crash the model gets wrong, a window inside its record.
    if block["times_floor"] < DEFAULT_RULES.floor_margin:
        assert block["test"] == verification.name and block["located_in"] == "verification"
    data = next(
        d
        for d in result.baseline.identification + result.baseline.verification
        if d.name == block["test"]
    )
    assert 0 <= block["time_window_s"][0] <= block["time_window_s"][1]
    assert block["time_window_s"][1] <= data.done.pulse.time_s[-1]
    assert block["hint_terms"] and 0 <= block["hint_r2"] <= 1


@pytest.mark.slow
def test_a_speed_misreported_by_eleven_percent_is_unexplained(tmp_path):
    """The 32.4 km/h test's header says 36 km/h (an outside tester's case, here with other
    noise): whatever is added, the final model must not explain the data."""
    result = _run(_series(tmp_path, per_speed={32.4: {"reported_speed_kmh": 36.0}}))
    assert result.verdict == "unexplained"
    assert result.unexplained["gap"] == result.gap_after


# Known failures (docs/decisions/breakpoints.md): lpm.synth's car is in neither breakpoint rule's
# family (its breakpoints scale with the paper's Cest, not with its own crushes), and on its
# hidden second mass the first step's second mass with breakpoints at one crush fits best
# (Etot 2.1e-4 against 7.9e-4 with the paper's), then a Maxwell element is added; the Maxwell
# series' stiffness comes out 4.69e5 against 4e5.
BREAKPOINTS_MISS = (
    "lpm.synth's car is in neither breakpoint family: the wrong one wins with the effect"
)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("hidden", "name", "truth"),
    [
        pytest.param(
            {"maxwell": Maxwell(stiffness_npm=4e5, relaxation_s=0.03)},
            "maxwell_element",
            {"maxwell_stiffness_npm": (4e5, 0.15)},
            marks=pytest.mark.xfail(strict=True, reason=BREAKPOINTS_MISS),
        ),
        pytest.param(
            {"second_mass": ENGINE},
            "second_mass",
            {"gap_m": (ENGINE.gap_m, 0.15)},
            marks=pytest.mark.xfail(strict=True, reason=BREAKPOINTS_MISS),
        ),
        # The synthesiser's belt is a spring and damper, the model's restraint a Hunt-Crossley
        # contact: only the occupants' mass is compared (measured: 0.115).
        pytest.param(
            {"occupant": OCCUPANTS},
            "restrained_occupant",
            {"occupant_fraction": (0.1, 0.25)},
            marks=pytest.mark.xfail(
                strict=True, reason="ambiguous since the breakpoint candidates (not diagnosed)"
            ),
        ),
    ],
)
def test_a_hidden_effect_is_explained(tmp_path, hidden, name, truth):
    """Named, in its true basin, and what is left within the floor's margin. On the Maxwell
    series the engine's refit is a mass moving inside the car (measured: gap 1.0 m, a 1 Hz
    mount, Etot below the Maxwell element's): excluded for it, not for its fit."""
    result = _run(_series(tmp_path, **hidden))
    assert result.verdict == "explained" and result.effects == [name]
    assert result.gap_after < DEFAULT_RULES.floor_margin * result.floor.total
    for parameter, (value, rel) in truth.items():
        assert result.model.effect_parameters[parameter] == pytest.approx(value, rel=rel)
    if name == "maxwell_element":
        # An engine that fits better than the Maxwell element is refused for its mechanism.
        (engine,) = [c for c in result.steps[0].candidates if c.effect == "second_mass"]
        (chosen,) = [c for c in result.steps[0].candidates if c.verdict == "chosen"]
        assert engine.verdict in ("excluded", "less probable")
        if engine.objective < chosen.objective:
            assert engine.verdict == "excluded"
            assert any("does not meet the barrier" in reason for reason in engine.reasons)


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="since the identification's bounds come from the energy balance (issue 13) the "
    "paper's model alone fits this series to Etot 1.68e-4, 2.05 times the floor (8.2e-5; it was "
    "1.6e-3 in Table 1's box), inside the 8x margin: the verdict is none (measured with the "
    "trapezoidal integration of preprocessing)",
)
def test_a_hidden_rate_sensitive_crush_is_explained(tmp_path):
    """Its refit meets every rule; a Maxwell element, also a force of the crush velocity
    during loading, fits as well on these series (measured: Etot 1.2e-4 and 1.4e-4 from 1.6e-3)
    and may be the one added for predicting the verification crash better."""
    result = _run(_series(tmp_path, rate_sensitivity=RateSensitivity(gain=0.4, exponent_q=5.0)))
    assert result.verdict == "explained"
    assert result.effects[0] in ("rate_sensitive_crush", "maxwell_element")
    (rate,) = [c for c in result.steps[0].candidates if c.effect == "rate_sensitive_crush"]
    assert all(reason.startswith("as good a fit") for reason in rate.reasons), rate.reasons
    assert rate.parameters["rate_gain"] > 0.05


def test_the_hint_finds_a_force_that_is_a_term_of_its_library(clean):
    """A residual force that is one term of the library, added to every identification test,
    is named by the sparse regression with most of the share and its coefficient."""
    baseline = clean.baseline
    model = baseline.model
    before = residual_hint(baseline, model)
    added = []
    for data in baseline.identification:
        measured = data.done.pulse
        force = 1e6 * measured.displacement_m * (measured.velocity_mps < 0)
        measured.acceleration_mps2[:] -= force / model.mass_kg
        added.append((measured, force))
    try:
        after = residual_hint(baseline, model)
    finally:
        for measured, force in added:
            measured.acceleration_mps2[:] += force / model.mass_kg
    assert after["terms"][0]["term"] == "x [v < 0]", after["terms"]
    assert after["terms"][0]["coefficient"] == pytest.approx(1e6, rel=0.25)
    assert after["r2"] > before["r2"]


def test_twice_integrated_noise_covariance_matches_monte_carlo():
    h, sigma, n = 1e-3, 2.0, 200
    rng = np.random.default_rng(5)
    noise = rng.normal(0.0, sigma, (4000, n))
    velocity = np.cumsum(noise, axis=1) * h
    displacement = np.cumsum(velocity, axis=1) * h  # x(t_k), t_k = (k + 1) h
    time_s = (np.arange(n) + 1) * h
    expected = integrated_noise_covariance(time_s, sigma**2 * h)
    picks = slice(39, n, 40)  # from 40 steps on, where the sums approximate the integrals
    sampled = np.cov(displacement[:, picks].T)
    assert np.allclose(sampled, expected[picks, picks], rtol=0.1, atol=0)
    assert np.allclose(np.diag(expected), sigma**2 * h * time_s**3 / 3)


def test_a_floor_above_the_baseline_is_a_warning_on_the_verdict(clean):
    """On the clean series the floor lies below the baseline: no warning. Were the floor's
    refit to end above the baseline (an outside tester's clean car did, 3.6 times), a verdict
    none would rest on nothing: discovery.json's ``warnings`` says so, after the
    identification's own warnings (an outside tester's mis-zeroed sensors were warned of by
    identify and not by discover)."""
    own = clean.baseline.warnings
    assert clean.floor.total < clean.gap_before
    assert clean.to_dict()["warnings"] == own
    unsupported = replace(clean, floor=replace(clean.floor, scheme=3.6 * clean.gap_before))
    *first, warning = unsupported.to_dict()["warnings"]
    assert first == own
    assert "exceeds the baseline's Etot" in warning and "verdict none" in warning
    mis_zeroed = replace(clean, baseline=replace(clean.baseline, warnings=["t1: mis-zeroed"]))
    assert mis_zeroed.to_dict()["warnings"][0] == "t1: mis-zeroed"


def test_an_effect_is_claimed_only_at_the_decision_odds():
    """A step keeps its current model unless an extension is at least the decision odds (20)
    times as probable as it; the models within the odds of the one selected, either way, are
    not separable from it (the choice is then ambiguous)."""
    odds = DEFAULT_RULES.decision_odds
    # 0.8 / 0.1 = 8 < 20: nothing claimed; the extension is not separable from the model kept.
    assert select({"none": 0.1, "a": 0.8, "b": 0.1}, "none", odds) == ("none", ["none", "a", "b"])
    # 0.95 / 0.04 > 20 and 0.95 / 0.01 > 20: a claimed, separated from the rest.
    assert select({"none": 0.04, "a": 0.95, "b": 0.01}, "none", odds) == ("a", ["a"])
    # a is claimed against none, but b is within the odds of a: ambiguous between a and b.
    assert select({"none": 0.001, "a": 0.6, "b": 0.399}, "none", odds) == ("a", ["a", "b"])
    # The current model most probable: kept.
    assert select({"none": 0.9, "a": 0.1}, "none", odds) == ("none", ["none", "a"])
    assert DEFAULT_RULES.decision_probability == pytest.approx(20 / 21)


def test_refits_in_threads_are_the_refits_alone(clean):
    """In one process the refits run over threads, each with its own solvers and compiled
    buffers: every result is the one the refit gets run by itself."""
    baseline = clean.baseline
    jobs = [
        RefitJob(
            name,
            baseline.problem,
            baseline.model,
            (EFFECTS[name],),
            candidate_seed(0, 1, name),
            1,
        )
        for name in ("maxwell_element", "unloading_hysteresis")
    ]
    ledger = []
    threaded = refit_all(jobs, 1, SilentProgress(), ledger)
    assert sorted(fit.objective for fit in ledger) == sorted(f.objective for f in threaded.values())
    for job in jobs:
        alone = run_refit(job)
        assert threaded[job.name].objective == alone.objective
        assert np.array_equal(threaded[job.name].model.values, alone.model.values)


def test_an_effect_that_adds_nothing_is_removed_at_the_end(clean):
    """Backward elimination: the clean series' model with two library effects at their neutral
    values (the model without them exactly) keeps one of them at most; the one removed is
    refitted without loss, and says which rules the model with it failed."""
    baseline = clean.baseline
    effects = (EFFECTS["unloading_hysteresis"], EFFECTS["rate_sensitive_crush"])
    neutral = {k: v for e in effects for k, v in e.neutral().items()}
    model = baseline.model.with_effects(effects, neutral)
    gap = float(np.sum(baseline.problem.errors_of(model)))
    assert gap == pytest.approx(clean.gap_before, rel=1e-9)  # neutral: the baseline exactly
    pruned, left, removed = _prune(
        baseline.problem, model, gap, clean.floor, baseline, 0, 1, False, [], DEFAULT_RULES
    )
    assert len(removed) == 1 and len(pruned.effects) == 1
    (entry,) = removed
    assert entry["effect"] not in pruned.effect_names
    assert entry["gap_before"] == gap and left == entry["gap_after"] <= gap * (1 + ROUND_OFF)
    assert any("times as probable as without it" in reason for reason in entry["reasons"])


def test_a_verification_crash_missed_by_centimetres_is_mispredicted(clean):
    """The clean series' model predicts its verification crash to millimetres: not
    mispredicted, no warning. The same model with its springs at half their heights misses it
    by centimetres (its E computed by simulation, not set): mispredicted by its record, with
    the rms miss of E; a miss the verdict allows (the refusal raised past it) is a warning
    naming the test, E and the rms miss."""
    assert DEFAULT_RULES.mispredicted(clean.baseline, clean.model) == []
    assert not [w for w in clean.warnings if "rms" in w]
    theta = clean.model.theta.copy()
    theta[0:4] *= 0.5
    softer = clean.model.with_theta(theta)
    soft = replace(
        clean, model=softer, verification_after=verification_rows(clean.baseline, softer)
    )
    (error,) = verification_errors(clean.baseline, soft.model)
    assert error > 1000 * DEFAULT_RULES.verification_refusal_rms_m**2
    (entry,) = DEFAULT_RULES.mispredicted(clean.baseline, soft.model)
    assert entry["rms_miss_m"] == pytest.approx(np.sqrt(error / 1000), rel=1e-12)
    assert "mm rms, more than 20 mm" in DEFAULT_RULES.mispredicted_text(entry)
    assert not [w for w in soft.warnings if "rms" in w]
    lenient = replace(soft, rules=DecisionRules(verification_refusal_rms_m=1.0))
    (warning,) = [w for w in lenient.warnings if "rms" in w]
    name = clean.baseline.verification[0].name
    assert warning.startswith(f"the final model predicts {name} with E {error:.3g}")


@pytest.mark.parametrize("series", ["embedded", "virtual"])
def test_the_baseline_is_what_identify_returns(tmp_path, series):
    """Discover starts from identify's own answer on the same tests, seed and options: the
    same Etot, the same model, the same warnings and the same convergence."""
    if series == "embedded":
        identification = [str(p) for p in default_tests(DEFAULT_IDENTIFICATION)]
        verification = [str(p) for p in default_tests(DEFAULT_VERIFICATION)]
    else:
        made = _series(tmp_path, seed=3, unloading=Unloading(6.0))
        identification, verification = [made[s] for s in SPEEDS], [made[VERIFY]]
    found = discover(identification, verification, seed=4, epochs=40, starts=1, max_steps=0)
    alone = identify(identification, verification, seed=4, epochs=40, starts=1)
    etot = float(np.sum(alone.per_test_errors()))
    assert float(np.sum(found.baseline.per_test_errors())) == pytest.approx(etot, rel=1e-9)
    assert found.gap_before == pytest.approx(etot, rel=1e-9)
    assert np.array_equal(found.baseline.model.values, alone.model.values)
    assert found.baseline.model.integrator == alone.model.integrator == "averaged"
    assert found.baseline.warnings == alone.warnings
    assert fleet_converged(found.baseline) == fleet_converged(alone)
    assert found.steps == [] and found.refits == []
