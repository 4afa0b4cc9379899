"""Fleet identification on Dask: one task per vehicle, one table for the fleet.

A manifest (CSV: ``vehicle``, ``test``, ``role``, optional ``v0_kmh`` and ``mass_kg``) lists
each vehicle's tests. Every vehicle becomes one Dask task that runs exactly what ``lpm
identify`` (or, with ``discover=True``, ``lpm discover``) runs on its tests and writes the usual
outputs into ``OUT/<vehicle>/``; the client gathers one row per vehicle into ``OUT/fleet.csv``
(and ``OUT/fleet.parquet`` when pyarrow is installed), one row per test into
``OUT/fleet-tests.csv``, and writes ``OUT/report.md`` with the fleet's figures.

The engine is Dask distributed: a ``LocalCluster`` of single-threaded worker processes, or an
existing cluster given by its scheduler's address. A vehicle's failure (a refused export, any
exception in its task) is its row's ``error``; a worker that dies is retried once by Dask.
Each finished vehicle records a content hash of its inputs and settings in
``OUT/<vehicle>/fleet-task.json``; a re-run skips every vehicle whose hash matches and whose
outputs exist.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import re
import time
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lpm.errors import LpmInputError
from lpm.fit import CEST_RULES, DEFAULT_SCHEME, SCHEMES, set_thread_budget, usable_cores
from lpm.fit.global_stage import PAPER_EPOCHS
from lpm.io.atomic import atomic_write, atomic_write_json
from lpm.io.csv_pulse import ACCELERATION_UNITS, SIGNS, TIME_UNITS
from lpm.io.reader import ReadOptions
from lpm.model.parameters import PARAMETER_NAMES
from metaheur.progress import progress_bar

if TYPE_CHECKING:  # the identification stack, pandas and Dask load when a fleet runs
    import pandas as pd
    from distributed import Client, LocalCluster

    from lpm.analysis.discover import DiscoveryResult
    from lpm.fit.identify import IdentificationResult
    from lpm.model.vehicle import VehicleModel

TASK_FILE = "fleet-task.json"
TABLE_FILE = "fleet.csv"
PARQUET_FILE = "fleet.parquet"
TESTS_FILE = "fleet-tests.csv"
REPORT_FILE = "report.md"
ROLES = ("identify", "verify")
REQUIRED_COLUMNS = ("vehicle", "test", "role")
# A CSV pulse's reading options, as ReadOptions names them; accel_column lists several
# columns separated by ';'. The allowed values (None: any name).
READING_COLUMNS = {
    "time_column": None,
    "accel_column": None,
    "units": tuple(ACCELERATION_UNITS),
    "time_units": tuple(TIME_UNITS),
    "sign": SIGNS,
}
OPTIONAL_COLUMNS = ("v0_kmh", "mass_kg", "barrier", *READING_COLUMNS)
BARRIER_VALUES = {"true": True, "yes": True, "1": True, "false": False, "no": False, "0": False}
DEFAULT_STARTS = 2
# The cores of one vehicle's identification: each worker thread runs one task at a time.
TASK_THREADS = 1
VEHICLE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\- ]*")
RESERVED_NAMES = {TABLE_FILE, PARQUET_FILE, TESTS_FILE, REPORT_FILE}
TABLE_COLUMNS = [
    "vehicle",
    "status",
    "error",
    "n_tests",
    "impact_speeds_kmh",
    "mass_kg",
    "Etot",
    "verification_E",
    "effects",
    "integrator",
    "converged",
    "seconds",
    "warnings",
    "notes",
    *PARAMETER_NAMES,
]


@dataclass(frozen=True)
class FleetTest:
    """One test of a vehicle, as the manifest gives it.

    Attributes
    ----------
    path : str
        The test's location (absolute).
    role : {"identify", "verify"}
        Identification or verification test.
    impact_speed_kmh, mass_kg : float or None
        For a CSV pulse: its impact speed [km/h] and test mass [kg].
    barrier : bool or None
        The manifest's ``barrier``: True to use a test of unknown configuration (a CSV pulse)
        as a rigid-barrier test, False not to, None for ``--assume-barrier``'s choice.
    reading : tuple of (name, value)
        A CSV pulse's reading options (:class:`lpm.io.reader.ReadOptions` fields).
    """

    path: str
    role: str
    impact_speed_kmh: float | None = None
    mass_kg: float | None = None
    barrier: bool | None = None
    reading: tuple[tuple[str, Any], ...] = ()

    def read_values(self) -> dict[str, Any]:
        """The :class:`lpm.io.reader.ReadOptions` fields the manifest sets for this test."""
        values: dict[str, Any] = dict(self.reading)
        if self.impact_speed_kmh is not None:
            values.update(impact_speed_kmh=self.impact_speed_kmh, mass_kg=self.mass_kg)
        if self.barrier is not None:
            values["assume_barrier"] = self.barrier
        return values


@dataclass(frozen=True)
class VehicleTask:
    """One vehicle's work: its name, its tests (in manifest order) and their content hash."""

    vehicle: str
    tests: tuple[FleetTest, ...]
    digest: str = ""

    def paths(self, role: str) -> list[str]:
        """The paths of the tests with this role, in manifest order."""
        return [test.path for test in self.tests if test.role == role]


