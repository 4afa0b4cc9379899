"""lpm fleet: a virtual fleet on Dask, one broken vehicle, resume, refusals, a real cluster."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import multiprocessing as mp
import os
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import lpm
from lpm.cli import main
from lpm.fit import set_thread_budget, usable_cores
from lpm.fit.identify import identify
from lpm.fleet_run import FleetSettings, read_manifest, read_options, task_digest
from lpm.model.parameters import PARAMETER_NAMES
from lpm.model.vehicle import paper_model
from lpm.synth import SensorNoise, VirtualTestSpec, write_virtual_test

BUDGET = ("--epochs", "3", "--starts", "0", "--assume-barrier")  # gamma is a CSV pulse
QUIET = SensorNoise(noise_g=0.05, ringing_g=0.5)


def _export(folder: Path, speed_kmh: float, seed: int, mass_kg: float = 1500.0) -> Path:
    model = dataclasses.replace(paper_model(), mass_kg=mass_kg)
    spec = VirtualTestSpec(model, speed_kmh, noise=QUIET, record_s=0.15)
    return write_virtual_test(spec, folder, seed=seed)


def _csv_pulse(export: Path, path: Path) -> Path:
    """The export's accelerometer channel as a CSV pulse (the same numbers)."""
    channel = pd.read_csv(export / f"{export.name}.001", sep="\t", header=None, dtype=str)
    channel.columns = ["time [s]", "acceleration [g]"]
    channel.to_csv(path, index=False)
    return path


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory) -> Path:
    """Three vehicles (one with a corrupt export) and one given as a CSV pulse."""
    root = tmp_path_factory.mktemp("fleet")
    data = root / "data"
    _export(data / "alpha_30", 30.0, 1)
    _export(data / "alpha_50", 50.0, 2)
    _export(data / "alpha_40", 40.0, 3)
    _export(data / "beta_45", 45.0, 4, mass_kg=1250.0)
    broken = _export(data / "broken_40", 40.0, 5)
    (broken / "broken_40.EV5").write_text("not an EV5 export\n")
    gamma = _export(data / "gamma_35", 35.0, 6, mass_kg=1100.0)
    _csv_pulse(gamma, data / "gamma_35.csv")
    (root / "fleet.csv").write_text(
        "vehicle,test,role,v0_kmh,mass_kg\n"
        "alpha,data/alpha_30,identify,,\n"
        "alpha,data/alpha_50,identify,,\n"
        "alpha,data/alpha_40,verify,,\n"
        "beta,data/beta_45,identify,,\n"
        "broken,data/broken_40,identify,,\n"
        f"gamma,{data / 'gamma_35.csv'},identify,35,1100\n"
    )
    return root


@pytest.fixture(scope="module")
def first_run(fleet_dir):
    """``lpm fleet`` on a local cluster of 2 workers: exit status, output and the table."""
    out = fleet_dir / "out"
    argv = ["fleet", str(fleet_dir / "fleet.csv"), "--out", str(out), "--workers", "2", *BUDGET]
    code = main(argv)
    return code, out, pd.read_csv(out / "fleet.csv", keep_default_na=False, na_values=[""])


def _expected(fleet_dir: Path, identification: list[str], verification: list[str]):
    paths = [
        [str((fleet_dir / "data" / name).resolve()) for name in names]
        for names in (identification, verification)
    ]
    return identify(*paths, seed=0, epochs=3, starts=0)


