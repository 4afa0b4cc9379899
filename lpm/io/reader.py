"""One entry point for reading a crash test from any supported input."""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

from lpm.errors import LpmInputError
from lpm.io.crashtest import BARRIER_TEST_TYPES, UNKNOWN_TEST_TYPE, CrashTest
from lpm.io.csv_pulse import Sign, read_csv_test, read_sidecar
from lpm.io.ev5 import read_ev5
from lpm.io.isomme import is_isomme, read_isomme


@dataclass(frozen=True)
class ReadOptions:
    """How the user's crash tests are read, as given on the command line.

    Attributes
    ----------
    impact_speed_kmh, mass_kg : float, optional
        Impact speed [km/h] and test mass [kg] for every CSV pulse (a sidecar ``<pulse>.json``
        gives them otherwise). An EV5 export has its own; a different value is refused unless
        ``override_speed``.
    channels : tuple of int, optional
        EV5 curve numbers to average instead of the automatic choice.
    assume_barrier : bool
        Use a test whose configuration is blank or unknown (and every CSV pulse) as a
        rigid-barrier test, with a note; without it such a test is refused for identification.
    keep_offset : bool
        Leave the acceleration's pre-impact zero level in place (preprocessing removes it when
        it is significant).
    detect_onset : bool
        Find the impact in the record (preprocessing's onset detection) instead of taking it
        at t = 0.
    override_speed : bool
        Let ``impact_speed_kmh`` and ``mass_kg`` replace a test's own values.
    speed_option, mass_option : str
        The command's option names for ``impact_speed_kmh`` and ``mass_kg``, for messages.
    time_column : str, optional
        A CSV pulse's time column (default: found by its name).
    accel_columns : tuple of str
        A CSV pulse's acceleration columns to average (default: found by their names).
    units, time_units : str, optional
        The unit of a CSV pulse's acceleration (``g``, ``m/s^2``, ``ft/s^2``) and time (``s``,
        ``ms``) columns whose names state none.
    sign : {"auto", "forward", "deceleration"}
        A CSV pulse's sign convention (default: found from the energy balance).
    per_test : tuple of (path, dict)
        Options for single tests (a fleet manifest's columns, a model's record of its tests):
        field names of this class and their values, before the options' own.
    """

    impact_speed_kmh: float | None = None
    mass_kg: float | None = None
    channels: tuple[int, ...] | None = None
    assume_barrier: bool = False
    keep_offset: bool = False
    detect_onset: bool = False
    override_speed: bool = False
    speed_option: str = "--test-v0"
    mass_option: str = "--test-mass"
    time_column: str | None = None
    accel_columns: tuple[str, ...] = ()
    units: str | None = None
    time_units: str | None = None
    sign: Sign = "auto"
    per_test: tuple[tuple[str, dict[str, Any]], ...] = ()

    def for_path(self, path: str | Path) -> ReadOptions:
        """The options a test is read with: its own values from ``per_test``, if any."""
        here = Path(path).resolve()
        for given, values in self.per_test:
            if Path(given).resolve() == here:
                return replace(self, **values, per_test=())
        return self

    def preprocessing(self) -> dict[str, bool]:
        """The preprocessing choices these options make (for
        :class:`lpm.signal.preprocess.PreprocessOptions`): the zero offset removed or kept, the
        onset detected or not."""
        return {"remove_offset": not self.keep_offset, "detect_onset": self.detect_onset}

    def remembering(
        self, records: Sequence[dict[str, Any]], overridden: Collection[str] = ()
    ) -> ReadOptions:
        """These options, with each test of a model's ``records``
        (:attr:`lpm.model.vehicle.VehicleModel.test_records`) read as it was recorded (its
        ``reading``) except the fields named in ``overridden`` (those a command line gives)."""
        per_test = []
        for record in records:
            values = ReadOptions.from_record(record.get("reading", {}))
            kept = {key: value for key, value in values.items() if key not in overridden}
            per_test.append((record["path"], kept))
        return replace(self, per_test=tuple(per_test))

    def recorded(self) -> dict[str, Any]:
        """The options that decide how a test is read, as a model records them (JSON): the
        speed and mass given, the channels, the CSV columns, units and sign, the barrier
        assumption, the offset and onset choices."""
        skip = {"per_test", "speed_option", "mass_option"}
        values = {k: v for k, v in asdict(self).items() if k not in skip}
        values["channels"] = list(self.channels) if self.channels else None
        values["accel_columns"] = list(self.accel_columns)
        return values

    @classmethod
    def from_record(cls, values: dict[str, Any]) -> dict[str, Any]:
        """The fields of a :meth:`recorded` dictionary this class knows, as field values (for
        ``per_test``); unknown keys are left out."""
        known = {f.name for f in fields(cls)} - {"per_test", "speed_option", "mass_option"}
        found = {k: v for k, v in values.items() if k in known}
        for key in ("channels", "accel_columns"):
            if found.get(key) is not None:
                found[key] = tuple(found[key])
        if found.get("accel_columns") is None:
            found.pop("accel_columns", None)
        return found


def test_name(path: str | Path) -> str:
    """The name a test's outputs take: the folder's name, or the file's name less its suffix."""
    location = Path(path)
    return location.name if location.is_dir() else location.stem


