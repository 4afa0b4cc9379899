"""Sensitivity analysis: exact derivatives against finite differences, honest uncertainties."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.stats import t as student_t

from lpm.analysis.sensitivity import (
    OUTPUT_NAMES,
    analyse,
    trajectories,
)
from lpm.cli import main
from lpm.fit.identify import single_speed_info
from lpm.fit.objective import Measurement
from lpm.fit.residuals import Residuals
from lpm.model.effects import EFFECTS
from lpm.model.parameters import PAPER_VALUES, PARAMETER_NAMES, Cest
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel, load_model, paper_model
from lpm.reports.sensitivity import write_outputs
from lpm.signal.filters import cfc_filter
from lpm.signal.preprocess import integrate_trapezoid
from tests.differences import central_difference

EPS = 1e-3


def _single_speed_truth(
    p3: float = 0.482, p4: float = 0.931, cest_factor: float = 1.0
) -> VehicleModel:
    theta = PAPER_VALUES.copy()
    theta[0:8] *= 5
    theta[10:12] = (p3, p4)
    theta[12:] = 1.0
    probe = VehicleModel(theta, cest=Cest.constant(0.3), scaling_speeds_kmh=(39, 40, 41))
    crush = simulate(probe, 40.0).summary().max_crush_m
    return VehicleModel(
        theta,
        cest=Cest.constant(cest_factor * crush),
        scaling_speeds_kmh=(39, 40, 41),
        parameter_info=single_speed_info(40.0),
    )


def test_trajectory_jacobians_match_central_differences():
    model = paper_model()
    t = trajectories(model, 32.4, 150, EPS)
    point = np.append(model.theta, 32.4)

    def pulse(p):
        shifted = simulate(
            model.with_theta(p[:18]), p[18], duration_s=149 * model.dt_s, form="smooth", eps=EPS
        )
        return np.stack([shifted.displacement_m, shifted.acceleration_mps2])

    for j in range(point.size):
        fd_x, fd_a = central_difference(pulse, point, j, 1e-6 * max(1.0, abs(point[j])))
        scale_x = max(np.max(np.abs(t.dx[:, j])), 1e-12)
        scale_a = max(np.max(np.abs(t.da[:, j])), 1e-12)
        assert np.max(np.abs(fd_x - t.dx[:, j])) <= 1e-5 * scale_x + 1e-14, j
        assert np.max(np.abs(fd_a - t.da[:, j])) <= 1e-5 * scale_a + 1e-10, j


@pytest.mark.parametrize(
    "model",
    [
        paper_model(),
        paper_model().with_effects(
            (EFFECTS["unloading_hysteresis"],), {"unloading_share": 0.8, "unloading_factor": 5.96}
        ),
    ],
    ids=["paper", "unloading"],
)
def test_output_derivatives_match_central_differences_of_simulate(model):
    """The outputs are lpm.simulate's, and their derivatives (every parameter, the effect's
    included, and the impact speed) match central differences of lpm.simulate's summary."""
    analysis = analyse(model, speeds_kmh=[29.9]).speeds[0]
    summary = simulate(model, 29.9).summary()
    assert analysis.outputs == {name: getattr(summary, name) for name in OUTPUT_NAMES}
    point = np.append(model.values, 29.9)

    def outputs(p):
        found = simulate(model.with_values(p[:-1]), p[-1]).summary()
        return np.array([getattr(found, name) for name in OUTPUT_NAMES])

    for j in range(point.size):
        fd = central_difference(outputs, point, j, 1e-4 * max(1.0, abs(point[j])))
        for k, name in enumerate(OUTPUT_NAMES):
            # The smooth form's width (0.01 mm) against the exact model: 1 % measured.
            assert analysis.gradients[name][j] == pytest.approx(
                fd[k], rel=2e-2, abs=1e-6 * abs(analysis.outputs[name])
            ), (model.parameter_names + ["v0"])[j]


def _noisy(x_true: np.ndarray, dt_s: float, noise_g: float, rng) -> np.ndarray:
    """Sensor noise as lpm sees it: white at 8 kHz, CFC180, integrated twice, resampled."""
    dt = 1 / 8000
    count = int(x_true.size * dt_s / dt) + 10
    acc = cfc_filter(rng.normal(0, noise_g * 9.80665, count), dt, 180)
    _, x = integrate_trapezoid(acc, dt, 0.0)
    return x_true + np.interp(np.arange(x_true.size) * dt_s, np.arange(count) * dt, x)