def test_fleet_rows_errors_and_outputs(first_run):
    code, out, table = first_run
    assert code == 1  # one vehicle failed
    assert list(table["vehicle"]) == ["alpha", "beta", "broken", "gamma"]
    assert list(table["status"]) == ["ok", "ok", "error", "ok"]
    broken = table.set_index("vehicle").loc["broken"]
    assert "broken_40" in broken["error"] and "\n" not in broken["error"]
    assert np.isnan(broken["Etot"])
    assert list(table["n_tests"]) == [3, 1, 1, 1]
    assert table.set_index("vehicle").loc["alpha", "impact_speeds_kmh"] == "30;50"
    assert list(table.columns[-len(PARAMETER_NAMES) :]) == list(PARAMETER_NAMES)
    for vehicle in ("alpha", "beta", "gamma"):
        assert {"result.json", "model.json", "report.md", "fleet-task.json"} <= {
            p.name for p in (out / vehicle).iterdir()
        }
    report = (out / "report.md").read_text()
    assert "broken" in report and "3 identified, 1 failed" in report
    for figure in ("fleet_parameters.png", "fleet_errors.png", "fleet_crush.png"):
        assert (out / figure).stat().st_size > 10_000
    if importlib.util.find_spec("pyarrow"):  # the optional `parquet` extra
        parquet = pd.read_parquet(out / "fleet.parquet")
        assert parquet["Etot"].equals(pd.read_csv(out / "fleet.csv")["Etot"])
    else:
        assert not (out / "fleet.parquet").exists()
    tests = pd.read_csv(out / "fleet-tests.csv")
    assert sorted(tests["test"]) == ["alpha_30", "alpha_40", "alpha_50", "beta_45", "gamma_35"]


def test_each_vehicle_equals_identify_alone(fleet_dir, first_run):
    _, out, table = first_run
    rows = table.set_index("vehicle")
    for vehicle, identification, verification in (
        ("alpha", ["alpha_30", "alpha_50"], ["alpha_40"]),
        ("beta", ["beta_45"], []),
    ):
        alone = _expected(fleet_dir, identification, verification)
        etot = float(np.sum(alone.per_test_errors()))
        assert rows.loc[vehicle, "Etot"] == pytest.approx(etot, rel=1e-12)
        fleet_theta = rows.loc[vehicle, list(PARAMETER_NAMES)].to_numpy(dtype=float)
        np.testing.assert_allclose(fleet_theta, alone.model.theta, rtol=1e-12, atol=0)
        assert rows.loc[vehicle, "mass_kg"] == alone.model.mass_kg
        assert rows.loc[vehicle, "integrator"] == alone.model.integrator == "averaged"
        if verification:
            verify_e = sum(alone.verification_errors())
            assert rows.loc[vehicle, "verification_E"] == pytest.approx(verify_e, rel=1e-12)
        saved = json.loads((out / vehicle / "result.json").read_text())
        assert saved["objective"]["total"] == pytest.approx(etot, rel=1e-12)
        # alpha (two speeds) and beta (one) are warned so; the row carries result.json's
        # warnings, and its notes apart.
        assert saved["warnings"]
        assert rows.loc[vehicle, "warnings"].startswith("; ".join(saved["warnings"]))
        assert rows.loc[vehicle, "notes"] == "; ".join(saved["notes"])


def test_csv_pulse_takes_the_manifest_speed_and_mass(fleet_dir, first_run):
    """gamma is a CSV copy of an EV5 export's channel: same answer as the export itself."""
    _, _, table = first_run
    gamma = table.set_index("vehicle").loc["gamma"]
    assert gamma["mass_kg"] == 1100.0 and gamma["impact_speeds_kmh"] == "35"
    alone = _expected(fleet_dir, ["gamma_35"], [])
    assert gamma["Etot"] == pytest.approx(float(np.sum(alone.per_test_errors())), rel=1e-12)
    np.testing.assert_allclose(
        gamma[list(PARAMETER_NAMES)].to_numpy(float), alone.model.theta, rtol=1e-12
    )


def test_rerun_skips_everything(fleet_dir, first_run, capsys):
    code, out, table = first_run
    capsys.readouterr()
    written = {p: p.stat().st_mtime_ns for p in out.glob("*/*") if p.name != "fleet-task.json"}
    again = main(["fleet", str(fleet_dir / "fleet.csv"), "--out", str(out), *BUDGET])
    printed = capsys.readouterr().out
    assert again == code
    assert "4 skipped (unchanged), 0 to run" in printed
    assert {p: p.stat().st_mtime_ns for p in written} == written  # no vehicle was redone
    rerun = pd.read_csv(out / "fleet.csv", keep_default_na=False, na_values=[""])
    pd.testing.assert_frame_equal(rerun, table)
    api = lpm.fleet(fleet_dir / "fleet.csv", out, epochs=3, starts=0, assume_barrier=True)
    assert api.attrs["skipped"] == 4
    assert list(api["status"]) == list(table["status"])
    np.testing.assert_array_equal(api[list(PARAMETER_NAMES)], table[list(PARAMETER_NAMES)])