def input_files(path: str | Path) -> list[Path]:
    """The files and folders reading a test uses: a CSV pulse and its sidecar ``<pulse>.json``,
    or the export itself."""
    location = Path(path)
    if location.suffix.lower() == ".csv":
        return [location, location.with_suffix(".json")]
    return [location]


def read_test(path: str | Path, options: ReadOptions | None = None) -> CrashTest:
    """Read a crash test: an EV5 export (folder, ``.EV5``, ``.zip``), an ISO-MME test (folder,
    ``.mme``, ``.zip``) or a CSV pulse.

    Parameters
    ----------
    path : str or Path
        The input.
    options : ReadOptions, optional
        Impact speed and mass for CSV pulses, channel choice, overrides.

    Raises
    ------
    LpmInputError
        For malformed input, a CSV pulse without speed or mass, a channel choice for a CSV
        pulse (it has one channel), or an option that would silently replace a test's own
        speed or mass.
    """
    options = (options or ReadOptions()).for_path(path)
    path = Path(path)
    if path.suffix.lower() == ".csv":
        if not path.is_file():
            raise LpmInputError(path, "no such file")
        if options.channels:
            raise LpmInputError(
                path, "a CSV pulse has one channel: --channel is for EV5 and ISO-MME tests"
            )
        sidecar = path.with_suffix(".json")
        sidecar_values = read_sidecar(sidecar)
        values = given_values(path, sidecar_values, options, f"the sidecar {sidecar.name}")
        for key, option, what, unit in (
            ("impact_speed_kmh", options.speed_option, "impact speed", "KMH"),
            ("mass_kg", options.mass_option, "test mass", "KG"),
        ):
            if key not in values:
                raise LpmInputError(
                    path,
                    f"a CSV pulse needs its {what}: give {option} {unit} or a sidecar "
                    f"{sidecar.name} with {key}",
                )
        return read_csv_test(
            path,
            values["impact_speed_kmh"],
            values["mass_kg"],
            time_column=options.time_column,
            accel_columns=options.accel_columns,
            units=options.units,
            time_units=options.time_units,
            sign=options.sign,
            barrier=bool(sidecar_values["barrier"]),
            filter_class=sidecar_values["filter_class"],
        )
    csv_only = [
        option
        for option, value in (
            ("--time-column", options.time_column),
            ("--accel-column", options.accel_columns),
            ("--units", options.units),
            ("--time-units", options.time_units),
            ("--sign", options.sign != "auto"),
        )
        if value
    ]
    if csv_only:
        raise LpmInputError(
            path, f"{', '.join(csv_only)}: for CSV pulses; an export states its own columns"
        )
    if is_isomme(path):
        test = read_isomme(path, options.channels)
    else:
        test = read_ev5(path, options.channels)
    own = {"impact_speed_kmh": test.impact_speed_kmh, "mass_kg": test.mass_kg}
    return replace(test, **given_values(path, own, options, "the export"))


def given_values(
    path: Path, own: dict[str, float | None], options: ReadOptions, where: str
) -> dict[str, float]:
    """The impact speed and mass a test is read with: its own, or the options' values.

    An option value different from the test's own value is refused unless
    ``options.override_speed``.
    """
    values = {}
    for key, option, what, unit in (
        ("impact_speed_kmh", options.speed_option, "an impact speed", "km/h"),
        ("mass_kg", options.mass_option, "a test mass", "kg"),
    ):
        given = getattr(options, key)
        mine = own[key]
        if given is None or (mine is not None and abs(given - mine) <= 1e-9 * abs(mine)):
            if mine is not None:
                values[key] = float(mine)
            continue
        if mine is not None and not options.override_speed:
            raise LpmInputError(
                path,
                f"{where} gives {what} of {mine:g} {unit}; {option} {given:g} would replace it "
                "(add --override-speed to do so)",
            )
        values[key] = float(given)
    return values


def barrier_note(test: CrashTest, name: str, options: ReadOptions, purpose: str) -> str:
    """Check that a test may be used as a rigid-barrier test; a note when it is assumed one.

    Parameters
    ----------
    test : CrashTest
        The test.
    name : str
        Its name in notes.
    options : ReadOptions
        ``assume_barrier`` allows a test of blank or unknown configuration (and a CSV pulse).
    purpose : str
        What the model is to be made from it, e.g. ``"identified"``, for the message.

    Returns
    -------
    str
        ``""`` for a rigid-barrier test; the note for an assumed one.

    Raises
    ------
    LpmInputError
        For a test of another configuration, or of an unknown one without ``assume_barrier``.
    """
    if test.test_type in BARRIER_TEST_TYPES:
        return ""
    if test.test_type != UNKNOWN_TEST_TYPE:
        raise LpmInputError(
            test.source,
            f"test type {test.test_type} is not a rigid-barrier test (VTB); the single-mass "
            f"barrier model cannot be {purpose} from it",
        )
    why = (
        "a CSV pulse does not say how the test was run"
        if test.is_csv
        else "the export gives no known test configuration (TEST TSTCNF)"
    )
    if not options.assume_barrier:
        raise LpmInputError(
            test.source,
            f"{why}; the single-mass barrier model is {purpose} only from rigid-barrier tests: "
            "add --assume-barrier if it is one",
        )
    return f"{name}: {why}; assumed a rigid-barrier test (--assume-barrier)"