def _fitted(truth: VehicleModel, measured: np.ndarray) -> VehicleModel:
    """The single-speed truth refitted (its 12 spring and damper values) to a measurement."""
    residuals = Residuals(truth, [Measurement("t", 40.0, measured)])

    def full(z):
        return np.concatenate([z, np.ones(6)])

    fit = least_squares(
        lambda z: residuals.residuals(full(z), EPS),
        truth.theta[:12],
        jac=lambda z: residuals(full(z), EPS)[1][:, :12],
        bounds=(0.0, np.inf),
        x_scale=np.abs(truth.theta[:12]),
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
        max_nfev=2000,
    )
    return truth.with_theta(full(fit.x))


def test_standard_errors_cover_the_truth_after_the_correction():
    """About 68 % of the fits within the standard error times Student's t quantile for the
    noise level's degrees of freedom (the level is estimated from the residuals)."""
    truth = _single_speed_truth()
    n = 97
    x_true = simulate(
        truth, 40.0, duration_s=(n - 1) * truth.dt_s, form="smooth", eps=EPS
    ).displacement_m
    corrected, plain = [], []
    for draw in range(20):
        measured = _noisy(x_true, truth.dt_s, 0.02, np.random.default_rng(draw))
        fitted = _fitted(truth, measured)
        result = analyse(fitted, [("t", 40.0, measured)], [40.0], eps=EPS)
        error = np.abs(fitted.theta[:12] - truth.theta[:12])
        quantile = student_t.ppf(0.8413, result.statistics.level_dof)
        se = result.std_error(True)
        se_plain = result.std_error(False)
        for e, name in zip(error, PARAMETER_NAMES, strict=False):
            # A fit that left the box gets no standard error: it counts as a miss.
            corrected.append(se[name] is not None and e <= quantile * se[name])
            plain.append(se_plain[name] is not None and e <= se_plain[name])
    assert 0.55 <= np.mean(corrected) <= 0.85  # about 68 % (59 % measured)
    assert np.mean(plain) < np.mean(corrected) - 0.2  # independent residuals: too optimistic


def test_covariance_is_symmetric_positive_semidefinite_and_flat_directions_named():
    model = paper_model()
    measured = [
        (
            f"t{s}",
            s,
            _noisy(
                simulate(model, s, duration_s=0.2).displacement_m,
                model.dt_s,
                0.3,
                np.random.default_rng(1),
            ),
        )
        for s in (15.5, 32.4, 48.3)
    ]
    result = analyse(model, measured, [29.9], eps=EPS)
    stats = result.statistics
    index = np.nonzero(np.isfinite(np.diag(stats.covariance)))[0]
    cov = stats.covariance[np.ix_(index, index)]
    assert index.size > 0 and np.allclose(cov, cov.T)
    assert np.min(np.linalg.eigvalsh(cov)) >= -1e-9 * np.max(np.linalg.eigvalsh(cov))
    # k_s and h_k enter only as products: an exact flat direction, and it is named.
    assert any("k1_s" in text and "h1_k" in text for text in stats.weak_combinations)
    assert result.std_error()["h2_k"] is None
    assert "not identifiable" in stats.reasons["k2_s"]


def test_unreached_damper_heights_are_reported_unidentifiable():
    # Cest 50 % beyond the crush and the last damper nodes at 0.9 Cest: c3, c4 never reached.
    truth = _single_speed_truth(p3=0.9, p4=0.9, cest_factor=1.5)
    x = simulate(truth, 40.0, duration_s=0.1).displacement_m
    measured = _noisy(x, truth.dt_s, 0.05, np.random.default_rng(0))
    result = analyse(truth, [("t", 40.0, measured)], [40.0], eps=EPS)
    std = result.std_error()
    for name in ("c3_s", "c4_s"):
        assert std[name] is None
        assert "not identifiable" in result.statistics.reasons[name]
    assert std["k2_s"] is not None


def test_parameter_on_a_bound_gets_no_standard_error():
    truth = _single_speed_truth()
    theta = truth.theta.copy()
    theta[4] = 0.0  # c1_s at its lower bound
    model = truth.with_theta(theta)
    x = simulate(model, 40.0, duration_s=0.1).displacement_m
    result = analyse(
        model, [("t", 40.0, _noisy(x, model.dt_s, 0.05, np.random.default_rng(2)))], eps=EPS
    )
    assert result.std_error()["c1_s"] is None
    assert "lower bound" in result.statistics.reasons["c1_s"]


