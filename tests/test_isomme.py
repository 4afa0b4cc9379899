"""ISO-MME (ISO/TS 13499) tests: a round trip from a virtual EV5 export through a test of our own
construction, the channel choice, the zip form, and refusals."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from lpm.cli import main
from lpm.io.reader import ReadOptions, read_test
from lpm.signal.metrics import pulse_metrics
from lpm.signal.preprocess import preprocess
from lpm.units import STANDARD_GRAVITY
from tests.test_cli_input import assert_refused, run

CG_X = "10VEHCCG0000ACXP"


def write_isomme(
    folder: Path,
    time_s: np.ndarray,
    channels: dict[str, tuple[np.ndarray, str]],
    velocity: str,
    mass: str = "1650",
    test_type: str = "FULL WIDTH RIGID BARRIER",
) -> Path:
    """Write an ISO-MME test: ``<name>.mme``, ``Channel/<name>.chn``, ``Channel/<name>.NNN``."""
    name = folder.name
    (folder / "Channel").mkdir(parents=True)
    (folder / f"{name}.mme").write_text(
        "Data format edition number  :1.6\n"
        f"Laboratory test ref. number :{name.upper()}\n"
        f"Title                       :LPM ISO-MME TEST {name}\n"
        f"Type of the test            :{test_type}\n"
        "Number of test objects      :1\n"
        "Name of test object 1       :virtual vehicle\n"
        f"Velocity test object 1      :{velocity}\n"
        f"Mass test object 1          :{mass}\n",
        encoding="latin-1",
    )
    lines = [f"Number of channels          :{len(channels)}"]
    for k, code in enumerate(channels, start=1):
        lines.append(f"Name of channel {k:03d}         :{code} / channel {k}")
    (folder / "Channel" / f"{name}.chn").write_text("\n".join(lines) + "\n")
    for k, (code, (values, unit)) in enumerate(channels.items(), start=1):
        header = [
            f"Name of the channel         :channel {k}",
            f"Channel code                :{code}",
            f"Unit                        :{unit}",
            "Reference channel           :implicit",
            f"Time of first sample        :{time_s[0]:.9g}",
            f"Sampling interval           :{time_s[1] - time_s[0]:.9g}",
            f"Number of samples           :{values.size}",
        ]
        body = [f"{v:.9g}" for v in values]
        (folder / "Channel" / f"{name}.{k:03d}").write_text("\n".join(header + body) + "\n")
    return folder


@pytest.fixture()
def from_virtual(virtual_export, tmp_path):
    """The virtual EV5 test rewritten as an ISO-MME test (acceleration in g, speed in m/s),
    with a second, unrelated vehicle channel (Y) that must not be chosen."""
    ev5 = read_test(virtual_export)
    g = ev5.acceleration_mps2 / STANDARD_GRAVITY
    folder = write_isomme(
        tmp_path / "iso1",
        ev5.time_s,
        {"10VEHCCG0000ACYP": (0.3 * g, "g"), CG_X: (g, "g")},
        velocity=f"{ev5.impact_speed_kmh / 3.6:.9g}",
        mass=f"{ev5.mass_kg:g} kg",
    )
    return ev5, folder


def test_round_trip_from_an_ev5_export(from_virtual):
    ev5, folder = from_virtual
    iso = read_test(folder)
    assert iso.impact_speed_kmh == pytest.approx(ev5.impact_speed_kmh, rel=1e-8)
    assert iso.mass_kg == ev5.mass_kg and iso.test_type == "VTB"
    assert [c.comment.split()[0] for c in iso.chosen] == [CG_X]
    assert iso.time_s == pytest.approx(ev5.time_s, abs=1e-9)
    assert iso.acceleration_mps2 == pytest.approx(ev5.acceleration_mps2, rel=1e-7, abs=1e-9)
    a = pulse_metrics(preprocess(ev5).native).to_dict()
    b = pulse_metrics(preprocess(iso).native).to_dict()
    assert a.pop("warnings") == b.pop("warnings") == []
    assert b == pytest.approx(a, rel=1e-6)
    # Through the .mme file itself, and zipped (with the test in a folder inside).
    assert read_test(folder / "iso1.mme").acceleration_mps2 == pytest.approx(iso.acceleration_mps2)
    archive = folder.parent / "iso1.zip"
    with zipfile.ZipFile(archive, "w") as z:
        for file in folder.rglob("*"):
            z.write(file, Path("iso1") / file.relative_to(folder))
    assert read_test(archive).acceleration_mps2 == pytest.approx(iso.acceleration_mps2)


def test_without_a_cg_channel_the_structure_channels_are_averaged(tmp_path):
    time_s = np.arange(-0.01, 0.2, 1e-4)
    left = -20 * np.sin(np.clip(time_s, 0, None) * np.pi / 0.1)
    folder = write_isomme(
        tmp_path / "iso2",
        time_s,
        {
            "10VEHCLE0000ACXC": (left * STANDARD_GRAVITY, "m/s**2"),
            "10VEHCRI0000ACXC": (left * 0.8, "g"),
            "11HEAD0000H3ACXA": (left * 3, "g"),  # a dummy's head: never the vehicle
        },
        velocity="50 km/h",
    )
    test = read_test(folder)
    assert test.impact_speed_kmh == pytest.approx(50.0)
    assert test.acceleration_mps2 == pytest.approx(0.9 * left * STANDARD_GRAVITY)
    assert "mean of the vehicle-structure" in test.choice_note and "CFC 180" in test.choice_note
    assert read_test(folder, ReadOptions(channels=(3,))).acceleration_mps2 == pytest.approx(
        3 * left * STANDARD_GRAVITY
    )


def test_cli_preprocess_and_identify_take_an_isomme_test(from_virtual, tmp_path, capsys):
    _, folder = from_virtual
    assert main(["preprocess", str(folder), "--out", str(tmp_path / "pre")]) == 0
    metrics = json.loads((tmp_path / "pre" / "iso1.json").read_text())
    assert metrics["impact_speed_kmh"] == pytest.approx(32.4)
    assert "vehicle CG X accelerometer" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"velocity": "NOVALUE"}, "missing 'Velocity test object 1'"),
        ({"velocity": "15 mph"}, "expected a number (units: M/S, KM/H)"),
        ({"mass": "-3"}, "must be positive"),
        ({"unit": "N"}, "is not an acceleration unit"),
        ({"code": "10VEHCCG0000ACYP"}, "no vehicle X acceleration channel"),
    ],
)
def test_bad_isomme_tests_are_refused(tmp_path, capsys, change, message):
    time_s = np.arange(0, 0.1, 1e-4)
    values = -10 * np.ones_like(time_s)
    folder = write_isomme(
        tmp_path / "bad",
        time_s,
        {change.get("code", CG_X): (values, change.get("unit", "g"))},
        velocity=change.get("velocity", "15"),
        mass=change.get("mass", "1500"),
    )
    code, _, err = run(capsys, "preprocess", folder, "--out", tmp_path / "o")
    assert_refused(code, err, message)
    assert not (tmp_path / "o").exists()


def test_other_configurations_are_refused_for_identification(tmp_path, capsys):
    time_s = np.arange(-0.01, 0.15, 1e-4)
    values = -15 * np.sin(np.clip(time_s, 0, None) * np.pi / 0.1)
    folder = write_isomme(
        tmp_path / "mpdb", time_s, {CG_X: (values, "g")}, "13.9", test_type="MPDB"
    )
    code, _, err = run(capsys, "identify", folder, "--out", tmp_path / "o")
    assert_refused(code, err, "test type MPDB is not a rigid-barrier test")
