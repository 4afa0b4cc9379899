"""Cest identified at the identification speeds (``--cest identified``).

The series is the paper's car (``lpm.synth``) at 15.5, 32.4 and 48.3 km/h, recorded at 5 kHz
for 0.15 s, clean: a car of the model's own family whose crashes reach 0.935-0.985 of its own
Cest, so that with Cest held at the measured crushes the breakpoints at the three speeds cannot
all be matched.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from lpm.analysis.discover import discover
from lpm.analysis.floor import fit_floor
from lpm.analysis.rules import DEFAULT_RULES
from lpm.cli import main
from lpm.fit.identify import CEST_RANGE, IdentificationResult, identify
from lpm.fit.local_stage import default_options
from lpm.fit.residuals import Residuals
from lpm.model.parameters import PAPER_CEST
from lpm.synth import Unloading
from tests.virtual import ENGINE, fast_series, paper_series

SPEEDS_KMH = (15.5, 32.4, 48.3)
VERIFICATION_KMH = 29.9


def _series(root, seed: int, **hidden) -> list[str]:
    return fast_series(root, (*SPEEDS_KMH, VERIFICATION_KMH), seed, **hidden)


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return _series(tmp_path_factory.mktemp("clean"), seed=261)


@pytest.fixture(scope="module")
def identified(clean):
    return identify(clean[:3], clean[3:], seed=0, cest="identified")


def test_the_cest_columns_of_the_jacobian_are_its_derivatives(identified):
    """Each refined Cest value's Jacobian column against central differences of the residuals;
    a test sees only the Cest of its own speed."""
    problem = identified.problem
    assert problem.cest_speeds_kmh == SPEEDS_KMH
    residuals = Residuals(problem.template, problem.measurements, "smooth", problem.cest_speeds_kmh)
    vector = problem.vector_of(identified.model)
    eps = 3e-4
    _, jacobian = residuals(vector, eps)
    lengths = np.cumsum([0] + [m.displacement_m.size for m in problem.measurements])
    for j, speed in enumerate(problem.cest_speeds_kmh):
        column = problem.n_model + j
        step = 1e-6
        up, down = vector.copy(), vector.copy()
        up[column] += step
        down[column] -= step
        difference = (residuals.residuals(up, eps) - residuals.residuals(down, eps)) / (2 * step)
        assert jacobian[:, column] == pytest.approx(difference, rel=1e-4, abs=1e-6)
        for t, meas in enumerate(problem.measurements):
            rows = slice(lengths[t], lengths[t + 1])
            if meas.impact_speed_kmh != speed:
                assert not np.any(jacobian[rows, column])
            else:
                assert np.abs(jacobian[rows, column]).max() > 0


def test_the_cest_prior_finds_the_cars_own_cest(clean, identified):
    """The paper's car reaches 0.935-0.985 of its own Cest, and the data cannot tell how far
    beyond the crashes the curves end: without the Cest prior every local run ended with
    Cest 38-40 % above the car's; with it (the averaged scheme's default) within 10 %, every
    run converged, at no higher Etot (measured: 4.9e-6 against 8.5e-6)."""
    truth = [float(PAPER_CEST(v)) for v in SPEEDS_KMH]
    problem = identified.problem
    found = identified.local_result.best.values[problem.n_model :]
    assert found == pytest.approx(truth, rel=0.10)
    assert all(run.converged for run in identified.local_result.runs)
    options = replace(default_options("averaged"), cest_prior_mm=None)
    without = identify(clean[:3], clean[3:], seed=0, cest="identified", local_options=options)
    unfixed = without.local_result.best.values[problem.n_model :]
    assert np.min(np.asarray(unfixed) / truth) > 1.2
    assert np.sum(identified.per_test_errors()) <= np.sum(without.per_test_errors())


def test_identified_cest_brings_the_synthesisers_car_into_the_family(clean, identified):
    """Held at the measured crushes, the answer leaves more than ten times its floor (what the
    scheme, filter and noise leave); identified, within the floor's margin."""
    held = identify(clean[:3], clean[3:], seed=0)
    held_ratio = float(np.sum(held.per_test_errors())) / fit_floor(held).total
    ratio = float(np.sum(identified.per_test_errors())) / fit_floor(identified).total
    assert held_ratio > 10.0
    assert ratio < 2.0


def _engine_series(root) -> list[str]:
    """The paper's car with an engine (:data:`tests.virtual.ENGINE`), identification tests
    first, then the verification test."""
    return list(paper_series(root, (*SPEEDS_KMH, VERIFICATION_KMH), second_mass=ENGINE).values())


