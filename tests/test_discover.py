"""The discrepancy workflow on virtual tests with hidden effects, and on clean data."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lpm.analysis.discover import discover, integrated_noise_covariance
from lpm.cli import main
from lpm.model.simulate import simulate
from lpm.model.vehicle import load_model, paper_model
from lpm.synth import SecondMass, VirtualTestSpec, write_virtual_test

SPEEDS = (15.5, 32.4, 48.3)
VERIFY = 29.9


def _series(root, model, seed, **hidden):
    return {
        speed: str(
            write_virtual_test(
                VirtualTestSpec(model, speed, **hidden),
                root / f"t{speed}",
                seed=seed + int(speed * 10),
            )
        )
        for speed in (*SPEEDS, VERIFY)
    }


def _run(series, seed=0):
    return discover([series[s] for s in SPEEDS], [series[VERIFY]], seed=seed)


def test_embedded_series_reveals_unloading(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["discover", "--out", str(out)]) == 0
    doc = json.loads((out / "discovery.json").read_text())
    assert doc["effect"] == "unloading_hysteresis"
    assert doc["gap_after"] <= 0.3 * doc["gap_before"]
    assert doc["verification_after"][0]["E"] < doc["verification_before"][0]["E"]
    assert {c["effect"] for c in doc["candidates"]} >= {"unloading_hysteresis", "second_mass"}
    for c in doc["candidates"]:
        assert {"effect", "objective", "score", "parameters"} <= set(c)
    chosen = next(c for c in doc["candidates"] if c["effect"] == doc["effect"])
    assert chosen["parameters"]["unloading_factor"] == pytest.approx(6.0, rel=0.2)  # the truth
    assert sum(row["share"] for row in doc["where"]["rows"]) == pytest.approx(1.0)
    phases = {row["phase"] for row in doc["where"]["rows"]}
    assert phases == {"loading", "unloading", "after_separation"}
    # The signature: the baseline pulls on the wall after separation, the measurement does not.
    for s in doc["signatures"].values():
        assert s["model_tension_after_separation_kn"] > 5
        assert s["measured_force_after_separation_share"] < 0.05
    model = load_model(out / "model.json")
    assert model.effect_names == ["unloading_hysteresis"]
    assert simulate(model, 40.0).summary().max_crush_m > 0.2
    for name in ("report.md", "force_crush_loops.png", "before_after_taurus_29.9.png"):
        assert (out / name).exists(), name
    assert "unloading_hysteresis" in capsys.readouterr().out


def test_hidden_second_mass_is_named(tmp_path):
    result = _run(_series(tmp_path, paper_model(), 7, second_mass=SecondMass()))
    assert result.effect == "second_mass"
    assert result.chosen.objective <= 0.3 * float(np.sum(result.baseline.per_test_errors()))


def test_clean_data_gives_none(tmp_path):
    result = _run(_series(tmp_path, paper_model(), 7))
    assert result.effect == "none"
    assert result.model is result.baseline.model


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
