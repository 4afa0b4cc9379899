"""CSV pulses as engineers export them: every naming, unit and sign convention reads to the
pulse of the canonical CSV; refusals list the columns found and the names accepted."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from lpm.cli import main
from lpm.errors import LpmInputError
from lpm.fit.identify import identify, simulate_like
from lpm.fit.local_stage import KEPT_START_GAIN
from lpm.fleet_run import read_manifest, read_options
from lpm.io.reader import ReadOptions, barrier_note, read_test
from lpm.signal.preprocess import preprocess
from lpm.units import STANDARD_GRAVITY

SPEED, MASS = 32.4, 1591.0
FOOT_M = 0.3048


@pytest.fixture(scope="module")
def canonical(virtual_export, tmp_path_factory):
    """The virtual export as the canonical CSV (``time [s]``, ``acceleration [g]``), read."""
    test = read_test(virtual_export)
    path = tmp_path_factory.mktemp("canonical") / "pulse.csv"
    pd.DataFrame(
        {"time [s]": test.time_s, "acceleration [g]": test.acceleration_mps2 / STANDARD_GRAVITY}
    ).to_csv(path, index=False, float_format="%.12g")
    return read_test(path, ReadOptions(impact_speed_kmh=SPEED, mass_kg=MASS))


def _write(tmp_path, name, columns):
    path = tmp_path / name
    pd.DataFrame(columns).to_csv(path, index=False, float_format="%.12g")
    return path


def _conventions(t_s, a_mps2):
    """(file name, columns, options): each convention of the issue, in its own units."""
    g = a_mps2 / STANDARD_GRAVITY
    return [
        ("plain.csv", {"time": t_s, "acceleration": g}, {}),  # units by the energy balance
        ("t_a.csv", {"t": t_s, "a": a_mps2}, {}),
        ("nhtsa.csv", {"t_s": t_s, "accel_mps2": a_mps2}, {}),
        ("accel_g.csv", {"Time [s]": t_s, "accel_g": g}, {}),
        ("ms.csv", {"time [ms]": 1e3 * t_s, "acceleration [m/s2]": a_mps2}, {}),
        ("unicode.csv", {"Time [s]": t_s, "acceleration [m/s²]": a_mps2}, {}),
        ("caret.csv", {"time [s]": t_s, "acceleration [m/s^2]": a_mps2}, {}),
        ("big_g.csv", {"Time [s]": t_s, "Acceleration [G]": g}, {}),
        ("feet.csv", {"time": t_s, "accel": a_mps2 / FOOT_M}, {"units": "ft/s^2"}),
        ("feet_named.csv", {"time": t_s, "acceleration [ft/s^2]": a_mps2 / FOOT_M}, {}),
        (
            "decel.csv",
            {"time [s]": t_s, "deceleration [g]": -g},
            {"accel_columns": ("deceleration [g]",)},
        ),
        ("decel_auto.csv", {"t_s": t_s, "accel_g": -g}, {}),
        ("decel_forced.csv", {"t_s": t_s, "accel_g": -g}, {"sign": "deceleration"}),
        (
            "named.csv",
            {"clock": 1e3 * t_s, "x": g},
            {"time_column": "clock", "accel_columns": ("x",), "time_units": "ms", "units": "g"},
        ),
        # two sensors, the signal plus and minus a disturbance: their mean is the signal
        (
            "two.csv",
            {
                "t": t_s,
                "accel left [g]": g + 0.5 * np.sin(300 * t_s),
                "accel right [g]": g - 0.5 * np.sin(300 * t_s),
            },
            {},
        ),
        # one signal in two units (as lpm preprocess writes it) counts once
        (
            "both_units.csv",
            {"time [s]": t_s, "acceleration [m/s^2]": a_mps2, "acceleration [g]": g},
            {},
        ),
    ]


def test_every_convention_reads_to_the_canonical_pulse(canonical, tmp_path):
    reference = preprocess(canonical)
    for name, columns, options in _conventions(canonical.time_s, canonical.acceleration_mps2):
        path = _write(tmp_path, name, columns)
        test = read_test(path, ReadOptions(impact_speed_kmh=SPEED, mass_kg=MASS, **options))
        assert np.allclose(test.time_s, canonical.time_s, rtol=0, atol=1e-12), name
        assert np.allclose(
            test.acceleration_mps2, canonical.acceleration_mps2, rtol=1e-9, atol=1e-9
        ), name
        done = preprocess(test)
        assert np.allclose(
            done.pulse.displacement_m, reference.pulse.displacement_m, rtol=0, atol=1e-9
        ), name


def test_the_reading_is_stated(canonical, tmp_path):
    t, a = canonical.time_s, canonical.acceleration_mps2
    plain = _write(tmp_path, "plain.csv", {"time": t, "acceleration": a / STANDARD_GRAVITY})
    note = read_test(plain, ReadOptions(impact_speed_kmh=SPEED, mass_kg=MASS)).choice_note
    assert "'acceleration' states no unit: g by the energy balance" in note
    assert "time column 'time' states no unit: taken in s" in note
    assert "sign: forward positive (SAE J211, NHTSA) by the energy balance" in note
    decel = _write(tmp_path, "decel.csv", {"t_s": t, "accel_g": -a / STANDARD_GRAVITY})
    note = read_test(decel, ReadOptions(impact_speed_kmh=SPEED, mass_kg=MASS)).choice_note
    assert "sign: deceleration positive by the energy balance" in note and "negated" in note


@pytest.mark.parametrize(
    ("columns", "options", "expected"),
    [
        (
            {"Zeit": [0, 1, 2], "acceleration [g]": [0, 1, 2]},
            {},
            ["no time column", "'Zeit'", "time [ms]", "--time-column"],
        ),
        (
            {"time [s]": [0, 1, 2], "Beschl": [0, 1, 2]},
            {},
            ["no acceleration column", "'Beschl'", "accel_mps2", "--accel-column"],
        ),
        ({"t": [0, 1, 2], "time": [0, 1, 2], "a": [0, 1, 2]}, {}, ["several time columns"]),
        ({"t": [0, 1, 2], "a [furlong]": [0, 1, 2]}, {}, ["unknown unit 'furlong'"]),
        ({"t": [0, 1, 2], "a [g]": [0, 1, 2]}, {"units": "m/s^2"}, ["is in g; --units m/s^2"]),
        ({"t": [0, 1, 2], "a [g]": [0, 1, 2]}, {"time_column": "x"}, ["no column 'x'", "'t'"]),
        # a flat record: no velocity change tells the sign
        ({"t": [0, 0.001, 0.002], "a [g]": [0, 0, 0]}, {}, ["--sign forward"]),
        # 10 000 s of record: a unit-less time column in ms
        ({"t": [0, 5000, 10000], "a [g]": [0, 1, 2]}, {}, ["--time-units"]),
    ],
)
def test_refusals_list_columns_and_accepted_names(tmp_path, columns, options, expected):
    path = _write(tmp_path, "bad.csv", columns)
    with pytest.raises(LpmInputError) as caught:
        read_test(path, ReadOptions(impact_speed_kmh=SPEED, mass_kg=MASS, **options))
    for text in expected:
        assert text in str(caught.value), (text, str(caught.value))


def test_cli_refusal_is_one_line(tmp_path, capsys):
    path = _write(tmp_path, "bad.csv", {"Zeit": [0, 1, 2], "g": [0, 1, 2]})
    code = main(
        [
            "preprocess",
            str(path),
            "--test-v0",
            "30",
            "--test-mass",
            "1000",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "'Zeit', 'g'" in err and "accepted" in err
    assert not (tmp_path / "o").exists()


def test_csv_options_on_an_export_are_refused(virtual_export):
    with pytest.raises(LpmInputError, match="--units: for CSV pulses"):
        read_test(virtual_export, ReadOptions(units="g"))


def test_sidecar_barrier_and_filter_class(canonical, tmp_path):
    t, a = canonical.time_s, canonical.acceleration_mps2
    path = _write(tmp_path, "pulse.csv", {"t_s": t, "accel_mps2": a})
    path.with_suffix(".json").write_text(
        json.dumps(
            {"impact_speed_kmh": SPEED, "mass_kg": MASS, "barrier": True, "filter_class": 1000}
        )
    )
    test = read_test(path)
    assert test.is_barrier and barrier_note(test, "pulse", ReadOptions(), "identified") == ""
    assert "already filtered to CFC 1000 (sidecar)" in test.choice_note
    path.with_suffix(".json").write_text(
        json.dumps({"impact_speed_kmh": SPEED, "mass_kg": MASS, "barrier": "yes"})
    )
    with pytest.raises(LpmInputError, match="barrier must be true or false"):
        read_test(path)


def test_fleet_manifest_gives_barrier_and_reading_options(canonical, tmp_path):
    t, a = canonical.time_s, canonical.acceleration_mps2
    _write(tmp_path, "odd.csv", {"clock": 1e3 * t, "x": -a / STANDARD_GRAVITY})
    (tmp_path / "m.csv").write_text(
        "vehicle,test,role,v0_kmh,mass_kg,barrier,time_column,accel_column,units,time_units,"
        f"sign\ncar,odd.csv,identify,{SPEED},{MASS},true,clock,x,g,ms,deceleration\n"
    )
    (task,) = read_manifest(tmp_path / "m.csv")
    options = read_options(task, _settings())
    test = read_test(task.paths("identify")[0], options)
    assert np.allclose(test.acceleration_mps2, a, rtol=1e-9, atol=1e-9)
    assert barrier_note(test, "odd", options.for_path(task.paths("identify")[0]), "x")
    (tmp_path / "bad.csv").write_text(
        f"vehicle,test,role,v0_kmh,mass_kg,barrier\ncar,odd.csv,identify,{SPEED},{MASS},maybe\n"
    )
    with pytest.raises(LpmInputError, match="barrier must be true or false"):
        read_manifest(tmp_path / "bad.csv")
    (tmp_path / "bad2.csv").write_text(
        f"vehicle,test,role,v0_kmh,mass_kg,units\ncar,odd.csv,identify,{SPEED},{MASS},furlong\n"
    )
    with pytest.raises(LpmInputError, match="units 'furlong' is not one of"):
        read_manifest(tmp_path / "bad2.csv")


def _settings():
    from lpm.fleet_run import FleetSettings

    return FleetSettings()


def _accent_conventions(test, folder):
    """The Accent's pulse in the canonical CSV and in another tool's deceleration-positive
    export (``Time [ms]``, ``Acceleration [G]``)."""
    g = test.acceleration_mps2 / STANDARD_GRAVITY
    canonical = _write(folder, "c.csv", {"time [s]": test.time_s, "acceleration [g]": g})
    flipped = _write(folder, "f.csv", {"Time [ms]": 1e3 * test.time_s, "Acceleration [G]": -g})
    return canonical, flipped


def test_the_real_accent_export(accent_csv, tmp_path):
    """NHTSA 7504 as Ryvexuz/crash-sim exports it (``t_s,accel_mps2``, forward positive):
    read as it is, its SOURCE.md's velocity change (58.1 km/h over the record) and sign; the
    same pulse from the canonical CSV and from the deceleration-positive one."""
    options = ReadOptions(impact_speed_kmh=56.2, mass_kg=1330)
    test = read_test(accent_csv, options)
    assert test.time_s.size == 3200 and test.sample_interval_s == pytest.approx(1e-4)
    assert "forward positive (SAE J211, NHTSA) by the energy balance" in test.choice_note
    assert "-58.1 km/h" in test.choice_note
    reference = preprocess(test).pulse.displacement_m
    for path in _accent_conventions(test, tmp_path):
        other = preprocess(read_test(path, options)).pulse.displacement_m
        assert np.allclose(other, reference, rtol=0, atol=1e-9), path.name


def test_the_real_accent_gives_one_model_in_every_convention(accent_csv, tmp_path):
    """The Accent identified from its export as it is, from the canonical CSV and from the
    deceleration-positive one in ms and G: the same model, as far as the Ipopt stage resolves
    one (Etot within its tolerance KEPT_START_GAIN, 1e-8; measured 7e-10 apart), every
    parameter within 1e-5 of its bound span (measured 2e-6) and the crash within 1 um."""
    options = ReadOptions(impact_speed_kmh=56.2, mass_kg=1330, assume_barrier=True)
    paths = [accent_csv, *_accent_conventions(read_test(accent_csv, options), tmp_path)]
    results = [identify([str(path)], seed=0, read_options=options) for path in paths]
    reference = results[0]
    span = reference.problem.upper - reference.problem.lower
    etot = float(np.sum(reference.per_test_errors()))
    crash = simulate_like(reference.model, reference.identification[0]).displacement_m
    for path, result in zip(paths[1:], results[1:], strict=True):
        assert abs(float(np.sum(result.per_test_errors())) - etot) <= KEPT_START_GAIN, path
        assert np.all(np.abs(result.model.values - reference.model.values) <= 1e-5 * span), path
        other = simulate_like(result.model, result.identification[0]).displacement_m
        assert np.max(np.abs(other - crash)) <= 1e-6, path
