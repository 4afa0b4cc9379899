"""Real-world input at the command line: CSV pulses everywhere, test types, options checked
before any work, output folders that never hold half a run, Ctrl-C."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest

import lpm.fit.identify
from lpm.cli import build_parser, main
from lpm.io.atomic import MANIFEST
from lpm.io.reader import ReadOptions, read_test
from lpm.model.vehicle import paper_model
from lpm.signal.filters import check_rate
from tests.test_cli import _edit_ev5


def run(capsys, *argv):
    """Exit status, stdout and stderr of ``lpm argv`` (argparse's exits included)."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def assert_refused(code, err, *expected):
    assert code == 2, err
    assert err.startswith("lpm: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err and "usage:" not in err
    for text in expected:
        assert text in err, (text, err)


def _csv(path: Path, test, sidecar: dict | None = None) -> Path:
    pd.DataFrame(
        {"time [s]": test.time_s, "acceleration [g]": test.acceleration_mps2 / 9.80665}
    ).to_csv(path, index=False, float_format="%.10g")
    if sidecar is not None:
        path.with_suffix(".json").write_text(json.dumps(sidecar))
    return path


# ---- options checked before any work ----------------------------------------------------

BAD_OPTIONS = {
    "epochs 0": (["identify", "--epochs", "0"], "--epochs", "at least 1"),
    "epochs -3": (["identify", "--epochs", "-3"], "--epochs", "at least 1"),
    "starts -1": (["identify", "--starts", "-1"], "--starts", "at least 0"),
    "seed -1": (["identify", "--seed", "-1"], "--seed", "at least 0"),
    "discover seed -1": (["discover", "--seed", "-1"], "--seed", "at least 0"),
    "cfc 77": (["preprocess", "--cfc", "77"], "--cfc", "60, 180, 600, 1000"),
    "v0 inf": (["simulate", "paper", "--v0", "inf"], "--v0", "finite"),
    "v0 nan": (["simulate", "paper", "--v0", "nan"], "--v0", "finite"),
    "v0 1e9": (["simulate", "paper", "--v0", "1e9"], "--v0", "(0, 300] km/h"),
    "v0 1000": (["simulate", "paper", "--v0", "1000"], "--v0", "(0, 300] km/h"),
    "v0 negative": (["identify", "--v0", "-5"], "--v0", "(0, 300] km/h"),
    "sensitivity v0": (["sensitivity", "paper", "--v0", "30", "400"], "--v0", "300"),
    "mass 0": (["identify", "--mass", "0"], "--mass", "positive"),
    "dt 0": (["preprocess", "--dt", "0"], "--dt", "positive"),
    "unknown option": (["identify", "--bogus"], "--bogus"),
}


@pytest.mark.parametrize("case", list(BAD_OPTIONS))
def test_bad_options_are_one_line(case, capsys, tmp_path, monkeypatch):
    argv, *expected = BAD_OPTIONS[case]
    out = tmp_path / ("out.csv" if argv[0] == "simulate" else "out")
    monkeypatch.setattr(lpm.fit.identify, "identify", _no_work)
    code, _, err = run(capsys, *argv, "--out", out)
    assert_refused(code, err, *expected)
    assert not out.exists()


def _no_work(*args, **kwargs):
    raise AssertionError("the work started before the options were checked")


def test_the_main_help_is_printed(capsys):
    """``lpm --help`` lists every command (a stray % in a command's help broke it)."""
    with pytest.raises(SystemExit) as stopped:
        main(["--help"])
    assert stopped.value.code == 0
    out = capsys.readouterr().out
    for command in ("preprocess", "simulate", "identify", "predict", "design", "fleet"):
        assert command in out


def test_verify_takes_one_test_and_repeats():
    parser = build_parser()
    args = parser.parse_args(["identify", "--verify", "A", "B", "C", "D", "--out", "x"])
    assert args.verify == ["A"] and args.tests == ["B", "C", "D"]
    args = parser.parse_args(["identify", "A", "--verify", "B", "C", "--verify", "D", "--out", "x"])
    assert args.verify == ["B", "D"] and args.tests == ["A", "C"]


def test_sampling_check_uses_the_median_interval_with_a_tolerance():
    assert check_rate(1000, 1 / 9999.9999999997) is None
    assert "below 10 x CFC1000" in check_rate(1000, 1 / 9000)


def test_cfc1000_on_v10146(capsys, tmp_path, nhtsa_dir):
    code, stdout, err = run(
        capsys, "preprocess", nhtsa_dir / "v10146", "--cfc", 1000, "--out", tmp_path
    )
    assert code == 0, err
    peak_1000 = pd.read_csv(tmp_path / "v10146.csv")["acceleration [g]"].abs().max()
    code, _, _ = run(capsys, "preprocess", nhtsa_dir / "v10146", "--out", tmp_path / "b")
    peak_180 = pd.read_csv(tmp_path / "b" / "v10146.csv")["acceleration [g]"].abs().max()
    assert peak_1000 > peak_180  # the wider class passes more of the peak


def test_preprocess_speed_of_an_export_is_not_silently_replaced(capsys, tmp_path, virtual_export):
    out = tmp_path / "o"
    code, _, err = run(capsys, "preprocess", virtual_export, "--v0", "30", "--out", out)
    assert_refused(code, err, "32.4 km/h", "--v0 30", "--override-speed")
    assert not out.exists()
    code, _, err = run(capsys, "preprocess", virtual_export, "--mass", "1200", "--out", out)
    assert_refused(code, err, "1591 kg", "--mass 1200", "--override-speed")
    code, stdout, _ = run(
        capsys, "preprocess", virtual_export, "--v0", "30", "--override-speed", "--out", out
    )
    assert code == 0 and "30 km/h" in stdout
    assert pd.read_csv(out / "vt.csv")["velocity [m/s]"].iloc[0] == pytest.approx(30 / 3.6)


def test_version(capsys):
    code, stdout, _ = run(capsys, "--version")
    assert code == 0 and stdout.startswith("lpm ") and stdout.strip() != "lpm"


# ---- CSV pulses and test types -----------------------------------------------------------


def test_csv_pulses_need_speed_and_mass_naming_existing_options(capsys, tmp_path, virtual_export):
    pulse = _csv(tmp_path / "pulse.csv", read_test(virtual_export))
    for command in ("identify", "discover"):
        code, _, err = run(capsys, command, pulse, "--assume-barrier", "--out", tmp_path / "o")
        assert_refused(code, err, "--test-v0 KMH", "pulse.json")
    code, _, err = run(
        capsys,
        "sensitivity",
        "paper",
        "--tests",
        pulse,
        "--assume-barrier",
        "--out",
        tmp_path / "o",
    )
    assert_refused(code, err, "--test-v0 KMH", "pulse.json")
    parser = build_parser()
    for option in ("--v0", "--test-v0", "--mass", "--test-mass"):
        assert any(
            option in action.option_strings for p in _commands(parser) for action in p._actions
        )
    assert not (tmp_path / "o").exists()


def _commands(parser):
    action = next(a for a in parser._actions if a.dest == "command")
    return list(action.choices.values())


def test_csv_and_blank_configuration_need_assume_barrier(capsys, tmp_path, export_copy):
    pulse = _csv(
        tmp_path / "pulse.csv", read_test(export_copy), {"impact_speed_kmh": 32.4, "mass_kg": 1591}
    )
    for argv in (
        ["identify", pulse],
        ["discover", pulse],
        ["sensitivity", "paper", "--tests", pulse],
    ):
        code, _, err = run(capsys, *argv, "--out", tmp_path / "o")
        assert_refused(code, err, "CSV pulse", "--assume-barrier")
    _edit_ev5(export_copy, "TEST", 8, "")
    code, _, err = run(capsys, "identify", export_copy, "--out", tmp_path / "o")
    assert_refused(code, err, "no known test configuration", "--assume-barrier")
    assert not (tmp_path / "o").exists()
    result = lpm.fit.identify.identify(
        [str(export_copy)],
        seed=0,
        epochs=2,
        starts=0,
        read_options=ReadOptions(assume_barrier=True),
    )
    assert any("assumed a rigid-barrier test (--assume-barrier)" in n for n in result.notes)


def test_sensitivity_refuses_a_vehicle_to_vehicle_test(capsys, tmp_path, nhtsa_dir):
    code, _, err = run(
        capsys, "sensitivity", "paper", "--tests", nhtsa_dir / "v07292", "--out", tmp_path / "o"
    )
    assert_refused(code, err, "VTV", "not a rigid-barrier test")
    assert not (tmp_path / "o").exists()


def test_raw_csv_of_v10146_identifies_like_the_export(capsys, tmp_path, nhtsa_dir):
    """The mean of v10146's crossmember channels as a CSV with a sidecar: the same Etot as the
    EV5 export (same seed, same budget)."""
    export = read_test(nhtsa_dir / "v10146")
    pulse = _csv(
        tmp_path / "v10146.csv",
        export,
        {"impact_speed_kmh": export.impact_speed_kmh, "mass_kg": export.mass_kg},
    )
    etots = []
    for argv in ([nhtsa_dir / "v10146"], [pulse, "--assume-barrier"]):
        out = tmp_path / f"out{len(etots)}"
        # Table 1's box: the reading is compared, with the budget of the search it was tuned
        # on (20 epochs, one start, chaotic in its input).
        code, _, err = run(
            capsys,
            "identify",
            *argv,
            "--epochs",
            20,
            "--starts",
            0,
            "--bounds",
            "paper",
            "--out",
            out,
        )
        assert code == 0, err
        etots.append(json.loads((out / "result.json").read_text())["objective"]["total"])
    assert etots[1] == pytest.approx(etots[0], rel=0.03)
    assert etots[0] < 1e-3


def test_csv_identify_with_v0_and_mass(capsys, tmp_path, virtual_export):
    pulse = _csv(tmp_path / "pulse.csv", read_test(virtual_export))
    out = tmp_path / "o"
    code, stdout, err = run(
        capsys,
        "identify",
        pulse,
        "--v0",
        32.4,
        "--mass",
        1591,
        "--assume-barrier",
        "--epochs",
        2,
        "--starts",
        0,
        "--out",
        out,
    )
    assert code == 0, err
    doc = json.loads((out / "result.json").read_text())
    assert doc["objective"]["per_test"][0]["impact_speed_kmh"] == 32.4 and doc["mass_kg"] == 1591
    assert "--assume-barrier" in stdout


# ---- output folders ----------------------------------------------------------------------


@pytest.mark.parametrize("where", ["proc", "through a file", "a file"])
def test_unwritable_out_is_refused_before_the_work(where, capsys, tmp_path, monkeypatch):
    afile = tmp_path / "afile"
    afile.write_text("mine")
    out = {"proc": Path("/proc/x"), "through a file": afile / "x", "a file": afile}[where]
    monkeypatch.setattr(lpm.fit.identify, "identify", _no_work)
    code, _, err = run(capsys, "identify", "--out", out)
    assert_refused(code, err, "--out", str(out))
    assert afile.read_text() == "mine"


def test_a_failed_run_writes_nothing(capsys, tmp_path, virtual_export, monkeypatch):
    from lpm.reports import plots

    def broken(pulse, title, path):
        raise OSError("disk full")

    out = tmp_path / "o"
    monkeypatch.setattr("lpm.cli.plot_pulse", broken)
    with pytest.raises(OSError):
        main(["preprocess", str(virtual_export), "--out", str(out)])
    assert not out.exists() and list(tmp_path.iterdir()) == []
    assert plots.plot_pulse is not broken


def test_a_reused_folder_holds_one_run(capsys, tmp_path, virtual_export, export_copy):
    out = tmp_path / "o"
    out.mkdir()
    (out / "notes.txt").write_text("a user's file")
    renamed = export_copy.parent / "other"
    export_copy.rename(renamed)
    assert run(capsys, "preprocess", virtual_export, "--out", out)[0] == 0
    assert {p.name for p in out.iterdir()} == {"vt.csv", "vt.json", "vt.png", MANIFEST, "notes.txt"}
    assert run(capsys, "preprocess", renamed, "--out", out)[0] == 0
    assert {p.name for p in out.iterdir()} == {
        "other.csv",
        "other.json",
        "other.png",
        MANIFEST,
        "notes.txt",
    }
    assert (out / "notes.txt").read_text() == "a user's file"


def _interrupted(arguments: list[str], trigger: str, delay_s: float) -> tuple[int, str, float]:
    """Run ``lpm ARGUMENTS`` and send SIGINT ``delay_s`` after a stderr line starting with
    ``trigger``: exit status, the whole stderr, seconds from the signal to the exit."""
    process = subprocess.Popen(
        [sys.executable, "-m", "lpm.cli", *arguments],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
        # A shell without job control starts background jobs with SIGINT ignored.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    lines = []
    for line in process.stderr:
        lines.append(line)
        if line.startswith(trigger):
            break
    time.sleep(delay_s)
    sent = time.perf_counter()
    process.send_signal(signal.SIGINT)
    stderr = "".join(lines) + process.communicate(timeout=60)[1]
    return process.returncode, stderr, time.perf_counter() - sent


def assert_stopped(code: int, stderr: str, progress: tuple[str, ...]) -> None:
    """Exit 130, one line of its own, no traceback; only progress lines before it."""
    assert code == 130, stderr
    assert "Traceback" not in stderr and stderr.endswith("lpm: interrupted\n")
    assert stderr.count("lpm: interrupted") == 1
    assert [line for line in stderr.splitlines()[:-1] if not line.startswith(progress)] == []


def test_ctrl_c_during_identify_stops_with_130_and_no_files(tmp_path):
    out = tmp_path / "o"
    arguments = ["identify", "--epochs", "100000", "--starts", "0", "--out", str(out)]
    code, stderr, _ = _interrupted(arguments, "hybrid: start", 1.0)  # in the global stage
    assert_stopped(code, stderr, ("hybrid:", "lpm: compiling"))
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_ctrl_c_while_the_command_imports_its_libraries_is_one_line(tmp_path):
    """The installed ``lpm`` script, interrupted while the command line imports its libraries
    (once NumPy is in, ``-X importtime`` says when; SciPy and CasADi follow): exit 130 and one
    line, no traceback."""
    script = Path(sys.executable).with_name("lpm")
    process = subprocess.Popen(
        [sys.executable, "-X", "importtime", str(script), "identify", "--out", str(tmp_path / "o")],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    for line in process.stderr:
        if line.startswith("import time:") and line.split("|")[-1].strip() == "numpy":
            break  # imported by the command line, inside lpm.main's guard
    process.send_signal(signal.SIGINT)
    stderr = process.communicate(timeout=60)[1]
    said = [line for line in stderr.splitlines() if not line.startswith("import time:")]
    assert process.returncode == 130, stderr[-2000:]
    assert said == ["lpm: interrupted"]
    assert list(tmp_path.iterdir()) == []


def test_simulate_out_must_be_a_file_name(capsys, tmp_path):
    code, _, err = run(capsys, "simulate", "paper", "--v0", 30, "--out", tmp_path)
    assert_refused(code, err, "--out", "is a folder")
    assert list(tmp_path.iterdir()) == []
    code, _, err = run(capsys, "simulate", "paper", "--v0", 30, "--out", tmp_path / "a" / "x.csv")
    assert code == 0, err
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["x.csv", "x.json", "x.png"]


def test_ctrl_c_during_a_discover_refit_stops_with_130_and_no_files(tmp_path):
    """The interrupt lands while the candidates are refitted (Ipopt solves): the command stops
    at once, one line, exit 130, nothing written, instead of counting a failed refit."""
    out = tmp_path / "o"
    code, stderr, _ = _interrupted(
        ["discover", "--out", str(out)], "discover step 1: running, refit 1/", 0.5
    )
    assert_stopped(code, stderr, ("hybrid:", "discover control", "discover step", "lpm: compiling"))
    # At once: the step's remaining refits never finish (a wall-clock bound is a benchmark's).
    assert "discover step 1: finished" not in stderr
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_output_into_a_closed_pipe_ends_without_a_traceback(tmp_path):
    """``lpm simulate ... | head -0``: the reader is gone before anything is printed."""
    out = tmp_path / "x.csv"
    command = [
        sys.executable,
        "-m",
        "lpm.cli",
        "simulate",
        "paper",
        "--v0",
        "30",
        "--out",
        str(out),
    ]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    process.stdout.close()
    stderr = process.stderr.read()
    process.wait(timeout=120)
    assert "Traceback" not in stderr and "BrokenPipeError" not in stderr, stderr
    assert process.returncode == 141
    assert out.exists()  # the outputs were written before the summary


# ---- outputs never replace inputs; options given once ----------------------------------


def test_an_output_over_an_input_is_refused_and_nothing_changes(
    capsys, tmp_path, virtual_export, monkeypatch
):
    """preprocess mydata.csv --out . would write mydata.csv and mydata.json over the pulse and
    its sidecar; simulate m.json --out m.csv would write m.json over the model."""
    monkeypatch.chdir(tmp_path)
    pulse = _csv(
        tmp_path / "mydata.csv",
        read_test(virtual_export),
        {"impact_speed_kmh": 32.4, "mass_kg": 1591},
    )
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    code, _, err = run(capsys, "preprocess", "mydata.csv", "--out", ".")
    assert_refused(code, err, "--out .", "replace the input mydata.csv")
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
    code, _, err = run(capsys, "preprocess", pulse, "--out", tmp_path / "elsewhere")
    assert code == 0, err
    paper = tmp_path / "m.json"
    paper_model().save(paper)
    model = paper.read_bytes()
    code, _, err = run(capsys, "simulate", "m.json", "--v0", "40", "--out", "m.csv")
    assert_refused(code, err, "replace the input m.json")
    assert paper.read_bytes() == model and not (tmp_path / "m.csv").exists()
    # An identify folder: sensitivity writes no model.json, but would remove the previous
    # run's, which is its input -- the message says which.
    folder = tmp_path / "id"
    folder.mkdir()
    paper_model().save(folder / "model.json")
    (folder / ".lpm-outputs.json").write_text('{"written_by": "lpm", "outputs": ["model.json"]}')
    code, _, err = run(capsys, "sensitivity", folder / "model.json", "--out", folder)
    assert_refused(code, err, "removing the previous run's model.json there would delete")
    assert (folder / "model.json").is_file()


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "paper", "--v0", "40", "--v0", "50", "--out", "a.csv"],
        ["predict", "paper", "--v0", "40", "--v0", "50", "--out", "p"],
        ["identify", "--seed", "1", "--seed", "2", "--out", "i"],
    ],
)
def test_an_option_given_twice_is_refused(argv, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = run(capsys, *argv)
    assert_refused(code, err, f"{argv[argv.index('--out') - 2]} given twice")
    assert list(tmp_path.iterdir()) == []


def test_channel_on_a_csv_is_refused(capsys, tmp_path, virtual_export):
    pulse = _csv(
        tmp_path / "p.csv", read_test(virtual_export), {"impact_speed_kmh": 32.4, "mass_kg": 1591}
    )
    code, _, err = run(capsys, "preprocess", pulse, "--channel", "3", "--out", tmp_path / "o")
    assert_refused(code, err, str(pulse), "a CSV pulse has one channel")


def test_an_unstable_step_names_its_cause(capsys, tmp_path):
    """The paper preset's step is stable at 40 km/h; scaled 1e6 times stiffer its spring is not
    (the --scale is named), saved so in a file the file is named, and --dt is named only when
    given."""
    from lpm.model.variant import apply_changes

    stiff, _ = apply_changes(paper_model(), [], [("k4_s", 1e6)])
    limit = stiff.step_limit_s(40.0)
    assert limit < paper_model().dt_s <= paper_model().step_limit_s(40.0)
    out = tmp_path / "a.csv"
    code, _, err = run(
        capsys, "simulate", "paper", "--v0", "40", "--scale", "k4_s=1e6", "--out", out
    )
    assert_refused(code, err, "--scale k4_s=1e+06: makes the model too stiff", f"{limit:.3g} s")
    stiff.save(tmp_path / "stiff.json")
    code, _, err = run(capsys, "simulate", tmp_path / "stiff.json", "--v0", "40", "--out", out)
    assert_refused(code, err, f"{tmp_path / 'stiff.json'}: the model is too stiff for its own step")
    code, _, err = run(
        capsys, "simulate", tmp_path / "stiff.json", "--v0", "40", "--dt", "0.001", "--out", out
    )
    assert_refused(code, err, "--dt: a step of 0.001 s is above")
    assert not out.exists()


def test_onset_is_printed_and_written_and_follows_a_shift_of_the_clock(
    capsys, tmp_path, virtual_export
):
    """The same pulse with its clock started 0.5 s earlier: the detected impact moves by 0.5 s
    and the crush from it stays the same."""
    from dataclasses import replace

    test = read_test(virtual_export)
    sidecar = {"impact_speed_kmh": 32.4, "mass_kg": 1591}
    plain = _csv(tmp_path / "plain.csv", test, sidecar)
    shifted = _csv(tmp_path / "shift.csv", replace(test, time_s=test.time_s + 0.5), sidecar)
    documents = []
    for pulse in (plain, shifted):
        code, out, err = run(capsys, "preprocess", pulse, "--onset", "--out", tmp_path / "o")
        assert code == 0, err
        document = json.loads((tmp_path / "o" / f"{pulse.stem}.json").read_text())
        assert f"impact detected at t = {document['onset_s'] * 1e3:.2f} ms" in out
        documents.append(document)
    assert documents[1]["onset_s"] == pytest.approx(documents[0]["onset_s"] + 0.5, abs=1e-6)
    assert documents[1]["max_crush_m"] == pytest.approx(documents[0]["max_crush_m"], abs=1e-6)


def test_identify_onset_finds_the_impact_of_a_record_whose_clock_is_off(
    virtual_export, tmp_path, capsys
):
    """The same crash as a CSV pulse twice, once with its clock 50 ms late: with ``--onset``
    both identify alike (same global-stage answer), the instant found is in the notes."""
    test = read_test(virtual_export)
    on_time = _csv(tmp_path / "on_time.csv", test, {"impact_speed_kmh": 32.4, "mass_kg": 1591})
    late = replace(test, time_s=test.time_s + 0.05)
    late_csv = _csv(tmp_path / "late.csv", late, {"impact_speed_kmh": 32.4, "mass_kg": 1591})
    budget = ["--stage", "global", "--epochs", "2", "--assume-barrier", "--onset"]
    results = []
    for pulse in (on_time, late_csv):
        out = tmp_path / f"out_{pulse.stem}"
        code, _, err = run(capsys, "identify", pulse, "--out", out, *budget)
        assert code == 0, err
        results.append(json.loads((out / "result.json").read_text()))
    totals = [r["objective"]["total"] for r in results]
    assert totals[1] == pytest.approx(totals[0], rel=1e-6)
    found = [n for n in results[1]["notes"] if "impact detected at t = " in n]
    onset_ms = float(found[0].split("t = ")[1].split(" ms")[0])
    assert 49.0 < onset_ms < 51.0


def test_a_test_given_twice_is_refused_naming_the_repeated_one(virtual_export, tmp_path, capsys):
    pulse = _csv(
        tmp_path / "a.csv", read_test(virtual_export), {"impact_speed_kmh": 32.4, "mass_kg": 1591}
    )
    other = tmp_path / "b"
    other.mkdir()
    twin = _csv(
        other / "a.csv", read_test(virtual_export), {"impact_speed_kmh": 32.4, "mass_kg": 1591}
    )
    code, _, err = run(capsys, "identify", pulse, twin, "--assume-barrier", "--out", tmp_path / "o")
    assert_refused(code, err, str(twin), "a second test named a", str(pulse))
    assert not (tmp_path / "o").exists()


def test_a_verification_test_that_is_also_identified_is_refused(capsys, tmp_path, virtual_export):
    """The same folder given for identification and for verification: one line naming it, exit
    2, before any fit and nothing written (a verification crash must be one the fit has not
    seen); the discovery refuses it alike."""
    for command in ("identify", "discover"):
        out = tmp_path / command
        code, _, err = run(
            capsys, command, str(virtual_export), "--verify", str(virtual_export), "--out", out
        )
        assert code == 2 and len(err.strip().splitlines()) == 1, err
        assert str(virtual_export) in err and "for verification and for identification" in err
        assert not out.exists()
