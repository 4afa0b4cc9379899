"""A model remembers its tests: predict and sensitivity on a model.json need no repeated
reading options, and options given on the command line override the record."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from lpm.cli import main
from lpm.fit.identify import identify
from lpm.io.reader import ReadOptions, read_test
from lpm.model.vehicle import load_model


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.fixture(scope="module")
def identified(virtual_export, tmp_path_factory):
    """A model identified (briefly) from a CSV pulse in an unusual convention (time in ms,
    the deceleration positive, in m/s^2) with its speed, mass and barrier assumption given
    on the command line: the options a later command would otherwise need again."""
    folder = tmp_path_factory.mktemp("records")
    test = read_test(virtual_export)
    pulse = folder / "pulse.csv"
    pd.DataFrame({"clock": 1e3 * test.time_s, "decel": -test.acceleration_mps2}).to_csv(
        pulse, index=False, float_format="%.12g"
    )
    reading = ["--time-column", "clock", "--time-units", "ms", "--accel-column", "decel"]
    reading += ["--units", "m/s^2", "--sign", "deceleration"]
    verification = folder / "again.csv"  # the same crash under another name, read alike
    verification.write_bytes(pulse.read_bytes())
    code = main(
        [
            "identify", str(pulse), "--verify", str(verification), "--test-v0", "32.4",
            "--test-mass", "1591", "--assume-barrier", *reading, "--epochs", "3",
            "--starts", "0", "--out", str(folder / "fit"),
        ]
    )  # fmt: skip
    assert code == 0
    return folder, pulse, reading


def test_model_json_records_each_test(identified):
    folder, pulse, _ = identified
    record, verification = json.loads((folder / "fit" / "model.json").read_text())["tests"]
    assert verification["role"] == "verification"
    assert verification["reading"] == record["reading"]
    assert record["path"] == str(pulse.resolve()) and record["role"] == "identification"
    assert (record["impact_speed_kmh"], record["mass_kg"]) == (32.4, 1591.0)
    assert record["configuration"] == "UNK" and record["assumed_barrier"] is True
    reading = record["reading"]
    assert (reading["time_column"], reading["accel_columns"]) == ("clock", ["decel"])
    assert (reading["units"], reading["time_units"], reading["sign"]) == (
        "m/s^2",
        "ms",
        "deceleration",
    )


def test_identify_again_from_the_record_alone(identified):
    """What ``discover --verify`` on a model needs: its recorded tests of each role
    (``recorded_paths``) read with the options the record holds (``ReadOptions.remembering``,
    nothing given): identified again with the same seed and budget, the same model, and the
    same verification error."""
    folder, _, _ = identified
    model = load_model(folder / "fit" / "model.json")
    options = ReadOptions().remembering(model.test_records)
    again = identify(
        model.recorded_paths("identification"),
        model.recorded_paths("verification"),
        seed=0,
        epochs=3,
        starts=0,
        read_options=options,
    )
    assert again.model.values.tolist() == model.values.tolist()
    (verified,) = json.loads((folder / "fit" / "result.json").read_text())["verification"]
    assert again.verification_errors() == [verified["E"]]


def test_discover_on_the_model_needs_no_repeated_options(identified, capsys):
    """``lpm discover --model model.json`` reads the recorded tests as recorded: its baseline
    is the model identified again with the same seed and budget (the same Etot), with no
    reading option repeated."""
    folder, _, _ = identified
    model = folder / "fit" / "model.json"
    out = folder / "d"
    argv = ["discover", "--model", model, "--epochs", "3", "--starts", "0", "--out", out]
    code, printed, err = run(capsys, *argv, "--effects", "unloading_hysteresis")
    assert code == 0, err
    document = json.loads((out / "discovery.json").read_text())
    identified = json.loads((folder / "fit" / "result.json").read_text())["objective"]["total"]
    assert document["gap_before"] == pytest.approx(identified, rel=1e-9)
    assert len(document["verification_before"]) == 1


def test_predict_needs_no_repeated_options(identified, capsys):
    folder, pulse, reading = identified
    model = folder / "fit" / "model.json"
    code, out, err = run(capsys, "predict", model, "--v0", "30", "--out", folder / "p")
    assert code == 0, err
    repeated = ["--test-v0", "32.4", "--test-mass", "1591", "--assume-barrier", *reading]
    code, again, err = run(
        capsys, "predict", model, "--v0", "30", "--tests", pulse, *repeated, "--out", folder / "q"
    )
    assert code == 0, err
    same = json.loads((folder / "p" / "predictions.json").read_text())
    given = json.loads((folder / "q" / "predictions.json").read_text())
    assert same["predictions"] == given["predictions"]


def test_sensitivity_needs_no_repeated_options(identified, capsys):
    folder, _, _ = identified
    model = folder / "fit" / "model.json"
    code, out, err = run(capsys, "sensitivity", model, "--out", folder / "s")
    assert code == 0, err
    document = json.loads((folder / "s" / "sensitivity.json").read_text())
    assert any(value is not None for value in document["std_error"].values())


def test_the_command_line_overrides_the_record(identified, capsys):
    """A different --test-mass replaces the recorded one: predict warns that the test is
    another vehicle's."""
    folder, _, _ = identified
    model = folder / "fit" / "model.json"
    code, _, err = run(
        capsys, "predict", model, "--v0", "30", "--test-mass", "1800", "--out", folder / "m"
    )
    assert code == 0 and "the test mass 1800 kg is not the model's 1591 kg" in err


def test_the_real_accent_model_predicts_without_repeated_options(accent_csv, tmp_path, capsys):
    """NHTSA 7504 (Accent, 56.2 km/h, 1330 kg, read as exported): identified with its speed,
    mass and barrier assumption once, ``lpm predict accent/model.json`` needs none of them
    again: it reads the test back (its measured crush, by double integration, 0.538 m) and
    the model's crush at the test speed matches it within 2 mm."""
    accent = tmp_path / "accent"
    code, _, err = run(
        capsys, "identify", accent_csv, "--test-v0", "56.2", "--test-mass", "1330",
        "--assume-barrier", "--epochs", "60", "--starts", "0", "--out", accent,
    )  # fmt: skip
    assert code == 0, err
    code, _, err = run(capsys, "predict", accent / "model.json", "--v0", "56.2", "--out", tmp_path)
    assert code == 0, err
    document = json.loads((tmp_path / "predictions.json").read_text())
    (measured,) = document["measured"]
    assert measured["impact_speed_kmh"] == 56.2
    crush = measured["metrics"]["max_crush_m"]
    assert crush == pytest.approx(0.5384, abs=1e-3)
    (predicted,) = document["predictions"]
    assert predicted["metrics"]["max_crush_m"] == pytest.approx(crush, abs=2e-3)
