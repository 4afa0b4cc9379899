"""The command line: outputs, and one clear line with exit status 2 for every bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pandas as pd
import pytest

from lpm.cli import main
from lpm.fit.identify import single_speed_info
from lpm.model.dynamics import largest_stiffness
from lpm.model.equations import characteristics, constants_function
from lpm.model.simulate import simulate
from lpm.model.variant import apply_changes
from lpm.model.vehicle import VehicleModel, paper_model


def run(capsys, *argv):
    code = main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_preprocess_writes_csv_and_figure(capsys, tmp_path, virtual_export):
    out = tmp_path / "out"
    code, stdout, _ = run(capsys, "preprocess", str(virtual_export), "--out", str(out))
    assert code == 0
    frame = pd.read_csv(out / "vt.csv")
    assert list(frame.columns) == [
        "time [s]",
        "acceleration [m/s^2]",
        "acceleration [g]",
        "velocity [m/s]",
        "displacement [m]",
    ]
    assert np.allclose(np.diff(frame["time [s]"]), 1.25e-3)
    assert frame["velocity [m/s]"].iloc[0] == pytest.approx(32.4 / 3.6)
    assert (out / "vt.png").stat().st_size > 10_000
    assert "maximum crush" in stdout and "VECG" in stdout


def test_preprocess_real_test_prints_the_crush(capsys, tmp_path, nhtsa_dir):
    code, stdout, _ = run(capsys, "preprocess", str(nhtsa_dir / "v10146"), "--out", str(tmp_path))
    assert code == 0
    # 0.747 m integrated by forward Euler (GUIDE section 7), whose one-sample lag at 10 kHz is
    # up to 1.6 mm at 57 km/h; the trapezoidal rule gives 0.7459 m, printed in mm.
    assert "745.9" in stdout and "93" in stdout and "94" in stdout
    assert "record ended" in stdout


def test_simulate_paper_and_an_edited_model(capsys, tmp_path):
    out = tmp_path / "paper.csv"
    code, stdout, _ = run(capsys, "simulate", "paper", "--v0", "48.3", "--out", str(out))
    assert code == 0
    frame = pd.read_csv(out)
    assert list(frame.columns) == [
        "time [s]",
        "displacement [m]",
        "velocity [m/s]",
        "acceleration [g]",
    ]
    assert frame["displacement [m]"].max() == pytest.approx(0.377, abs=1e-3)
    assert out.with_suffix(".png").exists()
    from lpm.model.vehicle import paper_model

    data = paper_model().to_dict()
    data["parameters"]["k4_s"] *= 2
    model_path = tmp_path / "model.json"
    model_path.write_text(json.dumps(data))
    edited = tmp_path / "edited.csv"
    assert run(capsys, "simulate", str(model_path), "--v0", "48.3", "--out", str(edited))[0] == 0
    assert pd.read_csv(edited)["displacement [m]"].max() < frame["displacement [m]"].max() - 0.005


def test_console_script_exit_status(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "lpm.cli",
            "preprocess",
            str(tmp_path / "missing"),
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr


def _edit_ev5(folder: Path, section: str, field: int | None, value: str | None) -> None:
    """Set a field of the first record of a section (or drop the section when field is None)."""
    path = folder / "vt.EV5"
    lines = path.read_text().splitlines()
    start = lines.index(f"----- {section} -----")
    if field is None:
        end = next(i for i in range(start + 1, len(lines)) if lines[i].startswith("-----"))
        del lines[start:end]
    else:
        record = lines[start + 1].split("|")
        record[field] = value
        lines[start + 1] = "|".join(record)
    path.write_text("\r\n".join(lines) + "\r\n")


def _edit_channel(folder: Path, edit) -> None:
    path = folder / "vt.001"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(edit(lines)) + "\n")


def _replace_value(lines, text):
    lines[300] = lines[300].split("\t")[0] + "\t" + text
    return lines


def _slow_sampling(folder: Path) -> None:
    _edit_ev5(folder, "INSTRUMENTATION", 16, "1000")
    _edit_channel(
        folder,
        lambda lines: [f"{float(t) * 8:.6f}\t{y}" for t, y in (line.split("\t") for line in lines)],
    )


BAD_INPUTS = {
    "missing path": (lambda f: f.parent / "nowhere", "no such file"),
    "empty folder": (lambda f: [p.unlink() for p in f.iterdir()] and f, "no .EV5 file"),
    "empty EV5": (lambda f: (f / "vt.EV5").write_text("") and f, "empty"),
    "no INSTRUMENTATION": (
        lambda f: _edit_ev5(f, "INSTRUMENTATION", None, None),
        "INSTRUMENTATION",
    ),
    "missing channel": (lambda f: (f / "vt.001").unlink(), "missing channel file"),
    "truncated channel": (lambda f: _edit_channel(f, lambda lines: lines[:-10]), "truncated"),
    "non-numeric sample": (
        lambda f: _edit_channel(f, lambda ls: _replace_value(ls, "abc")),
        "non-numeric",
    ),
    "NaN sample": (lambda f: _edit_channel(f, lambda ls: _replace_value(ls, "nan")), "NaN"),
    "times disagree with DELT": (lambda f: _edit_ev5(f, "INSTRUMENTATION", 16, "100"), "DELT"),
    "missing impact speed": (lambda f: _edit_ev5(f, "TEST", 14, ""), "impact speed"),
    "zero mass": (lambda f: _edit_ev5(f, "VEHICLE", 10, "0"), "mass"),
    "missing mass": (lambda f: _edit_ev5(f, "VEHICLE", 10, ""), "mass"),
    "only failed channels": (lambda f: _edit_ev5(f, "INSTRUMENTATION", 17, "CF"), "no usable"),
    "binary garbage": (lambda f: (f / "vt.EV5").write_bytes(bytes(range(256)) * 8), "binary"),
    "corrupt zip": (
        lambda f: (f.parent / "vt.zip").write_bytes(b"PK\x03\x04garbage" * 50),
        "corrupt zip",
    ),
    "sampling too slow": (_slow_sampling, "below 10 x CFC180"),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_gives_one_line_and_writes_nothing(case, capsys, export_copy, tmp_path):
    breaker, expected = BAD_INPUTS[case]
    target = breaker(export_copy)
    if case == "corrupt zip":
        target = export_copy.parent / "vt.zip"
    path = target if isinstance(target, Path) else export_copy
    out = tmp_path / "out"
    code, stdout, stderr = run(capsys, "preprocess", str(path), "--out", str(out))
    assert code == 2
    assert stderr.startswith("lpm: error: ") and stderr.count("\n") == 1
    assert expected.lower() in stderr.lower()
    assert str(path.name) in stderr or "vt" in stderr
    assert not out.exists()


def test_bad_model_file(capsys, tmp_path):
    bad = tmp_path / "model.json"
    bad.write_text("{not json")
    code, _, stderr = run(
        capsys, "simulate", str(bad), "--v0", "30", "--out", str(tmp_path / "x.csv")
    )
    assert code == 2 and "not JSON" in stderr and not (tmp_path / "x.csv").exists()
    bad.write_text(json.dumps({"parameters": {"k1_s": 1}}))
    code, _, stderr = run(
        capsys, "simulate", str(bad), "--v0", "30", "--out", str(tmp_path / "x.csv")
    )
    assert code == 2 and "missing key parameters.k2_s" in stderr


@pytest.mark.parametrize(
    ("key", "value", "expected"),
    [
        ("k3_s", -70000, "k3_s = -70000: a spring height must be non-negative"),
        ("c2_s", -1.0, "c2_s = -1: a damper height must be non-negative"),
        ("p1_s", 1.5, "p1_s = 1.5: a breakpoint fraction must be in [0, 1]"),
        ("p1_s", 0.6, "p1_s = 0.6 > p2_s = 0.459: the breakpoints must be in order"),
        ("h2_k", -2.0, "h2_k = -2: a scaling must be non-negative"),
        ("k3_s", "70000", 'parameters.k3_s must be a number, got "70000"'),
        ("k3_s", True, "parameters.k3_s must be a number, got true"),
        ("mass_kg", 0, "mass_kg = 0 must be positive"),
        ("mass_kg", "1591", 'mass_kg must be a number, got "1591"'),
        ("effects", ["no_such_effect"], "unknown effect 'no_such_effect'"),
        ("format", "lpm-two-mass-9", 'format "lpm-two-mass-9" is not this version\'s'),
        ("cest", {"a": 0.0, "b": 0.0, "c": -0.7}, "cest gives a maximum crush of -0.7 m at"),
        ("cest", {"a": 0.0, "b": 0.0, "c": 0.0}, "cest gives a maximum crush of 0 m at"),
    ],
)
def test_unphysical_model_values_are_refused_naming_file_and_key(
    capsys, tmp_path, key, value, expected
):
    document = paper_model().to_dict()
    if key in document["parameters"]:
        document["parameters"][key] = value
    else:
        document[key] = value
    bad = tmp_path / "model.json"
    bad.write_text(json.dumps(document))
    code, out, stderr = run(
        capsys, "simulate", str(bad), "--v0", "30", "--out", str(tmp_path / "x.csv")
    )
    assert code == 2 and not out
    assert stderr.count("\n") == 1 and str(bad) in stderr and expected in stderr, stderr
    assert not (tmp_path / "x.csv").exists()


@pytest.mark.parametrize(
    ("options", "expected"),
    [
        (["--dt", "0.05"], "above the euler stability limit of this model"),
        (["--dt", "0.08", "--integrator", "rk4"], "above the rk4 stability limit of this model"),
        (["--dt", "1e-7"], "steps (at most 1,000,000)"),
    ],
)
def test_simulate_refuses_a_step_the_scheme_cannot_take(capsys, tmp_path, options, expected):
    out = tmp_path / "x.csv"
    code, stdout, stderr = run(
        capsys, "simulate", "paper", "--v0", "48.3", "--out", str(out), *options
    )
    assert code == 2 and not stdout and stderr.count("\n") == 1
    assert stderr.startswith("lpm: error: --dt: ") and expected in stderr, stderr
    assert not out.exists()


@pytest.mark.parametrize("integrator", ["euler", "averaged"])
def test_the_stability_limit_is_where_the_scheme_blows_up(integrator):
    """Just below the limit the crash is bounded; well above it the scheme diverges (the
    limit is a property of the scheme, computed independently of a simulation)."""
    model = replace(paper_model(), integrator=integrator)
    limit = model.step_limit_s(48.3)
    below = simulate(replace(model, dt_s=0.9 * limit), 48.3, duration_s=1.0)
    above = simulate(replace(model, dt_s=1.5 * limit), 48.3, duration_s=1.0)
    assert np.max(np.abs(below.displacement_m)) < 2.0
    assert np.max(np.abs(above.displacement_m)) > 100 * np.max(np.abs(below.displacement_m))


def test_simulate_and_predict_run_a_model_of_the_averaged_scheme(capsys, tmp_path):
    """``lpm identify``'s default scheme: its step limit is checked like Euler's (a KeyError
    before the averaged scheme had one)."""
    path = tmp_path / "averaged.json"
    replace(paper_model(), integrator="averaged").save(path)
    code, _, stderr = run(
        capsys, "simulate", str(path), "--v0", "40", "--out", str(tmp_path / "s.csv")
    )
    assert code == 0, stderr
    simulated = pd.read_csv(tmp_path / "s.csv")
    expected = simulate(replace(paper_model(), integrator="averaged"), 40.0)
    assert simulated["displacement [m]"].max() == pytest.approx(expected.displacement_m.max())
    code, _, stderr = run(capsys, "predict", str(path), "--v0", "40", "--out", str(tmp_path / "p"))
    assert code == 0, stderr


def test_simulate_warns_when_extrapolating(capsys, tmp_path):
    code, _, stderr = run(
        capsys, "simulate", "paper", "--v0", "60", "--out", str(tmp_path / "a.csv")
    )
    assert code == 0 and "extrapolating" in stderr and "15.5-48.3 km/h" in stderr
    code, _, stderr = run(
        capsys, "simulate", "paper", "--v0", "30", "--out", str(tmp_path / "b.csv")
    )
    assert code == 0 and "extrapolating" not in stderr
    single = replace(
        paper_model(),
        scaling_speeds_kmh=(56.09, 57.09, 58.09),
        parameter_info=single_speed_info(57.09),
    )
    single.save(tmp_path / "single.json")
    code, _, stderr = run(
        capsys,
        "simulate",
        str(tmp_path / "single.json"),
        "--v0",
        "30",
        "--out",
        str(tmp_path / "c.csv"),
    )
    assert code == 0 and "extrapolating" in stderr and "57.09 km/h only" in stderr


def test_the_step_limit_counts_the_spring_force_tangent():
    """The spring force k(x) x stiffens faster than its node heights where k rises: the
    largest tangent stiffness equals central differences of the force curve itself."""
    model, _ = apply_changes(paper_model(), [], [("k4_s", 40.0)])
    for speed_kmh in (15.5, 48.3):
        q = np.asarray(
            constants_function("smooth")(
                model.theta, speed_kmh, model.cest.as_array(), np.array(model.scaling_speeds_kmh)
            )
        ).ravel()
        x = np.linspace(1e-4, 1.2 * q[12], 20001)
        spring = np.asarray(
            [float(characteristics(u, ca.DM(q), "smooth", 1e-9)[0]) * u for u in x]
        ).ravel()
        by_differences = np.max(np.gradient(spring, x))
        assert largest_stiffness(q) == pytest.approx(by_differences, rel=2e-3)
        assert largest_stiffness(q) > 1.5 * q[0:4].max()


def test_a_stiffened_variant_below_the_node_limit_is_refused_or_never_diverges(
    capsys, tmp_path, monkeypatch
):
    """k4_s x 4000 on the paper's car: its node heights allow the step, its force's tangent
    does not (it diverged to 1e149 with exit 0 before); with the limit switched off, the
    divergence itself (over a fixed second) is refused, nothing written."""
    out = tmp_path / "s.csv"
    code, _, stderr = run(
        capsys, "simulate", "paper", "--v0", "40", "--scale", "k4_s=4000", "--out", str(out)
    )
    assert code == 2 and "--scale k4_s=4000: makes the model too stiff" in stderr
    monkeypatch.setattr(VehicleModel, "step_limit_s", lambda self, v: float("inf"))
    code, _, stderr = run(
        capsys,
        "simulate",
        "paper",
        "--v0",
        "40",
        "--scale",
        "k4_s=4000",
        "--duration",
        "1",
        "--out",
        str(out),
    )
    assert code == 2 and "the simulation diverged" in stderr, stderr
    assert list(tmp_path.iterdir()) == []