@pytest.mark.slow
def test_discover_with_identified_cest_names_a_hidden_engine(tmp_path):
    """The second mass is chosen first and kept; an unloading added after it (not separable
    from a Maxwell element) is removed by the backward elimination, so its step's ambiguity
    does not make the verdict."""
    series = _engine_series(tmp_path)
    result = discover(series[:3], series[3:], seed=0, workers=1, cest="identified")
    assert result.verdict == "explained" and result.effects == ["second_mass"]
    assert result.model.effect_parameters["gap_m"] == pytest.approx(0.12, rel=0.15)
    assert result.model.effect_parameters["engine_fraction"] == pytest.approx(0.2, rel=0.15)


def test_the_floor_with_cest_identified_is_the_schemes_as_with_it_held(tmp_path):
    """The scheme's floor is what the model's scheme leaves on a crash the model describes: of
    the same car it is of the same size whether Cest is identified or held (here within three
    times; measured 2.5). With Cest free in the floor's refit it had stopped early along the
    direction Cest adds, at 28 times."""
    paths = _engine_series(tmp_path)[:3]
    held, refined = (fit_floor(identify(paths, seed=0, cest=c)) for c in ("measured", "identified"))
    assert refined.scheme < 3.0 * held.scheme


def test_the_answers_cest_passes_through_the_identified_values(identified):
    """Within its bounds (at least the measured crush, at most CEST_RANGE's upper multiple),
    non-decreasing with speed, and the answer's curve through them; the note says them, and
    the result records the rule and the speeds, also read back from its dict."""
    problem = identified.problem
    assert problem.cest_speeds_kmh == SPEEDS_KMH
    found = identified.local_result.best.values[problem.n_model :]
    measured = [problem.template.cest(v) for v in SPEEDS_KMH]
    for value, crush in zip(found, measured, strict=True):
        assert CEST_RANGE[0] * crush - 1e-9 <= value <= CEST_RANGE[1] * crush + 1e-9
    assert np.all(np.diff(found) >= -1e-9)
    assert identified.model.cest(np.array(SPEEDS_KMH)) == pytest.approx(found, abs=1e-7)
    assert "identified" in identified.cest_note
    assert f"{1e3 * found[0]:.1f} mm at 15.5 km/h" in identified.cest_note
    cest = IdentificationResult.from_dict(identified.to_dict()).answer_dict()["cest"]
    assert cest["rule"] == "identified" and cest["identified_at_kmh"] == list(SPEEDS_KMH)


def test_the_global_stage_alone_says_it_held_cest(clean):
    """--stage global holds Cest at the curve through the measured crushes: the note says so,
    no identified value is listed, and the held values are not warned of as on their bounds."""
    result = identify(clean[:3], seed=0, stage="global", epochs=5, cest="identified")
    assert "held there" in result.cest_note and "then identified" not in result.cest_note
    assert result.cest_rule == "identified" and result.cest_identified_at_kmh == ()
    assert not any("cest_" in warning for warning in result.warnings)
    measured = [result.problem.template.cest(v) for v in SPEEDS_KMH]
    assert result.model.cest(np.array(SPEEDS_KMH)) == pytest.approx(measured, abs=1e-9)


def test_the_cli_option_identifies_cest_and_the_model_keeps_it(clean, identified, tmp_path):
    out = tmp_path / "out"
    assert main(["identify", *clean[:3], "--cest", "identified", "--out", str(out)]) == 0
    document = json.loads((out / "result.json").read_text(encoding="utf-8"))
    saved = json.loads((out / "model.json").read_text(encoding="utf-8"))
    assert "identified" in document["cest"]["note"]
    cest = identified.model.cest
    assert saved["cest"]["a"] == pytest.approx(cest.a, rel=1e-9)
    assert saved["cest"]["c"] == pytest.approx(cest.c, rel=1e-9)


@pytest.mark.slow
def test_discover_with_identified_cest_claims_nothing_on_the_clean_series(clean):
    found = discover(clean[:3], clean[3:], seed=0, cest="identified")
    assert found.verdict == "none" and not found.model.effects


@pytest.mark.slow
def test_discover_with_identified_cest_is_sure_of_a_hidden_unloading(tmp_path):
    paths = _series(tmp_path, seed=262, unloading=Unloading(stiffness_factor=5.0))
    found = discover(paths[:3], paths[3:], seed=0, cest="identified")
    assert found.verdict == "explained"
    assert [e.name for e in found.model.effects] == ["unloading_hysteresis"]
    assert found.confidence >= DEFAULT_RULES.decision_probability
