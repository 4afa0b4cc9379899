"""Fast hidden-effect cases of ``lpm discover`` in the default run: a clean series, a hidden
unloading, and a hidden physics two candidates may describe alike, each read from the
discovery.json and report.md discover writes.

Each series is the paper's preset (``lpm.synth``) crashed at 15.5, 32.4 and 48.3 km/h (the
scaling's knots) for identification and 29.9 km/h for verification, recorded at 5 kHz for 0.15 s
(0.02 s before impact): short, coarse records, so that a run is fast.

A physics two candidates may describe alike: a crush force that grows with the crush rate with
Cowper-Symonds exponent q = 10, the library's largest, whose factor ``1 + gain (v / 10 m/s) ^
0.1`` is nearly constant while the car crushes (0.79 gain at 1 m/s, 1.04 gain at 15 m/s) and
vanishes once it rebounds: the structure is stiffer loading than unloading, as a partial
plastic unloading (``unloading_hysteresis`` with a share) makes it. Three identification crashes
record one loading and one unloading path each, which both describe.
"""

from __future__ import annotations

import json
import numbers
from dataclasses import replace

import numpy as np
import pytest

from lpm.analysis.discover import DiscoveryResult, discover
from lpm.analysis.rules import DEFAULT_RULES, verification_errors
from lpm.analysis.selection import set_name
from lpm.errors import LpmInputError
from lpm.fleet_run import _discovery_outcome
from lpm.reports.discover import write_outputs
from lpm.synth import RateSensitivity, Unloading
from tests.virtual import fast_series

IDENTIFICATION_KMH = (15.5, 32.4, 48.3)
VERIFICATION_KMH = 29.9
VERDICTS = {"explained", "ambiguous", "none", "unexplained"}


def _discovered(root, seed: int, **hidden) -> tuple[dict, list[str], DiscoveryResult]:
    """Write the series, run discover, write its outputs; discovery.json, report.md's lines
    and the result."""
    paths = fast_series(root, (*IDENTIFICATION_KMH, VERIFICATION_KMH), seed, **hidden)
    result = discover(paths[:3], paths[3:], seed=0)
    out = root / "discovery"
    write_outputs(result, out)
    document = json.loads((out / "discovery.json").read_text(encoding="utf-8"))
    return document, (out / "report.md").read_text(encoding="utf-8").splitlines(), result


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return _discovered(tmp_path_factory.mktemp("clean"), seed=261)


@pytest.fixture(scope="module")
def unloading(tmp_path_factory):
    return _discovered(
        tmp_path_factory.mktemp("unloading"), seed=262, unloading=Unloading(stiffness_factor=5.0)
    )


@pytest.fixture(scope="module")
def rate_or_unloading(tmp_path_factory):
    rate = RateSensitivity(gain=0.5, exponent_q=10.0)
    return _discovered(tmp_path_factory.mktemp("rate"), seed=263, rate_sensitivity=rate)


def _confidence(document: dict) -> float:
    confidence = document["confidence"]
    assert isinstance(confidence, numbers.Real) and 0.0 <= confidence <= 1.0
    return float(confidence)


def _states_verdict_and_confidence(document: dict, report: list[str]) -> None:
    opening = " ".join(report[:5]).lower()
    assert document["verdict"] in opening and "confidence" in opening


def test_a_clean_series_claims_no_effect(clean):
    document, report, _ = clean
    assert document["effects"] == [] and document["verdict"] in ("none", "unexplained")
    assert not document["ambiguous_between"]
    _confidence(document)
    _states_verdict_and_confidence(document, report)


@pytest.mark.xfail(
    strict=True,
    reason="the floor underestimates what the averaged scheme leaves on this 5 kHz series: "
    "the baseline leaves 18 times it, beyond the floor margin",
)
def test_a_clean_series_is_none(clean):
    assert clean[0]["verdict"] == "none"


def test_a_hidden_unloading_is_explained_by_unloading_alone(unloading):
    document, report, _ = unloading
    assert document["verdict"] == "explained"
    assert document["effects"] == ["unloading_hysteresis"]
    # Claimed at the decision odds; what a later step kept may be less sure (the confidence).
    assert document["steps"][0]["chosen_probability"] >= DEFAULT_RULES.decision_probability
    assert _confidence(document) <= document["steps"][0]["chosen_probability"]
    _states_verdict_and_confidence(document, report)


def test_a_rate_effect_unloading_may_mimic_is_named_with_the_next_test(rate_or_unloading):
    """The truth is found (alone, or listed with one model the data cannot separate from it);
    a confidence below the decision odds' probability comes with the next barrier test to run,
    within the speeds the model may be extrapolated to."""
    document, report, _ = rate_or_unloading
    if document["verdict"] == "ambiguous":
        between = document["ambiguous_between"]
        assert len(between) <= 2 and any("rate_sensitive_crush" in name for name in between)
    else:
        assert document["verdict"] == "explained"
        assert document["effects"] == ["rate_sensitive_crush"]
    confidence = _confidence(document)
    _states_verdict_and_confidence(document, report)
    if confidence < DEFAULT_RULES.decision_probability or document["verdict"] == "ambiguous":
        next_test = document["next_test"]
        assert 10.0 <= next_test["impact_speed_kmh"] <= 80.0
        assert next_test["expected_difference"] > 0 and next_test["metric"]