@dataclass(frozen=True)
class FleetSettings:
    """What every vehicle's identification is run with (the resume hash includes them)."""

    seed: int = 0
    epochs: int = PAPER_EPOCHS
    starts: int | None = None
    discover: bool = False
    assume_barrier: bool = False
    integrator: str | None = None
    keep_offset: bool = False
    onset: bool = False
    cest: str = "measured"

    def check(self) -> None:
        """Refuse settings no identification can run with.

        Raises
        ------
        LpmInputError
            Naming the option.
        """
        if self.epochs < 1:
            raise LpmInputError("--epochs", f"must be at least 1, got {self.epochs}")
        if self.starts is not None and self.starts < 0:
            raise LpmInputError("--starts", f"must be 0 or more, got {self.starts}")
        if self.integrator not in (None, *SCHEMES):
            raise LpmInputError("--integrator", f"must be one of {', '.join(SCHEMES)}")
        if self.cest not in CEST_RULES:
            raise LpmInputError("--cest", f"must be one of {', '.join(CEST_RULES)}")


def _number(manifest: Path, line: int, column: str, text: str) -> float | None:
    if not text.strip():
        return None
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (math.isfinite(value) and value > 0):
        raise LpmInputError(
            manifest, f"line {line}: {column} must be a positive number, got {text!r}"
        )
    return value