def test_digest_follows_content_and_settings(fleet_dir, tmp_path):
    shutil.copytree(fleet_dir / "data" / "beta_45", tmp_path / "beta_45")
    (tmp_path / "m.csv").write_text("vehicle,test,role\nbeta,beta_45,identify\n")
    (task,) = read_manifest(tmp_path / "m.csv")
    settings = FleetSettings(epochs=3, starts=0)
    before = task_digest(task, settings)
    assert task_digest(task, FleetSettings(epochs=3, starts=0)) == before
    assert task_digest(task, FleetSettings(seed=1, epochs=3, starts=0)) != before
    other_scheme = FleetSettings(epochs=3, starts=0, integrator="euler")
    assert task_digest(task, other_scheme) != before
    assert task_digest(task, FleetSettings(epochs=3, starts=0, cest="absolute")) != before
    for reading in ({"onset": True}, {"keep_offset": True}):
        other = FleetSettings(epochs=3, starts=0, **reading)
        assert task_digest(task, other) != before
        options = read_options(task, other)
        assert (options.detect_onset, options.keep_offset) == (
            reading.get("onset", False),
            reading.get("keep_offset", False),
        )
    channel = tmp_path / "beta_45" / "beta_45.001"
    channel.write_text(channel.read_text().replace("\t0.", "\t1.", 1))
    assert task_digest(task, settings) != before


def test_csv_pulse_with_sidecar_needs_no_manifest_values(tmp_path):
    """A CSV pulse's speed and mass may come from its sidecar, as for `lpm identify`; the
    sidecar is part of the resume hash."""
    pulse, sidecar = tmp_path / "sled.csv", tmp_path / "sled.json"
    pulse.write_text("time [s],acceleration [g]\n0,0\n0.001,-20\n")
    sidecar.write_text('{"impact_speed_kmh": 50, "mass_kg": 1400}')
    (tmp_path / "m.csv").write_text("vehicle,test,role\nsled,sled.csv,identify\n")
    (task,) = read_manifest(tmp_path / "m.csv")
    assert task.tests[0].impact_speed_kmh is None and task.tests[0].mass_kg is None
    settings = FleetSettings(epochs=3, starts=0)
    before = task_digest(task, settings)
    sidecar.write_text('{"impact_speed_kmh": 56, "mass_kg": 1400}')
    assert task_digest(task, settings) != before


@pytest.mark.parametrize(
    ("manifest", "message"),
    [
        ("vehicle,test\na,data/alpha_30\n", "missing column(s) role"),
        ("vehicle,test,role\na,data/alpha_30,fit\n", "line 2: role 'fit'"),
        ("vehicle,test,role\na,data/alpha_30,verify\n", "vehicle a has no identify test"),
        ("vehicle,test,role\n../a,data/alpha_30,identify\n", "cannot name a folder"),
        ("vehicle,test,role,v0_kmh\na,x.csv,identify,50\n", "needs both v0_kmh and mass_kg"),
        ("vehicle,test,role\na,x.csv,identify\n", "needs v0_kmh and mass_kg (or a sidecar x.json)"),
        ("vehicle,test,role,v0_kmh,mass_kg\na,x.csv,identify,fast,1\n", "positive number"),
        ("vehicle,test,role,speed\na,data/alpha_30,identify,1\n", "unknown column(s) speed"),
        ("vehicle,test,role\n", "no vehicle listed"),
    ],
)
def test_malformed_manifest_is_refused(fleet_dir, tmp_path, capsys, manifest, message):
    path = fleet_dir / f"bad-{abs(hash(manifest))}.csv"
    path.write_text(manifest)
    out = tmp_path / "never"
    code = main(["fleet", str(path), "--out", str(out), *BUDGET])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and message in err and str(path) in err
    assert not out.exists()


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--workers", "0"], "--workers: must be at least 1"),
        (["--epochs", "0"], "--epochs: must be at least 1"),
        (["--starts", "-1"], "--starts: must be 0 or more"),
        (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "not with --scheduler"),
    ],
)
def test_bad_option_is_refused(fleet_dir, tmp_path, capsys, options, message):
    code = main(["fleet", str(fleet_dir / "fleet.csv"), "--out", str(tmp_path / "o"), *options])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and message in err
    assert not (tmp_path / "o").exists()


