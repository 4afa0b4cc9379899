"""The calibration benchmark's cases, scoring rule and tables (benchmarks/bench_calibration.py,
benchmarks/calibration_tables.py), on outcomes written by hand: no discover run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks.bench_calibration import (
    FAMILIES,
    Case,
    all_cases,
    case_seed,
    family_cases,
    read_outcome,
    score,
)
from benchmarks.calibration_tables import confusion, markdown, reliability

UNLOADING, RATE, MAXWELL = "unloading_hysteresis", "rate_sensitive_crush", "maxwell_element"


def _case(kind: str, family: str = "independent") -> Case:
    return Case(f"{family}-{kind}", family, kind, 3, 0)


def test_the_families_hold_the_cases_the_issue_asks_for():
    development = all_cases(["synth", "independent"])
    assert len(development) >= 200
    assert {c.synthesiser for c in development} == {"lpm.synth", "synth_independent"}
    assert {c.n_speeds for c in development} == {2, 3}
    assert {c.truth_class for c in development} >= {
        "clean",
        "one effect",
        "two effects",
        "outside the library",
        "data fault",
    }
    for name in ("heldout26", "heldout26b"):
        held_out = family_cases(name)
        assert len(held_out) >= 40 and {c.synthesiser for c in held_out} == {"synth_independent"}
        assert FAMILIES[name].held_out
    assert not FAMILIES["independent"].held_out
    # The first cases alternate the synthesisers, so a short run covers both.
    assert [c.synthesiser for c in development[:2]] == ["lpm.synth", "synth_independent"]


def test_every_case_has_its_own_seed_and_the_same_case_the_same_one():
    cases = all_cases(["synth", "independent", "heldout26", "heldout26b"])
    draws = [np.random.default_rng(case_seed(c)).integers(1 << 62) for c in cases]
    assert len(set(draws)) == len(cases)
    again = np.random.default_rng(case_seed(cases[7])).integers(1 << 62)
    assert again == draws[7]


@pytest.mark.parametrize(
    ("kind", "outcome", "right"),
    [
        ("clean", {"verdict": "none", "effects": []}, True),
        ("clean", {"verdict": "explained", "effects": ["maxwell_element"]}, False),
        ("offset_removed", {"verdict": "none", "effects": []}, True),
        ("unloading", {"verdict": "explained", "effects": ["unloading_hysteresis"]}, True),
        (
            "unloading",
            {"verdict": "explained", "effects": ["unloading_hysteresis", "maxwell_element"]},
            False,
        ),
        (
            "unloading+engine",
            {"verdict": "explained", "effects": ["second_mass", "unloading_hysteresis"]},
            True,
        ),
        ("rate", {"verdict": "ambiguous", "ambiguous_between": [UNLOADING, RATE]}, True),
        ("rate", {"verdict": "ambiguous", "ambiguous_between": [UNLOADING, MAXWELL, RATE]}, False),
        (
            "unloading+engine",
            {
                "verdict": "ambiguous",
                "ambiguous_between": [
                    "second_mass+unloading_hysteresis",
                    "maxwell_element+unloading_hysteresis",
                ],
            },
            True,
        ),
        ("unloading", {"verdict": "ambiguous", "ambiguous_between": None}, False),
        ("plateau", {"verdict": "unexplained"}, True),
        ("plateau", {"refused": True}, False),
        ("clipped", {"refused": True}, True),
        ("misreported_speed", {"verdict": "explained", "effects": ["second_mass"]}, False),
        ("engine", {"verdict": None}, False),  # the task failed
    ],
)
def test_the_scoring_rule(kind, outcome, right):
    assert score(_case(kind), outcome) is right


def _row(kind: str, verdict: str | None, right: bool, confidence=None) -> dict:
    case = _case(kind)
    return {
        "kind": kind,
        "truth_class": case.truth_class,
        "verdict": verdict,
        "refused": False,
        "right": right,
        "confidence": confidence,
    }


def test_the_tables_count_what_the_rows_say():
    rows = [
        _row("clean", "none", True, 0.95),
        _row("clean", "explained", False, 0.92),
        _row("unloading", "explained", True, 0.75),
        _row("plateau", "unexplained", True, 1.0),
        _row("engine", None, False),
    ]
    table = confusion(rows, "truth_class")
    assert table["clean"]["none"] == 1 and table["clean"]["explained"] == 1
    assert table["clean"]["right"] == 1 and table["one effect"]["failed"] == 1
    bins = {(b["low"], b["high"]): b for b in reliability(rows)}
    assert bins[(0.9, 1.0)]["cases"] == 3  # 0.95, 0.92 and 1.0 (the last bin holds 1)
    assert bins[(0.9, 1.0)]["share_right"] == pytest.approx(2 / 3)
    assert bins[(0.7, 0.8)]["mean_confidence"] == pytest.approx(0.75)
    document = {
        "families": ["independent"],
        "n_cases": 5,
        "lpm_version": "0",
        "commit": "abc",
        "scoring": "rule",
        "rows": rows,
    }
    text = markdown(document)
    assert "3 right (60 %)" in text and "1 of 5 cases state no confidence" in text


def test_a_discovery_without_the_new_fields_reads_them_as_absent(tmp_path):
    (tmp_path / "fleet-task.json").write_text(
        json.dumps({"refused": False, "row": {"status": "ok", "error": "", "seconds": 3.0}})
    )
    (tmp_path / "discovery.json").write_text(
        json.dumps({"verdict": "explained", "effects": ["second_mass"]})
    )
    outcome = read_outcome(tmp_path)
    assert outcome["verdict"] == "explained" and outcome["effects"] == ["second_mass"]
    assert outcome["confidence"] is None and outcome["ambiguous_between"] is None
    assert read_outcome(tmp_path / "never-run")["status"] == "missing"