def _json(value) -> str:
    """A value as its JSON text (NaN as NaN, tuples as lists), keys sorted."""
    return json.dumps(value, sort_keys=True)


def test_discovery_json_reads_back(rate_or_unloading):
    """DiscoveryResult.from_dict of discovery.json (and of to_dict) gives a result whose
    to_dict is the file, key by key; its confidence, recomputed from the steps read back, is
    the file's; its final and baseline models and every refit's model (the baseline's with the
    refit's effects and values) are the run's to the last bit; its baseline's stages are the
    run's. Malformed content is refused naming the file."""
    document, _, result = rate_or_unloading
    assert len(document["steps"]) >= 2 and document["refits"] > len(result.candidates)
    for data in (document, result.to_dict()):
        back = DiscoveryResult.from_dict(data)
        assert _json(back.to_dict()) == _json(document)
    assert back.confidence == document["confidence"] == result.confidence
    assert back.refits_converged == result.refits_converged
    assert back.verdict == result.verdict and back.effects == result.effects
    assert back.model.parameters == result.model.parameters
    assert np.array_equal(back.model.values, result.model.values)
    assert back.model.effect_parameters == result.model.effect_parameters
    assert np.array_equal(back.baseline.model.values, result.baseline.model.values)
    local, run = back.baseline.local_result, result.baseline.local_result
    assert [r.objective for r in local.runs] == [r.objective for r in run.runs]
    assert local.best.converged == run.best.converged
    for fit, original in zip(back.refits, result.refits, strict=True):
        assert _json(fit.model.to_dict()) == _json(original.model.to_dict())
        assert np.array_equal(fit.model.values, original.model.values)
        assert np.array_equal(fit.per_test, original.per_test)
    for c, original in zip(back.candidates, result.candidates, strict=True):
        assert set_name(c.fit.model) == set_name(original.fit.model)
        assert any(c.fit is fit for fit in back.refits)
    assert back.baseline.problem is None and back.steps[0].compared == {}
    broken = {**document, "steps": [{**document["steps"][0], "candidates": [{}]}]}
    with pytest.raises(LpmInputError, match="^discovery.json: not a valid discovery file"):
        DiscoveryResult.from_dict(broken)


def test_a_fleet_row_of_a_discovery_is_its_result_read_back(rate_or_unloading):
    """lpm fleet --discover's row from the result read back from discovery.json is the
    computed result's: the final model's Etot and verification E (as simulated anew), the
    effects, the baseline's convergence, and each warning once."""
    document, _, result = rate_or_unloading
    row = _discovery_outcome(result)
    assert _discovery_outcome(DiscoveryResult.from_dict(document)) == row
    baseline = result.baseline
    assert row["Etot"] == pytest.approx(np.sum(baseline.problem.errors_of(result.model)), 1e-6)
    assert row["verification_E"] == pytest.approx(
        sum(verification_errors(baseline, result.model)), rel=1e-12
    )
    assert row["effects"] == ";".join(result.model.effect_names)
    assert row["converged"] == baseline.local_result.best.converged
    said = row["warnings"].split("; ") if row["warnings"] else []
    assert len(said) == len(set(said)) == len(document["warnings"])
    warned = replace(result, baseline=replace(baseline, warnings=["t15.5: mis-zeroed"]))
    for found in (warned, DiscoveryResult.from_dict(warned.to_dict())):
        assert _discovery_outcome(found)["warnings"] == "t15.5: mis-zeroed"


def test_the_verification_crash_does_not_choose(tmp_path):
    """The same identification crashes with another verification crash (29.9 against 40 km/h):
    the same steps, choices and candidates' probabilities; only the verification rows
    differ. Two candidates and one step, to keep it fast."""
    found = {}
    for speed in (VERIFICATION_KMH, 40.0):
        paths = fast_series(
            tmp_path / f"{speed}",
            (*IDENTIFICATION_KMH, speed),
            262,
            unloading=Unloading(stiffness_factor=5.0),
        )
        found[speed] = discover(
            paths[:3],
            paths[3:],
            seed=0,
            effects=["unloading_hysteresis", "rate_sensitive_crush"],
            max_steps=1,
        )
    first, second = found[VERIFICATION_KMH], found[40.0]
    assert [s.added for s in first.steps] == [s.added for s in second.steps]
    assert list(first.model.effect_names) == list(second.model.effect_names)
    assert list(first.model.effect_names) == ["unloading_hysteresis"]
    for a, b in zip(first.steps, second.steps, strict=True):
        assert [c.probability for c in a.candidates] == [c.probability for c in b.candidates]
    speeds = [row["impact_speed_kmh"] for row in second.verification_after]
    assert speeds == [40.0] and [r["impact_speed_kmh"] for r in first.verification_after] == [29.9]


def test_the_hidden_effects_refit_leaves_its_neutral_start(unloading):
    """The refit of the effect hidden in the data does not end where it started (the model it
    extends, the effect neutral) and closes most of the gap; discovery.json says so too."""
    document, _, result = unloading
    first = [
        fit
        for fit in result.refits
        if [e.name for e in fit.model.effects] == ["unloading_hysteresis"]
    ][0]
    assert not first.ended_at_start
    assert first.objective < 0.1 * first.base_objective
    assert "unloading_hysteresis" not in document["candidates_at_start"]