def read_manifest(path: str | Path) -> list[VehicleTask]:
    """Read and check a fleet manifest; every problem is refused before any work.

    Parameters
    ----------
    path : str or Path
        A CSV file with columns ``vehicle``, ``test``, ``role`` (``identify`` or ``verify``)
        and optionally ``v0_kmh`` and ``mass_kg`` (for CSV pulses only: both, or neither when the
        pulse has a sidecar ``<pulse>.json`` holding them), ``barrier`` (true or false: use a
        test of unknown configuration as a rigid-barrier test or not) and a CSV pulse's
        ``time_column``, ``accel_column`` (several separated by ';'), ``units``,
        ``time_units`` and ``sign`` (as the options of ``lpm identify``). Test
        paths are relative to the manifest's folder, or absolute.

    Returns
    -------
    list of VehicleTask
        One per vehicle, in the order of their first row, without their hash.

    Raises
    ------
    LpmInputError
        Missing or unreadable file, missing or unknown columns, an empty field, an unknown
        role, a vehicle name that cannot be a folder, a vehicle without identification test, a
        CSV pulse without impact speed or mass (in the manifest or a sidecar), or a value given
        for an EV5 export.
    """
    manifest = Path(path)
    if not manifest.is_file():
        raise LpmInputError(manifest, "no such manifest file")
    try:
        with manifest.open(newline="", encoding="utf-8-sig") as handle:
            reader = csv.DictReader(handle)
            columns = [name.strip() for name in reader.fieldnames or []]
            rows = [[value or "" for value in row.values()] for row in reader]
    except (UnicodeDecodeError, csv.Error) as exc:
        raise LpmInputError(
            manifest, f"not a readable CSV file ({exc.__class__.__name__})"
        ) from None
    missing = [name for name in REQUIRED_COLUMNS if name not in columns]
    if missing:
        raise LpmInputError(manifest, f"missing column(s) {', '.join(missing)}")
    unknown = [name for name in columns if name not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS]
    if unknown:
        raise LpmInputError(manifest, f"unknown column(s) {', '.join(unknown)}")
    if not rows:
        raise LpmInputError(manifest, "no vehicle listed")
    tests: dict[str, list[FleetTest]] = {}
    for line, values in enumerate(rows, start=2):
        if len(values) != len(columns) or any(isinstance(v, list) for v in values):
            raise LpmInputError(manifest, f"line {line}: expected {len(columns)} fields")
        row = dict(zip(columns, (str(v).strip() for v in values), strict=True))
        vehicle, test, role = row["vehicle"], row["test"], row["role"]
        if not vehicle or not test:
            raise LpmInputError(manifest, f"line {line}: empty vehicle or test")
        if not VEHICLE_NAME.fullmatch(vehicle) or vehicle in RESERVED_NAMES:
            raise LpmInputError(
                manifest,
                f"line {line}: vehicle {vehicle!r} cannot name a folder (letters, digits, "
                "'_', '-', '.', spaces; not starting with '.' or named like a fleet output)",
            )
        if role not in ROLES:
            raise LpmInputError(
                manifest, f"line {line}: role {role!r} is not one of {', '.join(ROLES)}"
            )
        speed = _number(manifest, line, "v0_kmh", row.get("v0_kmh", ""))
        mass = _number(manifest, line, "mass_kg", row.get("mass_kg", ""))
        location = Path(test) if Path(test).is_absolute() else manifest.parent / test
        is_csv = location.suffix.lower() == ".csv"
        if is_csv and (speed is None) != (mass is None):
            raise LpmInputError(
                manifest, f"line {line}: the CSV pulse {test} needs both v0_kmh and mass_kg"
            )
        if is_csv and speed is None and not location.with_suffix(".json").is_file():
            raise LpmInputError(
                manifest,
                f"line {line}: the CSV pulse {test} needs v0_kmh and mass_kg "
                f"(or a sidecar {location.with_suffix('.json').name})",
            )
        if not is_csv and (speed is not None or mass is not None):
            raise LpmInputError(
                manifest, f"line {line}: v0_kmh and mass_kg are for CSV pulses, not {test}"
            )
        barrier_text = row.get("barrier", "").lower()
        if barrier_text and barrier_text not in BARRIER_VALUES:
            raise LpmInputError(
                manifest, f"line {line}: barrier must be true or false, got {row['barrier']!r}"
            )
        reading = _reading_options(manifest, line, row, test, is_csv)
        fleet_test = FleetTest(
            str(location.resolve()),
            role,
            speed,
            mass,
            BARRIER_VALUES.get(barrier_text),
            reading,
        )
        tests.setdefault(vehicle, []).append(fleet_test)
    for vehicle, listed in tests.items():
        if not any(t.role == "identify" for t in listed):
            raise LpmInputError(manifest, f"vehicle {vehicle} has no identify test")
    return [VehicleTask(vehicle, tuple(listed)) for vehicle, listed in tests.items()]


