"""Reader for ISO-MME (ISO/TS 13499) tests, the Euro NCAP exchange format: a folder or a
``.zip`` holding ``<test>.mme`` and ``Channel/<test>.chn`` with the channel files
``Channel/<test>.001``, ``.002``, ...

Every file is lines of ``Name of the field :value``; a channel file's header ends where its
data begin, one value a line. Values are in SI units unless a unit follows the number
(``Velocity test object 1 :15.6`` is 15.6 m/s, ``:56 km/h`` 56 km/h). A channel is named by
its 16-character ISO code: test object (1 the vehicle), position, main location (``VEHC`` the
vehicle structure), three fine locations (``CG`` the centre of gravity), physical dimension
(``AC`` acceleration), direction (``X``) and filter class (``A`` CFC1000, ``B`` 600, ``C``
180, ``D`` 60, ``0`` or ``P`` unfiltered or prefiltered only). The acceleration chosen is, as
for an EV5 export, the vehicle's X acceleration: the CG channel, or else the mean of the
vehicle-structure X channels; units and filter class are the file's.
"""

from __future__ import annotations

import re
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np

from lpm.errors import LpmInputError
from lpm.io.crashtest import UNKNOWN_TEST_TYPE, ChannelInfo, CrashTest
from lpm.units import STANDARD_GRAVITY

HEADER_LINE = re.compile(r"([^:]*[^:\s])\s*:(.*)")
UNIT_TO_MPS2 = {
    "G": STANDARD_GRAVITY,
    "M/S**2": 1.0,
    "M/S^2": 1.0,
    "M/S2": 1.0,
    "M/S²": 1.0,
    "M/(S*S)": 1.0,
}
SPEED_UNITS = {"": 1.0, "M/S": 1.0, "KM/H": 1 / 3.6}
MASS_UNITS = {"": 1.0, "KG": 1.0}
FILTER_CLASSES = {"A": 1000.0, "B": 600.0, "C": 180.0, "D": 60.0}
CODE_LENGTH = 16
# Words of "Type of the test" that name a rigid-barrier test, and those that name another.
RIGID_BARRIER_WORDS = ("RIGID", "FWRB", "FULL WIDTH")
OTHER_TEST_WORDS = ("MOBILE", "MPDB", "ODB", "OFFSET", "DEFORMABLE", "POLE", "SIDE", "C2C")


@dataclass(frozen=True)
class _Files:
    """The files of one ISO-MME test, in a folder or a zip archive."""

    location: Path
    names: dict[str, str]  # lower-case posix path inside the test -> real name
    root: str  # the folder, inside ``location``, holding the .mme file ("" at the top)
    is_zip: bool

    def describe(self, name: str) -> str:
        return f"{self.location}:{name}" if self.is_zip else str(self.location / name)

    def find(self, relative: str) -> str | None:
        """The real name of a file given relative to the test's folder (case-insensitive)."""
        return self.names.get(str(PurePosixPath(self.root) / relative).lower())

    def text(self, real: str) -> str:
        try:
            if self.is_zip:
                with zipfile.ZipFile(self.location) as archive:
                    raw = archive.read(real)
            else:
                raw = (self.location / real).read_bytes()
        except (OSError, KeyError, zipfile.BadZipFile) as exc:
            raise LpmInputError(self.describe(real), f"cannot be read ({exc})") from None
        return raw.decode("latin-1")


def _list(path: Path) -> tuple[dict[str, str], bool]:
    if path.is_dir():
        names = [p.relative_to(path).as_posix() for p in path.rglob("*") if p.is_file()]
        return {n.lower(): n for n in names}, False
    try:
        with zipfile.ZipFile(path) as archive:
            members = [m for m in archive.namelist() if not m.endswith("/")]
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise LpmInputError(path, f"corrupt zip archive ({exc})") from None
    return {m.lower(): m for m in members}, True


def is_isomme(path: str | Path) -> bool:
    """True for an ``.mme`` file, or a folder or zip holding exactly one ISO-MME test (an
    ``.mme`` file and no ``.EV5`` file)."""
    path = Path(path)
    if path.suffix.lower() == ".mme":
        return True
    if not (path.is_dir() or (path.is_file() and path.suffix.lower() == ".zip")):
        return False
    try:
        names, _ = _list(path)
    except LpmInputError:
        return False
    lower = list(names)
    return any(n.endswith(".mme") for n in lower) and not any(n.endswith(".ev5") for n in lower)