def test_an_output_folder_that_would_replace_an_input_is_refused(fleet_dir, tmp_path, capsys):
    """The fleet writes fleet.csv and vehicle folders into --out: a manifest named fleet.csv in
    that folder, or a test inside a vehicle's folder, would be replaced. Refused before any
    work; the manifest is unchanged."""
    manifest = fleet_dir / "fleet.csv"
    before = manifest.read_bytes()
    code = main(["fleet", str(manifest), "--out", str(fleet_dir), *BUDGET])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "would replace the input" in err and str(manifest) in err
    assert manifest.read_bytes() == before
    assert not (fleet_dir / "fleet-tests.csv").exists()
    # A test inside a vehicle's folder of --out: a rerun would replace it.
    inside = tmp_path / "alpha" / "alpha_30"
    shutil.copytree(fleet_dir / "data" / "alpha_30", inside)
    moved = tmp_path / "m.csv"
    moved.write_text(f"vehicle,test,role\nalpha,{inside},identify\n")
    code = main(["fleet", str(moved), "--out", str(tmp_path), *BUDGET])
    err = capsys.readouterr().err
    assert code == 2 and "would replace the input" in err and str(inside) in err


def _start(*command: str, log: Path) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    with log.open("w") as handle:
        return subprocess.Popen(
            [sys.executable, "-m", *command], stdout=handle, stderr=subprocess.STDOUT, env=env
        )


def _stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def test_external_scheduler_and_worker(fleet_dir, first_run, tmp_path):
    """``dask scheduler`` and one ``dask worker`` on 127.0.0.1, ``lpm fleet --scheduler``.

    The worker runs without a nanny, so it is not daemonic: the fleet's tasks give its process a
    budget of one thread (its local stages and simulations then run on one thread)."""
    _, _, local = first_run
    address_file = tmp_path / "scheduler.json"
    manifest = tmp_path / "two.csv"
    manifest.write_text(
        "vehicle,test,role\n"
        f"beta,{fleet_dir / 'data' / 'beta_45'},identify\n"
        f"broken,{fleet_dir / 'data' / 'broken_40'},identify\n"
    )
    scheduler = _start(
        "distributed.cli.dask_scheduler",
        "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
        "--scheduler-file", str(address_file),
        log=tmp_path / "scheduler.log",
    )  # fmt: skip
    worker = None
    try:
        deadline = time.monotonic() + 60
        while not address_file.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(address_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = _start(
            "distributed.cli.dask_worker", address,
            "--nthreads", "1", "--host", "127.0.0.1", "--no-dashboard", "--no-nanny",
            log=tmp_path / "worker.log",
        )  # fmt: skip
        out = tmp_path / "out"
        result = subprocess.run(
            [sys.executable, "-m", "lpm.cli", "fleet", str(manifest), "--out", str(out),
             "--scheduler", address, *BUDGET],
            capture_output=True, text=True, timeout=300, check=False,
        )  # fmt: skip
        assert result.returncode == 1, result.stderr
        table = pd.read_csv(out / "fleet.csv", keep_default_na=False, na_values=[""])
        assert list(table["status"]) == ["ok", "error"]
        beta = local.set_index("vehicle").loc["beta"]
        assert table["Etot"][0] == pytest.approx(beta["Etot"], rel=1e-12)
        assert table["error"][1] == local.set_index("vehicle").loc["broken", "error"]

        def threads_in_worker() -> tuple[int, str | None]:
            from lpm.fit import usable_cores

            return usable_cores(), os.environ.get("OMP_NUM_THREADS")

        from distributed import Client

        with Client(address, timeout="10s") as client:
            (state,) = client.run(threads_in_worker).values()
        assert state == (1, "1")
    finally:
        for process in (worker, scheduler):
            if process is not None:
                _stop(process)


def _pool_worker_state() -> tuple[int, str | None, bool]:
    return usable_cores(), os.environ.get("OMP_NUM_THREADS"), mp.current_process().daemon


@pytest.mark.parametrize("budget", [None, 1])
def test_thread_budget_reaches_a_process_pool_worker(budget):
    """A ProcessPoolExecutor's worker is not daemonic: without a budget it may use every core
    (this process's affinity), with one given by its initializer exactly that many threads."""
    given = {"initializer": set_thread_budget, "initargs": (budget,)}
    initializer = {} if budget is None else given
    context = mp.get_context("spawn")
    with ProcessPoolExecutor(1, mp_context=context, **initializer) as pool:
        cores, omp, daemonic = pool.submit(_pool_worker_state).result()
    assert not daemonic
    if budget is None:
        assert cores == len(os.sched_getaffinity(0))
    else:
        assert (cores, omp) == (1, "1")


def test_ctrl_c_keeps_finished_vehicles(fleet_dir, tmp_path):
    manifest = tmp_path / "many.csv"
    manifest.write_text(
        "vehicle,test,role\n"
        + "".join(f"v{k},{fleet_dir / 'data' / 'beta_45'},identify\n" for k in range(6))
    )
    out = tmp_path / "out"
    command = [sys.executable, "-m", "lpm.cli", "fleet", str(manifest), "--out", str(out),
               "--workers", "1", "--epochs", "30"]  # fmt: skip
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not list(out.glob("*/fleet-task.json")) and time.monotonic() < deadline:
        time.sleep(0.2)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=60)
    assert process.returncode == 130, err
    finished = len(list(out.glob("*/fleet-task.json")))
    assert 1 <= finished < 6
    assert not (out / "fleet.csv").exists()
    rerun = subprocess.run(command, capture_output=True, text=True, timeout=600, check=False)
    assert rerun.returncode == 0
    assert f"{finished} skipped (unchanged), {6 - finished} to run" in rerun.stdout
    left = 6 - finished  # off a terminal: a line per vehicle on stderr, the last one "finished"
    lines = [line for line in rerun.stderr.splitlines() if line.startswith("fleet: ")]
    assert lines[0] == f"fleet: start, vehicle 0/{left}"
    assert [line.split(",")[1] for line in lines[1:]] == [
        *(f" vehicle {k}/{left}" for k in range(1, left)),
        f" vehicle {left}/{left}",
    ]
    assert lines[-1].startswith(f"fleet: finished, vehicle {left}/{left}, v")
    assert all(line.endswith("; 0 failed)") and ": ok (" in line for line in lines[1:])