def _reading_options(
    manifest: Path, line: int, row: dict[str, str], test: str, is_csv: bool
) -> tuple[tuple[str, Any], ...]:
    """A manifest row's CSV reading options as ReadOptions fields; refused for an export
    and for a value not allowed."""
    found: list[tuple[str, Any]] = []
    for column, allowed in READING_COLUMNS.items():
        text = row.get(column, "")
        if not text:
            continue
        if not is_csv:
            raise LpmInputError(manifest, f"line {line}: {column} is for CSV pulses, not {test}")
        if allowed is not None and text not in allowed:
            raise LpmInputError(
                manifest, f"line {line}: {column} {text!r} is not one of {', '.join(allowed)}"
            )
        if column == "accel_column":
            names = tuple(name.strip() for name in text.split(";") if name.strip())
            found.append(("accel_columns", names))
        else:
            found.append((column, text))
    return tuple(found)


def _files(location: Path) -> tuple[Path, list[Path]]:
    """The files an input is read from (a folder's, an .EV5 file's folder's, or the file) and
    the folder they are named relative to."""
    if location.suffix.lower() == ".ev5":
        location = location.parent
    if location.is_dir():
        return location, sorted(p for p in location.rglob("*") if p.is_file())
    sidecar = location.with_suffix(".json")
    found = [p for p in (location, sidecar) if p.is_file()] if location.is_file() else []
    return location.parent, found


def task_digest(task: VehicleTask, settings: FleetSettings) -> str:
    """SHA-256 of a vehicle's test files' content, their roles and values, and the settings.

    The settings are the seed, epochs, starts, discover, the scheme, Cest's rule and the
    installed lpm version; a test
    that does not exist hashes as missing (its vehicle will be refused by identification).
    """
    digest = hashlib.sha256()
    digest.update(repr((asdict(settings), metadata.version("lpm"))).encode())
    for test in task.tests:
        digest.update(repr(asdict(test)).encode())
        root, files = _files(Path(test.path))
        if not files:
            digest.update(b"missing")
        for file in files:
            digest.update(str(file.relative_to(root)).encode())
            with file.open("rb") as handle:
                while block := handle.read(1 << 20):
                    digest.update(block)
    return digest.hexdigest()


def read_options(task: VehicleTask, settings: FleetSettings) -> ReadOptions:
    """How a vehicle's tests are read: the manifest's values per test (speed, mass, barrier,
    CSV reading options), ``--assume-barrier``, ``--keep-offset`` and ``--onset``."""
    return ReadOptions(
        assume_barrier=settings.assume_barrier,
        keep_offset=settings.keep_offset,
        detect_onset=settings.onset,
        per_test=tuple((t.path, t.read_values()) for t in task.tests if t.read_values()),
    )


def converged(result: IdentificationResult) -> bool:
    """Whether the local stage converged: its best usable run met Ipopt's strict tolerance
    (result.json's ``converged``; for ``discover``, its baseline identification's)."""
    best = result.local_result.best if result.local_result is not None else None
    return best is not None and best.converged


def _test_rows(
    vehicle: str, baseline: IdentificationResult, model: VehicleModel
) -> list[dict[str, Any]]:
    """One row per test: speed, measured and modelled maximum crush, E (Eq. 9) of the final
    model."""
    from lpm.fit.identify import simulate_like, verification_error

    rows = []
    for role, tests in (("identify", baseline.identification), ("verify", baseline.verification)):
        for data in tests:
            rows.append(
                {
                    "vehicle": vehicle,
                    "test": data.name,
                    "role": role,
                    "impact_speed_kmh": data.done.test.impact_speed_kmh,
                    "max_crush_m": data.done.native.summary().max_crush_m,
                    "model_max_crush_m": simulate_like(model, data).summary().max_crush_m,
                    "E": verification_error(model, data),
                }
            )
    return rows


def _summed(errors: list[float]) -> float:
    """The verification tests' E summed (NaN without one)."""
    return float(np.sum(errors)) if errors else float("nan")


def _identification_outcome(found: IdentificationResult) -> dict[str, Any]:
    """A plain fleet's row fields that depend on the result, from the result itself: Etot,
    the verification tests' E summed, converged and the warnings."""
    return {
        "Etot": float(np.sum(found.per_test_errors())),
        "verification_E": _summed(found.verification_errors()),
        "converged": converged(found),
        "warnings": "; ".join(found.warnings),
    }


