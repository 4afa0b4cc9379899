"""The compiled residuals and Jacobian: one function per test and record length bucket, the
crash's constants its inputs, against the SX simulator and central differences."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lpm.fit.objective import Measurement
from lpm.fit.residuals import Residuals, bucket_length
from lpm.model import compiled
from lpm.model.dynamics import simulator
from lpm.model.effects import EFFECTS
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel, paper_model
from tests.differences import central_difference

EPS_M = 1e-3
# Lengths 81 and 86 share the bucket of 88 samples, 121 has a bucket of its own.
RECORDS = ((15.5, 81), (48.3, 86), (32.4, 121))
ENGINE = {
    "engine_fraction": 0.2,
    "mount_frequency_hz": 40.0,
    "mount_damping_ratio": 0.1,
    "gap_m": 0.05,
    "contact_frequency_hz": 150.0,
}
MODELS = {
    "paper": paper_model(),
    "second_mass": replace(
        paper_model().with_effects((EFFECTS["second_mass"],), ENGINE), integrator="averaged"
    ),
}


def _measurements(model: VehicleModel, records=RECORDS) -> list[Measurement]:
    """Records of the paper's crash shortened by 10 % (not the model's own answer)."""
    return [
        Measurement(f"t{speed}", speed, 0.9 * simulate(paper_model(), speed).displacement_m[:n])
        for speed, n in records
    ]


def _expected(model: VehicleModel, measurements: list[Measurement]) -> np.ndarray:
    """Eq. 8-9's stacked residuals from the SX simulator, crash by crash."""
    blocks = []
    for m in measurements:
        n = m.displacement_m.size
        run = simulator(n, model.effects, "smooth", model.integrator)
        x, _, _ = run(
            model.theta, model.effect_vector, *model.crash_inputs(m.impact_speed_kmh), EPS_M
        )
        blocks.append((np.asarray(x).ravel() - m.displacement_m) * np.sqrt(1000 / n))
    return np.concatenate(blocks)


@pytest.mark.parametrize("name", list(MODELS))
def test_residuals_of_tests_of_different_lengths_match_the_simulator_and_differences(name):
    model = MODELS[name]
    assert len({bucket_length(n) for _, n in RECORDS}) == 2  # one bucket padded twice
    measurements = _measurements(model)
    residuals = Residuals(model, measurements)
    r, jac = residuals(model.values, EPS_M)
    expected = _expected(model, measurements)
    assert r.shape == expected.shape == (sum(n for _, n in RECORDS),)
    assert np.allclose(r, expected, rtol=1e-12, atol=1e-14)
    assert np.array_equal(residuals.residuals(model.values, EPS_M), r)
    point = model.values
    assert jac.shape == (r.size, point.size)
    for k in range(point.size):
        difference = central_difference(
            lambda p: residuals.residuals(p, EPS_M), point, k, 1e-6 * max(abs(point[k]), 1e-3)
        )
        scale = max(np.max(np.abs(jac[:, k])), 1e-12)
        assert np.max(np.abs(difference - jac[:, k])) < 1e-4 * scale, k


def test_problems_of_other_speeds_masses_and_lengths_in_one_bucket_share_one_library(
    tmp_path, monkeypatch
):
    """The crash's constants and the record length within its bucket are inputs: a second
    problem compiles nothing and gets its own residuals."""
    monkeypatch.setenv("LPM_CACHE_DIR", str(tmp_path))
    compiles = []
    compile_cached = compiled.compile_cached
    monkeypatch.setattr(
        compiled,
        "compile_cached",
        lambda source, stem, flags: compiles.append(stem) or compile_cached(source, stem, flags),
    )
    first = replace(paper_model(), integrator="averaged")
    other = replace(first, mass_kg=1300.0, scaling_speeds_kmh=(20.0, 35.0, 50.0))
    problems = [(first, ((32.4, 100), (48.3, 97))), (other, ((25.0, 104), (56.0, 99)))]
    assert len({bucket_length(n) for _, records in problems for _, n in records}) == 1
    for model, records in problems:
        measurements = _measurements(model, records)
        r, _ = Residuals(model, measurements)(model.values, EPS_M)
        assert np.allclose(r, _expected(model, measurements), rtol=1e-12, atol=1e-14)
    # res and resjac of the paper's structure at one bucket length, compiled once each.
    assert sorted(compiles) == [f"res_smooth_averaged_{bucket_length(100)}"] + [
        f"resjac_smooth_averaged_{bucket_length(100)}"
    ]
    assert len(list(tmp_path.glob("*.so"))) == 2