def _open(path: Path) -> tuple[_Files, str]:
    if path.suffix.lower() == ".mme":
        if not path.is_file():
            raise LpmInputError(path, "no such file")
        names, _ = _list(path.parent)
        return _Files(path.parent, names, "", False), names[path.name.lower()]
    names, is_zip = _list(path)
    mme = sorted(real for low, real in names.items() if low.endswith(".mme"))
    if len(mme) != 1:
        raise LpmInputError(path, f"expected one .mme file in the ISO-MME test, found {len(mme)}")
    root = PurePosixPath(mme[0]).parent.as_posix()
    return _Files(path, names, "" if root == "." else root, is_zip), mme[0]


def parse_fields(text: str) -> tuple[dict[str, str], list[str]]:
    """The ``name :value`` header lines of an ISO-MME file (first occurrence of a name wins)
    and the lines after the header (a channel file's data)."""
    fields: dict[str, str] = {}
    lines = text.splitlines()
    for i, line in enumerate(lines):
        stripped = line.strip()
        if not stripped:
            continue
        match = HEADER_LINE.fullmatch(stripped)
        if match is None:
            return fields, lines[i:]
        fields.setdefault(match.group(1).strip(), match.group(2).strip())
    return fields, []


def _quantity(fields: dict[str, str], name: str, units: dict[str, float], source: str) -> float:
    """A number with an optional unit after it, in SI units; refused when missing or bad."""
    raw = fields.get(name, "")
    if not raw or raw.upper() == "NOVALUE":
        raise LpmInputError(source, f"missing {name!r}")
    match = re.fullmatch(r"([-+0-9.eE]+)\s*(.*)", raw)
    unit = match.group(2).strip().upper() if match else ""
    if match is None or unit not in units:
        allowed = ", ".join(u for u in units if u) or "none"
        raise LpmInputError(source, f"{name!r} = {raw!r}: expected a number (units: {allowed})")
    try:
        value = float(match.group(1)) * units[unit]
    except ValueError:
        raise LpmInputError(source, f"{name!r} = {raw!r} is not a number") from None
    if not (np.isfinite(value) and value > 0):
        raise LpmInputError(source, f"{name!r} = {raw!r} must be positive")
    return value


def test_type(fields: dict[str, str]) -> str:
    """``VTB`` when "Type of the test" names a rigid barrier, the type itself when it names
    another configuration, ``UNK`` when blank or not recognised."""
    kind = fields.get("Type of the test", "").upper()
    if not kind or kind == "NOVALUE":
        return UNKNOWN_TEST_TYPE
    if any(word in kind for word in OTHER_TEST_WORDS):
        return kind
    if any(word in kind for word in RIGID_BARRIER_WORDS):
        return "VTB"
    return UNKNOWN_TEST_TYPE


@dataclass(frozen=True)
class _Channel:
    number: int
    code: str
    name: str

    @property
    def is_vehicle_x_acceleration(self) -> bool:
        code = self.code.upper()
        return code[0] == "1" and code[2:6] == "VEHC" and code[12:14] == "AC" and code[14] == "X"

    @property
    def at_cg(self) -> bool:
        return self.code.upper()[6:8] == "CG"


def _channels(files: _Files, stem: str, source: str) -> list[_Channel]:
    chn = files.find(f"Channel/{stem}.chn")
    if chn is None:
        raise LpmInputError(source, f"no Channel/{stem}.chn in the ISO-MME test")
    fields, _ = parse_fields(files.text(chn))
    channels = []
    for key, value in fields.items():
        match = re.fullmatch(r"Name of channel (\d+)", key)
        if match:
            code, _, name = value.partition("/")
            code = code.strip()
            if len(code) != CODE_LENGTH:
                raise LpmInputError(
                    files.describe(chn), f"{key}: {code!r} is not a 16-character ISO channel code"
                )
            channels.append(_Channel(int(match.group(1)), code, name.strip()))
    if not channels:
        raise LpmInputError(files.describe(chn), "no 'Name of channel NNN' entries")
    return channels