def _discovery_outcome(found: DiscoveryResult) -> dict[str, Any]:
    """The same for ``--discover``, from the discovery's result itself (as computed, or read
    back from discovery.json by :meth:`lpm.analysis.discover.DiscoveryResult.from_dict`): the
    final model's Etot, its verification tests' E summed, the effects, whether the baseline
    identification converged and the discovery's warnings (its baseline's first)."""
    return {
        "Etot": found.gap_after,
        "verification_E": _summed([row["E"] for row in found.verification_after]),
        "effects": ";".join(found.effects) or "none",
        "converged": converged(found.baseline),
        "warnings": "; ".join(found.warnings),
    }


def _identify_vehicle(
    task: VehicleTask, settings: FleetSettings, folder: Path
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """What ``lpm identify`` (or ``lpm discover``) runs, then the vehicle's row and test rows.

    Only the stack that runs is imported: a plain fleet never uses discover's, whose import
    costs each worker's first task (docs/decisions/numerics.md)."""
    if settings.discover:
        from lpm.analysis.discover import discover as run
        from lpm.reports.discover import write_outputs
    else:
        from lpm.fit.identify import identify as run
        from lpm.reports.identify import write_outputs

    found = run(
        task.paths("identify"),
        task.paths("verify"),
        seed=settings.seed,
        epochs=settings.epochs,
        starts=DEFAULT_STARTS if settings.starts is None else settings.starts,
        read_options=read_options(task, settings),
        integrator=settings.integrator or DEFAULT_SCHEME,
        cest=settings.cest,
    )
    write_outputs(found, folder)
    if settings.discover:
        baseline, outcome = found.baseline, _discovery_outcome(found)
    else:
        baseline, outcome = found, _identification_outcome(found)
    model = found.model
    row = {
        "impact_speeds_kmh": ";".join(
            f"{d.done.test.impact_speed_kmh:g}" for d in baseline.identification
        ),
        "mass_kg": model.mass_kg,
        "integrator": model.integrator,
        **outcome,
        "notes": "; ".join(found.notes),
        **model.parameters,
    }
    return row, _test_rows(task.vehicle, baseline, model)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or "no message"
    return text if isinstance(exc, LpmInputError) else f"{exc.__class__.__name__}: {text}"[:500]


def run_vehicle(
    task: VehicleTask, settings: FleetSettings, out: str, threads: int = TASK_THREADS
) -> dict[str, Any]:
    """A vehicle's task (run on a worker): identify, write its outputs, record the outcome.

    Every exception is caught into the row (``status = error`` with a one-line ``error``);
    the record, with the task's hash, is written last to ``OUT/<vehicle>/fleet-task.json``.
    ``threads`` is the worker process's thread budget (:func:`lpm.fit.set_thread_budget`),
    given to it explicitly: a worker need not be daemonic (``dask worker --no-nanny``), and
    then :func:`lpm.fit.usable_cores` would give each of its tasks every core.

    Returns
    -------
    dict
        ``digest``, ``refused`` (the inputs were refused, so the same inputs fail the same
        way), ``row`` (the vehicle's table row) and ``tests`` (one row per test).
    """
    set_thread_budget(threads)
    folder = Path(out) / task.vehicle
    (folder / TASK_FILE).unlink(missing_ok=True)
    started = time.perf_counter()
    base = {"vehicle": task.vehicle, "n_tests": len(task.tests)}
    refused = False
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            row, tests = _identify_vehicle(task, settings, folder)
        said = [str(w.message) for w in caught]
        row["warnings"] = "; ".join(filter(None, [row["warnings"], *said]))
        row = {**base, "status": "ok", "error": "", **row}
    except Exception as exc:  # noqa: BLE001 - a vehicle's failure must not stop the fleet
        refused = isinstance(exc, LpmInputError)
        row, tests = {**base, "status": "error", "error": _one_line(exc)}, []
    row["seconds"] = time.perf_counter() - started
    record = {"digest": task.digest, "refused": refused, "row": row, "tests": tests}
    atomic_write_json(folder / TASK_FILE, record)
    return record


def _outputs_exist(folder: Path, settings: FleetSettings) -> bool:
    names = ("discovery.json",) if settings.discover else ("result.json",)
    return all((folder / name).is_file() for name in (*names, "model.json", "report.md"))


def finished_record(task: VehicleTask, settings: FleetSettings, out: Path) -> dict | None:
    """The stored outcome of a vehicle when it need not be redone, else None.

    A vehicle is finished when its ``fleet-task.json`` has the same hash and it either
    succeeded with its outputs in place or was refused (the same inputs are refused again).
    """
    path = out / task.vehicle / TASK_FILE
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("digest") != task.digest:
        return None
    ok = record["row"]["status"] == "ok" and _outputs_exist(path.parent, settings)
    return record if ok or record.get("refused") else None


def _warm_compiled_code() -> None:
    """Compile the shared simulation once, in the client, before workers need it."""
    from lpm.model.fastsim import simulate_many
    from lpm.model.vehicle import paper_model

    simulate_many(paper_model().theta[None, :], 50.0, 2)


def _shown(bar: Any) -> Callable[[dict[str, Any]], None]:
    """What shows a finished vehicle on ``bar`` (:func:`metaheur.progress.progress_bar`): its
    name, state and time, and how many have failed."""
    failed = 0

    def show(row: dict[str, Any]) -> None:
        nonlocal failed
        failed += row["status"] != "ok"
        state = "ok" if row["status"] == "ok" else f"error: {row['error']}"
        bar.set_postfix_str(f"{row['vehicle']}: {state} ({row['seconds']:.1f} s; {failed} failed)")
        bar.update(1)

    return show


def _killed_record(task: VehicleTask, exc: BaseException) -> dict[str, Any]:
    """A vehicle whose task never returned (its worker died twice): an error row, redone next
    time."""
    row = {
        "vehicle": task.vehicle,
        "status": "error",
        "error": f"task lost: {_one_line(exc)}",
        "n_tests": len(task.tests),
        "seconds": float("nan"),
    }
    return {"digest": task.digest, "refused": False, "row": row, "tests": []}


def _close(client: Client, cluster: LocalCluster | None) -> None:
    client.close()
    if cluster is not None:
        cluster.close()


def _compute(
    tasks: Sequence[VehicleTask],
    settings: FleetSettings,
    out: Path,
    workers: int,
    scheduler: str | None,
    on_done: Callable[[dict[str, Any]], None],
) -> tuple[dict[str, dict[str, Any]], Future]:
    """Run the tasks on Dask; returns the records by vehicle and the closing of the client and
    cluster, begun in a thread once every record is in (the caller writes the fleet's table and
    report meanwhile: the worker processes take seconds to exit, docs/decisions/numerics.md)."""
    import dask
    from distributed import Client, LocalCluster, as_completed

    from lpm.model.compiled import cache_dir

    records: dict[str, dict[str, Any]] = {}
    cluster = None
    # A worker that dies is retried once (the scheduler's allowed failures), then recorded.
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        if scheduler is None:
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
                env={"OMP_NUM_THREADS": str(TASK_THREADS), "LPM_CACHE_DIR": str(cache_dir())},
            )
            client = Client(cluster)
        else:
            try:
                client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError, ValueError) as exc:
                reason = " ".join(str(exc).split())
                raise LpmInputError(
                    "--scheduler", f"no Dask scheduler at {scheduler}: {reason}"
                ) from None
        futures = {}
        try:
            futures = {
                client.submit(
                    run_vehicle,
                    task,
                    settings,
                    str(out),
                    TASK_THREADS,
                    key=f"lpm-fleet-{task.vehicle}-{task.digest[:16]}",
                    retries=1,
                ): task
                for task in tasks
            }
            for future in as_completed(futures):
                task = futures[future]
                try:
                    record = future.result()
                except Exception as exc:  # noqa: BLE001 - the worker died: record, go on
                    record = _killed_record(task, exc)
                records[task.vehicle] = record
                on_done(record["row"])
        except BaseException:
            client.cancel(list(futures))
            _close(client, cluster)
            raise
    closer = ThreadPoolExecutor(1, thread_name_prefix="lpm-fleet-close")
    closing = closer.submit(_close, client, cluster)
    closer.shutdown(wait=False)
    return records, closing


