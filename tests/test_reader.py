"""Readers on the real NHTSA exports and on virtual exports."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pandas as pd
import pytest

from lpm.errors import LpmInputError
from lpm.io.reader import ReadOptions, read_test
from lpm.model.vehicle import paper_model
from lpm.signal.preprocess import PreprocessOptions, preprocess
from lpm.synth import VirtualTestSpec, simulate_truth


def test_v10146_barrier_test(nhtsa_dir):
    test = read_test(nhtsa_dir / "v10146")
    assert test.test_number == "10146"
    assert test.test_type == "VTB" and test.is_barrier
    assert test.impact_speed_kmh == pytest.approx(57.09)
    assert test.mass_kg == pytest.approx(1719)
    assert test.sample_interval_s == pytest.approx(1e-4)
    assert test.time_s.size == 3500
    assert test.time_s[0] == pytest.approx(-0.05) and test.time_s[-1] == pytest.approx(0.2999)
    assert [info.curve for info in test.chosen] == [93, 94]
    assert len(test.channels) == 634
    assert test.channel(96).data_status == "CF"


def test_v10146_preprocessing_gives_the_measured_crush(nhtsa_dir):
    done = preprocess(read_test(nhtsa_dir / "v10146"))
    summary = done.native.summary()
    assert summary.max_crush_m == pytest.approx(0.746, abs=0.003)
    assert summary.time_of_max_crush_s == pytest.approx(0.074, abs=0.001)
    assert summary.peak_deceleration_g == pytest.approx(47, abs=1.5)
    assert summary.rebound_speed_kmh == pytest.approx(9.5, abs=0.3)
    assert "record ended" in done.native.note
    assert done.pulse.time_s.size == 240  # GUIDE section 7: 240 samples at 1.25 ms
    assert np.allclose(np.diff(done.pulse.time_s), 1.25e-3)


def test_v07292_vehicle_to_vehicle_is_read_and_flagged(nhtsa_dir):
    test = read_test(nhtsa_dir / "v07292")
    assert test.test_type == "VTV" and not test.is_barrier
    assert test.impact_speed_kmh == pytest.approx(113.4)
    assert test.mass_kg == pytest.approx(1735)
    assert test.sample_interval_s == pytest.approx(80e-6)
    assert [info.curve for info in test.chosen] == [149]
    assert test.time_s.size == 3875 + 250 + 1


def test_ev5_file_zip_and_channel_override(nhtsa_dir, tmp_path):
    folder = nhtsa_dir / "v10146"
    archive = tmp_path / "v10146.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        for name in ("v10146.EV5", "v10146.093", "v10146.094", "v10146.099"):
            zf.write(folder / name, f"v10146/{name}")
    from_zip = read_test(archive)
    from_file = read_test(folder / "v10146.EV5")
    assert np.array_equal(from_zip.acceleration_mps2, from_file.acceleration_mps2)
    single = read_test(archive, ReadOptions(channels=(99,)))
    assert [info.curve for info in single.chosen] == [99]
    with pytest.raises(LpmInputError, match="channel 96 is marked CF"):
        read_test(folder, ReadOptions(channels=(96,)))


def test_units_are_converted_from_g(virtual_export):
    test = read_test(virtual_export)
    raw = np.loadtxt(virtual_export / "vt.001")
    assert np.allclose(test.acceleration_mps2, raw[:, 1] * 9.80665)


def test_virtual_test_round_trip(virtual_export):
    truth = json.loads((virtual_export / "truth.json").read_text())
    test = read_test(virtual_export)
    assert test.impact_speed_kmh == truth["impact_speed_kmh"]
    assert test.mass_kg == truth["model"]["mass_kg"]
    assert test.sample_interval_s == pytest.approx(1 / truth["sample_rate_hz"])
    assert test.time_s[0] == pytest.approx(-truth["pre_impact_s"])
    summary = preprocess(test).native.summary()
    spec = VirtualTestSpec(paper_model(), 32.4)
    true_crush = float(np.max(simulate_truth(spec)["displacement_m"]))
    # Measured 0.08 mm (the noise; forward Euler's one-sample lag left about 1 mm too much).
    assert summary.max_crush_m == pytest.approx(true_crush, abs=3e-4)


def test_csv_reader(tmp_path, virtual_export):
    test = read_test(virtual_export)
    path = tmp_path / "pulse.csv"
    pd.DataFrame(
        {"time [s]": test.time_s, "acceleration [g]": test.acceleration_mps2 / 9.80665}
    ).to_csv(path, index=False)
    csv = read_test(path, ReadOptions(impact_speed_kmh=32.4, mass_kg=1591))
    assert np.allclose(csv.acceleration_mps2, test.acceleration_mps2)
    a = preprocess(csv, PreprocessOptions()).native.summary()
    b = preprocess(test).native.summary()
    assert a.max_crush_m == pytest.approx(b.max_crush_m)
    with pytest.raises(LpmInputError, match="--test-v0"):
        read_test(path, ReadOptions(mass_kg=1591))


def test_onset_detector_finds_a_late_impact(tmp_path, virtual_export):
    test = read_test(virtual_export)
    reference = preprocess(test).native.summary()
    shifted = tmp_path / "late.csv"
    # The same pulse with its clock 12 ms early: t = 0 of the file is before the impact.
    pd.DataFrame(
        {
            "time [s]": test.time_s + 0.02 - 0.008,
            "acceleration [g]": test.acceleration_mps2 / 9.80665,
        }
    ).to_csv(shifted, index=False)
    late = read_test(shifted, ReadOptions(impact_speed_kmh=32.4, mass_kg=1591))
    naive = preprocess(late).native.summary()
    found = preprocess(late, PreprocessOptions(detect_onset=True)).native.summary()
    assert abs(naive.max_crush_m - reference.max_crush_m) > 0.05  # 12 ms of flight too much
    assert found.max_crush_m == pytest.approx(reference.max_crush_m, abs=0.005)
    assert found.time_of_max_crush_s == pytest.approx(reference.time_of_max_crush_s, abs=0.002)


def test_a_requested_channel_off_the_vehicle_structure_is_warned_about(nhtsa_dir):
    """v10146's channel 1 is the driver's head (HDCG, a local axis XL); 93 and 94 are the rear
    seat crossmembers (global XG), the structure the model describes."""
    head = read_test(nhtsa_dir / "v10146", ReadOptions(channels=(1,)))
    assert len(head.warnings) == 1 and "channel 1 (HDCG, axis XL" in head.warnings[0]
    structure = read_test(nhtsa_dir / "v10146", ReadOptions(channels=(93, 94)))
    assert structure.warnings == [] and read_test(nhtsa_dir / "v10146").warnings == []
