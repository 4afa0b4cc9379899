"""Two-stage identification on virtual tests with a known truth, and its outputs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lpm.cli import main
from lpm.fit import local_stage
from lpm.fit.identify import identify, verification_error
from lpm.fit.objective import displacement_error
from lpm.model.parameters import LOWER_BOUNDS, PAPER_VALUES, PARAMETER_NAMES, UPPER_BOUNDS
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel, load_model
from lpm.reports.identify import write_outputs
from lpm.synth import VirtualTestSpec, write_virtual_test

SPEEDS = (15.5, 32.4, 48.3)
VERIFY = 29.9


@pytest.fixture(scope="session")
def truth() -> VehicleModel:
    """An in-family truth inside the Table 1 bounds: the paper's values, perturbed."""
    rng = np.random.default_rng(42)
    theta = PAPER_VALUES * rng.uniform(0.85, 1.15, PAPER_VALUES.size)
    theta = np.clip(theta, LOWER_BOUNDS, 0.98 * UPPER_BOUNDS)
    theta[0:4] = np.sort(theta[0:4])
    return VehicleModel(theta=theta, name="truth")


@pytest.fixture(scope="session")
def series(tmp_path_factory, truth) -> dict[float, str]:
    root = tmp_path_factory.mktemp("family")
    return {
        speed: str(
            write_virtual_test(
                VirtualTestSpec(truth, speed), root / f"t{speed}", seed=int(speed * 10)
            )
        )
        for speed in (*SPEEDS, VERIFY)
    }


@pytest.fixture(scope="session")
def fitted(series):
    return identify([series[s] for s in SPEEDS], [series[VERIFY]], seed=3)


def _truth_error(truth: VehicleModel, data) -> float:
    measured = data.done.pulse.displacement_m
    simulated = simulate(
        truth, data.done.test.impact_speed_kmh, duration_s=(measured.size - 1) * truth.dt_s
    )
    return displacement_error(simulated.displacement_m, measured)


def test_two_stage_reaches_the_noise_floor(fitted, truth):
    truth_total = sum(_truth_error(truth, data) for data in fitted.identification)
    fit_total = float(np.sum(fitted.per_test_errors()))
    assert fit_total <= 1.5 * truth_total
    assert fitted.chosen_stage == "local"
    assert fit_total < fitted.global_result.objective


def test_two_stage_predicts_the_verification_test(fitted, truth):
    data = fitted.verification[0]
    assert verification_error(fitted.model, data) <= 1.5 * _truth_error(truth, data)


def test_constraints_hold_at_the_answer(fitted):
    theta = dict(zip(PARAMETER_NAMES, fitted.model.theta, strict=True))
    for lower, upper in fitted.problem.physics:
        assert theta[lower] <= theta[upper] + 1e-9 * max(1.0, abs(theta[upper]))
    assert np.all(fitted.model.theta >= fitted.problem.lower)
    assert np.all(fitted.model.theta <= fitted.problem.upper)
    assert theta["p2_s"] >= theta["p1_s"] and theta["p4_s"] >= theta["p3_s"]


def test_same_seed_same_result(series):
    paths = [series[s] for s in SPEEDS]
    a = identify(paths, seed=5, epochs=15, starts=0)
    b = identify(paths, seed=5, epochs=15, starts=0)
    c = identify(paths, seed=6, epochs=15, starts=0, stage="global")
    assert np.array_equal(a.model.theta, b.model.theta)
    assert not np.array_equal(a.global_result.values, c.global_result.values)


def test_a_failed_refinement_never_replaces_the_global_answer(series, monkeypatch):
    def broken(self, values, eps):
        r, jac = original(self, values, eps)
        return np.full_like(r, np.nan), jac

    original = local_stage.Residuals.__call__
    monkeypatch.setattr(local_stage.Residuals, "__call__", broken)
    monkeypatch.setattr(
        local_stage.Residuals, "residuals", lambda self, values, eps: np.full(10, np.nan)
    )
    result = identify([series[s] for s in SPEEDS], seed=1, epochs=20, starts=1)
    assert result.chosen_stage == "global"
    assert np.array_equal(result.model.theta, result.global_result.values)
    statuses = [s for run in result.local_result.runs for s in run.statuses]
    assert statuses and not any(run.succeeded for run in result.local_result.runs)
    assert any("beat" in note for note in result.notes)