def _table(records: Sequence[dict[str, Any]], settings: FleetSettings) -> pd.DataFrame:
    import pandas as pd

    columns = [c for c in TABLE_COLUMNS if settings.discover or c != "effects"]
    table = pd.DataFrame([record["row"] for record in records]).reindex(columns=columns)
    table["error"] = table["error"].fillna("")
    table[["warnings", "notes"]] = table[["warnings", "notes"]].fillna("")
    if settings.discover:
        table["effects"] = table["effects"].fillna("")
    table["converged"] = table["converged"].astype("boolean")
    return table


def _write_table(table: pd.DataFrame, out: Path) -> list[Path]:
    written = [out / TABLE_FILE]
    atomic_write(out / TABLE_FILE, lambda tmp: table.to_csv(tmp, index=False))
    try:
        import pyarrow  # noqa: F401 - only to know whether Parquet can be written
    except ImportError:
        return written
    atomic_write(out / PARQUET_FILE, lambda tmp: table.to_parquet(tmp, index=False))
    return [*written, out / PARQUET_FILE]


# What the fleet writes at the top of its output folder (figures aside: fleet_*.png).
TOP_FILES = (TABLE_FILE, PARQUET_FILE, TESTS_FILE, REPORT_FILE)


def refuse_overwriting_inputs(manifest: str | Path, planned: list[VehicleTask], out: Path) -> None:
    """Refuse, before any work, an output folder where the fleet's files would replace the
    manifest or a test: a top-level output of the same name, or a test inside a vehicle's
    folder (which a rerun replaces).

    Raises
    ------
    LpmInputError
        Naming --out, the input and what would replace it.
    """
    out = out.resolve()
    written = {out / name for name in TOP_FILES}
    folders = {out / task.vehicle for task in planned}
    inputs = [Path(manifest), *(Path(test.path) for task in planned for test in task.tests)]
    for path in inputs:
        resolved = path.resolve()
        inside = [folder for folder in folders if resolved.is_relative_to(folder)]
        top = resolved in written or (resolved.parent == out and resolved.name.startswith("fleet_"))
        if top or inside:
            raise LpmInputError(
                f"--out {out}",
                f"the fleet's outputs there would replace the input {path}; choose another output",
            )