def _read_channel(
    files: _Files, stem: str, channel: _Channel
) -> tuple[ChannelInfo, np.ndarray, np.ndarray, float | None]:
    """One channel: its description, time [s], acceleration [m/s^2] and filter class."""
    relative = f"Channel/{stem}.{channel.number:03d}"
    real = files.find(relative)
    if real is None:
        raise LpmInputError(files.describe(relative), "missing channel file")
    where = files.describe(real)
    fields, data = parse_fields(files.text(real))
    unit = fields.get("Unit", "").upper().replace(" ", "")
    if unit not in UNIT_TO_MPS2:
        raise LpmInputError(where, f"unit {fields.get('Unit', '')!r} is not an acceleration unit")
    try:
        values = np.array([float(line) for line in data if line.strip()])
        interval = float(fields["Sampling interval"])
        first = float(fields.get("Time of first sample", "0"))
    except KeyError:
        raise LpmInputError(where, "missing 'Sampling interval'") from None
    except ValueError as exc:
        raise LpmInputError(where, f"not a number ({exc})") from None
    if values.size < 2 or not np.all(np.isfinite(values)):
        raise LpmInputError(where, "fewer than two samples, or missing values (NOVALUE)")
    if not interval > 0:
        raise LpmInputError(where, f"sampling interval must be positive, got {interval:g}")
    declared = fields.get("Number of samples")
    if declared and declared.isdigit() and int(declared) != values.size:
        raise LpmInputError(where, f"{values.size} samples, the header says {declared}")
    cfc_field = fields.get("Channel frequency class", "")
    letter = channel.code[15].upper()
    cfc = (
        float(cfc_field) if re.fullmatch(r"\d+(\.\d*)?", cfc_field) else FILTER_CLASSES.get(letter)
    )
    time_s = first + interval * np.arange(values.size)
    info = ChannelInfo(
        vehicle=1,
        curve=channel.number,
        sensor_type="AC",
        location=channel.code[2:6],
        attachment=channel.code[6:8],
        axis=channel.code[14],
        x_units="S",
        y_units=fields.get("Unit", ""),
        prefilter_hz=None,
        first_sample=int(round(first / interval)),
        last_sample=int(round(first / interval)) + values.size - 1,
        delt_s=interval,
        data_status="AM",
        channel_status="P",
        comment=f"{channel.code}{' ' + channel.name if channel.name else ''}",
    )
    return info, time_s, values * UNIT_TO_MPS2[unit], cfc


def read_isomme(path: str | Path, channels: Sequence[int] | None = None) -> CrashTest:
    """Read an ISO-MME test (folder, its ``.mme`` file, or a ``.zip``) into a CrashTest.

    Parameters
    ----------
    path : str or Path
        The test.
    channels : sequence of int, optional
        Channel numbers (``Name of channel NNN``) to average instead of the automatic choice.

    Raises
    ------
    LpmInputError
        For every malformed or unusable input, naming the file.
    """
    path = Path(path)
    if not path.exists():
        raise LpmInputError(path, "no such file or folder")
    files, mme = _open(path)
    source = files.describe(mme)
    fields, _ = parse_fields(files.text(mme))
    speed_mps = _quantity(fields, "Velocity test object 1", SPEED_UNITS, source)
    mass_kg = _quantity(fields, "Mass test object 1", MASS_UNITS, source)
    stem = PurePosixPath(mme).stem
    listed = _channels(files, stem, source)
    if channels:
        by_number = {c.number: c for c in listed}
        missing = [n for n in channels if n not in by_number]
        if missing:
            raise LpmInputError(source, f"no channel {missing[0]} in the ISO-MME test")
        chosen = [by_number[n] for n in channels]
        why = "channel(s) requested with --channel"
    else:
        vehicle_x = [c for c in listed if c.is_vehicle_x_acceleration]
        at_cg = [c for c in vehicle_x if c.at_cg]
        if at_cg:
            chosen, why = at_cg[:1], "vehicle CG X accelerometer (10VEHCCG...ACX)"
        elif vehicle_x:
            chosen = vehicle_x
            why = "no CG X channel: mean of the vehicle-structure X accelerometers (1?VEHC...ACX)"
        else:
            raise LpmInputError(
                source, "no vehicle X acceleration channel (ISO code 1?VEHC......ACX?)"
            )
    read = [_read_channel(files, stem, c) for c in chosen]
    reference = read[0][1]
    for info, time_s, _, _ in read[1:]:
        if time_s.shape != reference.shape or not np.allclose(time_s, reference):
            raise LpmInputError(source, f"channel {info.curve} is sampled differently")
    classes = {cfc for *_, cfc in read}
    if classes - {None}:
        why += "; already filtered to CFC " + ", ".join(f"{c:g}" for c in sorted(classes - {None}))
    return CrashTest(
        test_number=fields.get("Laboratory test ref. number", "") or stem,
        title=fields.get("Title", "") or stem,
        test_type=test_type(fields),
        impact_speed_kmh=speed_mps * 3.6,
        mass_kg=mass_kg,
        channels=[info for info, *_ in read],
        chosen=[info for info, *_ in read],
        time_s=reference,
        acceleration_mps2=np.mean([values for _, _, values, _ in read], axis=0),
        source=str(path),
        choice_note=why,
    )