@pytest.mark.slow
def test_discover_rows_equal_discover_alone(fleet_dir, tmp_path):
    """A fleet --discover row is discover's own result, and the result read back from the
    vehicle's discovery.json gives the same row."""
    from lpm.analysis.discover import DiscoveryResult, discover
    from lpm.fleet_run import _discovery_outcome

    manifest = tmp_path / "one.csv"
    beta = fleet_dir / "data" / "beta_45"
    manifest.write_text(f"vehicle,test,role\nbeta,{beta},identify\n")
    out = tmp_path / "out"
    code = main(["fleet", str(manifest), "--out", str(out), "--discover", "--epochs", "3"])
    assert code == 0
    row = pd.read_csv(out / "fleet.csv", keep_default_na=False, na_values=[""]).iloc[0]
    alone = discover([str(beta.resolve())], seed=0, epochs=3)
    assert row["effects"] == (";".join(alone.effects) or "none")
    assert row["Etot"] == pytest.approx(alone.gap_after, rel=1e-12)
    np.testing.assert_allclose(
        row[list(PARAMETER_NAMES)].to_numpy(float), alone.model.theta, rtol=1e-12
    )
    written = json.loads((out / "beta" / "discovery.json").read_text(encoding="utf-8"))
    outcome = _discovery_outcome(DiscoveryResult.from_dict(written))
    assert row["Etot"] == pytest.approx(outcome["Etot"], rel=1e-12)
    assert np.isnan(row["verification_E"]) and np.isnan(outcome["verification_E"])
    assert (row["effects"], row["converged"]) == (outcome["effects"], outcome["converged"])
    said = row["warnings"] if isinstance(row["warnings"], str) else ""
    assert said.startswith(outcome["warnings"])  # then any Python warnings caught