def test_cli_outputs_follow_the_schema(series, tmp_path, capsys):
    out = tmp_path / "out"
    code = main(
        [
            "identify",
            *[series[s] for s in SPEEDS],
            "--verify",
            series[VERIFY],
            "--out",
            str(out),
            "--epochs",
            "30",
            "--starts",
            "1",
            "--seed",
            "2",
        ]
    )
    assert code == 0
    doc = json.loads((out / "result.json").read_text())
    assert list(doc["parameters"]) == list(PARAMETER_NAMES)
    assert set(doc["objective"]) >= {"total", "per_test"}
    per_test = doc["objective"]["per_test"]
    assert [row["impact_speed_kmh"] for row in per_test] == list(SPEEDS)
    assert sum(row["E"] for row in per_test) == pytest.approx(doc["objective"]["total"])
    assert sum(row["share"] for row in per_test) == pytest.approx(1.0)
    assert doc["verification"][0]["impact_speed_kmh"] == VERIFY
    assert [s["name"] for s in doc["stages"]] == ["global", "local"]
    for stage in doc["stages"]:
        assert {"objective", "seconds", "status"} <= set(stage)
    assert doc["stages"][0]["evaluations"] > 0 and doc["stages"][1]["iterations"] > 0
    assert set(doc["cest"]) >= {"a", "b", "c", "r2"} and doc["cest"]["r2"] == pytest.approx(1)
    assert doc["mass_kg"] > 0 and doc["dt_s"] == 1.25e-3 and doc["seed"] == 2
    assert "casadi" in doc["versions"]
    model = load_model(out / "model.json")
    assert model.parameters == doc["parameters"]
    assert model.source_tests == [series[s] for s in SPEEDS]
    report = (out / "report.md").read_text()
    assert "Etot" in report and "k1_s" in report and "Verification" in report
    assert "Pulse metrics, measured against model" in report and "occupant load" in report
    metrics = doc["metrics"]
    assert [metrics[n]["role"] for n in metrics] == ["identification"] * 3 + ["verification"]
    for compared in metrics.values():  # the fit reproduces the crushes it was made from
        measured, modelled = compared["measured"], compared["model"]
        assert modelled["max_crush_m"] == pytest.approx(measured["max_crush_m"], rel=0.05)
        assert modelled["impact_speed_kmh"] == pytest.approx(measured["impact_speed_kmh"])
    for name in (
        "fig3_t15.5.png",
        "fig3_t29.9.png",
        "fig2b_characteristics.png",
        "fig2c_scaling.png",
        "barrier_t32.4.png",
    ):
        assert (out / name).stat().st_size > 5000, name
    stdout = capsys.readouterr().out
    assert "Etot" in stdout and "verification" in stdout
    # Edit a value in model.json: lpm simulate follows it.
    data = json.loads((out / "model.json").read_text())
    before = simulate(model, 40.0, duration_s=0.1).summary().max_crush_m
    data["parameters"]["k2_s"] *= 0.5
    (out / "model.json").write_text(json.dumps(data))
    after = simulate(load_model(out / "model.json"), 40.0, duration_s=0.1).summary().max_crush_m
    assert after != before


def test_vehicle_to_vehicle_test_is_refused(nhtsa_dir, tmp_path, capsys):
    code = main(["identify", str(nhtsa_dir / "v07292"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "VTV" in err and "not a rigid-barrier test" in err
    assert not (tmp_path / "o").exists()


def test_single_speed_real_test(nhtsa_dir, tmp_path):
    result = identify([str(nhtsa_dir / "v10146")], seed=0, epochs=60, starts=0)
    assert result.problem.free_names == list(PARAMETER_NAMES[:12])
    assert np.all(result.model.theta[12:] == 1.0)
    assert result.model.cest.c == pytest.approx(0.747, abs=0.002) and result.model.cest.a == 0
    assert float(np.sum(result.per_test_errors())) < 1e-3
    assert any("single impact speed" in note for note in result.notes)
    # What was fixed, and why, travels with the model.
    info = {i.name: i for i in result.model.parameter_info}
    assert not info["h2_k"].free and "single impact speed" in info["h2_k"].why
    assert info["k1_s"].upper == pytest.approx(1e5 * 13.41)
    write_outputs(result, tmp_path)
    report = (tmp_path / "report.md").read_text()
    assert "R^2 = None" not in report and "exp(0 v0)" not in report
    assert "at every speed" in report and "1000 times the mean squared" in report
    loaded = load_model(tmp_path / "model.json")
    assert loaded.parameter_info == result.model.parameter_info
    assert "57.09 km/h only" in loaded.extrapolation_warning(30.0)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [11, 12, 13])
def test_noise_floor_on_random_in_family_vehicles(tmp_path, seed):
    rng = np.random.default_rng(seed)
    theta = PAPER_VALUES * rng.uniform(0.8, 1.2, PAPER_VALUES.size)
    theta = np.clip(theta, LOWER_BOUNDS, 0.98 * UPPER_BOUNDS)
    theta[0:4] = np.sort(theta[0:4])
    model = VehicleModel(theta=theta, name="truth")
    paths = [
        str(write_virtual_test(VirtualTestSpec(model, s), tmp_path / f"t{s}", seed=seed))
        for s in SPEEDS
    ]
    result = identify(paths, seed=seed)
    truth_total = sum(_truth_error(model, data) for data in result.identification)
    assert float(np.sum(result.per_test_errors())) <= 1.5 * truth_total


def test_ctrl_c_inside_an_ipopt_solve_stops_the_identification(series, monkeypatch):
    """Ipopt turns an exception in a callback into a failed step and carries on; the local
    stage must re-raise a Ctrl-C instead of counting it as a failed run."""
    original = local_stage.Residuals.__call__
    calls = []

    def interrupted(self, values, eps):
        calls.append(eps)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return original(self, values, eps)

    monkeypatch.setattr(local_stage.Residuals, "__call__", interrupted)
    with pytest.raises(KeyboardInterrupt):
        identify([series[s] for s in SPEEDS], seed=1, epochs=5, starts=1)
    assert len(calls) == 3  # stopped at once: no further evaluation, no further start