def fleet(
    manifest: str | Path,
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    seed: int = 0,
    discover: bool = False,
    epochs: int = PAPER_EPOCHS,
    starts: int | None = None,
    progress: bool = False,
    assume_barrier: bool = False,
    integrator: str | None = None,
    keep_offset: bool = False,
    onset: bool = False,
    cest: str = "measured",
) -> pd.DataFrame:
    """Identify every vehicle of a manifest on Dask; one row per vehicle.

    Parameters
    ----------
    manifest : str or Path
        The fleet manifest (see :func:`read_manifest`).
    out : str or Path
        Output folder: ``fleet.csv``, ``fleet.parquet`` (with pyarrow), ``fleet-tests.csv``,
        ``report.md`` and figures, and a folder per vehicle with its usual outputs.
    workers : int, optional
        Worker processes of the local cluster (default: the number of cores); each runs one
        task at a time with ``OMP_NUM_THREADS=1``.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://HOST:PORT``) to use instead of a local
        cluster; its workers must see the tests and ``out`` at the same paths.
    seed : int
        Seed of every vehicle's identification (as ``lpm identify --seed``).
    discover : bool
        Run ``lpm discover`` instead of ``lpm identify`` for each vehicle.
    epochs : int
        Global-stage epochs (268, as in the paper).
    starts : int, optional
        Distinct fireflies refined besides the best (2).
    progress : bool
        Show each finished vehicle and how many failed (:func:`metaheur.progress.progress_bar`:
        a bar on a terminal, a line per vehicle on stderr otherwise).
    assume_barrier : bool
        Use CSV pulses and tests of blank or unknown configuration as rigid-barrier tests (as
        ``lpm identify --assume-barrier``); without it they are refused, vehicle by vehicle.
    integrator : {"averaged", "euler"}, optional
        The identified models' scheme (as ``lpm identify --integrator``; default averaged).
    keep_offset, onset : bool
        Keep each test's pre-impact zero level, and detect the impact in each record (as
        ``lpm identify --keep-offset`` and ``--onset``).
    cest : {"measured", "identified", "absolute"}
        Cest of every identification (as ``lpm identify --cest``; default measured).

    Returns
    -------
    pandas.DataFrame
        The content of ``fleet.csv``: ``vehicle``, ``status`` (``ok`` or ``error``),
        ``error``, ``n_tests``, ``impact_speeds_kmh`` (the identification speeds, ``;``
        separated), ``mass_kg``, ``Etot``, ``verification_E`` (summed over the verification
        tests), ``effects`` (with ``discover``), ``integrator`` (the model's scheme),
        ``converged`` (see :func:`converged`), ``seconds``, ``warnings`` (the result's
        warnings, with ``discover`` the discovery's, its baseline's first, and Python warnings),
        ``notes`` (the result's notes), then the 18 parameters. ``attrs["skipped"]`` is the
        number of vehicles reused from a previous run.

    Raises
    ------
    LpmInputError
        A malformed manifest or option, before any work.
    KeyboardInterrupt
        On Ctrl-C, after cancelling the remaining tasks; finished vehicles stay finished.
    """
    import pandas as pd

    from lpm.reports.fleet import write_report

    settings = FleetSettings(
        seed=seed,
        epochs=epochs,
        starts=starts,
        discover=discover,
        assume_barrier=assume_barrier,
        integrator=integrator,
        keep_offset=keep_offset,
        onset=onset,
        cest=cest,
    )
    settings.check()
    if workers is not None and workers < 1:
        raise LpmInputError("--workers", f"must be at least 1, got {workers}")
    if workers is not None and scheduler is not None:
        raise LpmInputError("--workers", "is for the local cluster; not with --scheduler")
    planned = read_manifest(manifest)
    out = Path(out)
    refuse_overwriting_inputs(manifest, planned, out)
    tasks = [VehicleTask(task.vehicle, task.tests, task_digest(task, settings)) for task in planned]
    records = {}
    for task in tasks:
        record = finished_record(task, settings, out)
        if record is not None:
            records[task.vehicle] = record
    todo = [task for task in tasks if task.vehicle not in records]
    if progress:
        print(
            f"{len(tasks)} vehicles: {len(records)} skipped (unchanged), {len(todo)} to run",
            flush=True,
        )
    closing = None
    if todo:
        _warm_compiled_code()
        bar = progress_bar(len(todo), "fleet", "vehicle", every=1, enabled=progress)
        try:
            computed, closing = _compute(
                todo, settings, out, workers or usable_cores(), scheduler, _shown(bar)
            )
        finally:
            bar.close()
        records.update(computed)
    try:
        ordered = [records[task.vehicle] for task in tasks]
        table = _table(ordered, settings)
        tests = pd.DataFrame([row for record in ordered for row in record["tests"]])
        written = _write_table(table, out)
        atomic_write(out / TESTS_FILE, lambda tmp: tests.to_csv(tmp, index=False))
        write_report(table, tests, out)
    finally:
        if closing is not None:
            closing.result()
    table.attrs["skipped"] = len(tasks) - len(todo)
    if progress:
        failed = int((table["status"] != "ok").sum())
        print(f"{len(table) - failed} ok, {failed} failed, {table.attrs['skipped']} skipped")
        print(f"written {', '.join(str(p) for p in written)}, {out / REPORT_FILE} and figures")
    return table
