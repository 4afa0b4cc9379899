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

import pytest

from lpm.analysis.discover import discover
from lpm.analysis.rules import DEFAULT_RULES
from lpm.model.vehicle import paper_model
from lpm.reports.discover import write_outputs
from lpm.synth import RateSensitivity, SensorNoise, Unloading, VirtualTestSpec, write_virtual_test

IDENTIFICATION_KMH = (15.5, 32.4, 48.3)
VERIFICATION_KMH = 29.9
VERDICTS = {"explained", "ambiguous", "none", "unexplained"}


def _discovered(root, seed: int, **hidden) -> tuple[dict, list[str]]:
    """Write the series, run discover, write its outputs; discovery.json and report.md's
    lines."""
    paths = {}
    for speed in (*IDENTIFICATION_KMH, VERIFICATION_KMH):
        spec = VirtualTestSpec(
            paper_model(),
            speed,
            sample_rate_hz=5000.0,
            record_s=0.15,
            noise=SensorNoise(noise_g=0.15, ringing_g=2.0, ringing_hz=700.0),
            **hidden,
        )
        paths[speed] = str(write_virtual_test(spec, root / f"t{speed}", seed=seed + int(speed)))
    result = discover([paths[s] for s in IDENTIFICATION_KMH], [paths[VERIFICATION_KMH]], seed=0)
    out = root / "discovery"
    write_outputs(result, out)
    document = json.loads((out / "discovery.json").read_text(encoding="utf-8"))
    return document, (out / "report.md").read_text(encoding="utf-8").splitlines()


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
    document, report = clean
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
    document, report = unloading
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
    document, report = rate_or_unloading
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