def test_cli_writes_the_documented_fields(tmp_path, virtual_export, capsys):
    model_path = tmp_path / "model.json"
    model = paper_model()
    model = VehicleModel(model.theta, source_tests=[str(virtual_export)], name="m")
    model.save(model_path)
    out = tmp_path / "one"
    assert main(["sensitivity", str(model_path), "--v0", "29.9", "--out", str(out)]) == 0
    doc = json.loads((out / "sensitivity.json").read_text())
    assert doc["parameters"] == list(PARAMETER_NAMES)
    assert set(doc["std_error"]) == set(PARAMETER_NAMES)
    assert len(doc["covariance"]) == 18 and len(doc["correlation"][0]) == 18
    assert doc["singular_values"] and doc["tests"] == [virtual_export.name]
    assert set(doc["outputs"]) == set(OUTPUT_NAMES)
    assert set(doc["derivatives"]["max_crush_m"]) == {*PARAMETER_NAMES, "impact_speed_kmh"}
    assert set(doc["elasticities"]["peak_deceleration_g"]) >= set(PARAMETER_NAMES)
    for name in (
        "correlation.png",
        "sensitivity_trajectories.png",
        "tornado.png",
        "band_29.9.png",
        "report.md",
    ):
        assert (out / name).exists(), name
    two = tmp_path / "two"
    assert (
        main(
            [
                "sensitivity",
                "paper",
                "--v0",
                "29.9",
                "48.3",
                "--tests",
                str(virtual_export),
                "--out",
                str(two),
            ]
        )
        == 0
    )
    doc = json.loads((two / "sensitivity.json").read_text())
    assert set(doc["derivatives"]) == {"29.9", "48.3"}
    assert set(doc["derivatives"]["48.3"]["rebound_speed_kmh"]) >= set(PARAMETER_NAMES)
    assert "std error" in capsys.readouterr().out


def test_sensitivity_of_a_model_with_an_effect_is_of_what_simulate_runs(tmp_path, capsys):
    model = paper_model().with_effects(
        (EFFECTS["unloading_hysteresis"],), {"unloading_share": 1.0, "unloading_factor": 5.96}
    )
    path = tmp_path / "model.json"
    model.save(path)
    assert main(["simulate", str(path), "--v0", "29.9", "--out", str(tmp_path / "s.csv")]) == 0
    assert "effects: unloading_hysteresis" in capsys.readouterr().out
    simulated = np.genfromtxt(tmp_path / "s.csv", delimiter=",", names=True)
    assert main(["sensitivity", str(path), "--v0", "29.9", "--out", str(tmp_path / "a")]) == 0
    doc = json.loads((tmp_path / "a" / "sensitivity.json").read_text())
    assert doc["effects"] == ["unloading_hysteresis"]
    assert "unloading_factor" in doc["parameters"]
    assert doc["outputs"]["max_crush_m"] == pytest.approx(simulated["displacement_m"].max())
    rebound = -simulated["velocity_ms"].min() * 3.6
    assert doc["outputs"]["rebound_speed_kmh"] == pytest.approx(rebound)
    assert doc["outputs"] == {
        name: getattr(simulate(load_model(path), 29.9).summary(), name) for name in OUTPUT_NAMES
    }
    assert doc["derivatives"]["rebound_speed_kmh"]["unloading_factor"] < 0  # stiffer: less


def test_the_report_opens_with_a_plain_verdict(tmp_path):
    truth = _single_speed_truth()
    x = simulate(truth, 40.0, duration_s=0.1).displacement_m
    measured = _noisy(x, truth.dt_s, 0.05, np.random.default_rng(4))
    result = analyse(_fitted(truth, measured), [("t", 40.0, measured)], [40.0], eps=EPS)
    write_outputs(result, tmp_path)
    report = (tmp_path / "report.md").read_text()
    verdict = report[report.index("## Verdict") : report.index("Measurements:")]
    assert report.index("## Verdict") < report.index("## Parameters")
    well = verdict.split("Determined well")[1].split("\n\n")[0]
    assert "k3_s (spring height)" in well and "k4_s (spring height)" in well  # 3 %, 0.1 %
    undetermined = verdict.split("Not determined by these tests:")[1]
    assert "h1_k (spring speed scaling)" in undetermined and "single impact speed" in undetermined
