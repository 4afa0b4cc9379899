"""Reader for NHTSA EV5 ASCII X-Y exports (folder, ``.EV5`` file, or ``.zip`` of the export).

The ``.EV5`` file holds sections of ``|``-separated records; each curve NNN is a separate file
``<stem>.NNN`` of two tab-separated columns, time [s] and value [YUNITS].
"""

from __future__ import annotations

import re
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lpm.errors import LpmInputError
from lpm.io.crashtest import ChannelInfo, CrashTest
from lpm.units import STANDARD_GRAVITY

SECTION = re.compile(r"^-+\s*([A-Z0-9 ]+?)\s*-+$")
UNIT_TO_MPS2 = {
    "G'S": STANDARD_GRAVITY,
    "G": STANDARD_GRAVITY,
    "GS": STANDARD_GRAVITY,
    "M/S**2": 1.0,
    "M/SEC**2": 1.0,
    "MPS2": 1.0,
    "M/S2": 1.0,
}
CLSSPD_FIELD = 14
TSTCNF_FIELD = 8
VEHTWT_FIELD = 10
N_INSTRUMENTATION_FIELDS = 20


@dataclass(frozen=True)
class Export:
    """Access to the files of one export, in a folder or inside a zip archive."""

    location: Path
    ev5_name: str
    member_names: dict[str, str]  # lower-case file name -> real name (folder entry or member)
    is_zip: bool

    @property
    def stem(self) -> str:
        """The export's base name, e.g. ``v10146``."""
        return Path(self.ev5_name).stem

    def describe(self, name: str) -> str:
        """How to name a file of the export in a message."""
        return f"{self.location}:{name}" if self.is_zip else str(self.location / name)

    def read_bytes(self, name: str) -> bytes:
        """The raw content of one file of the export."""
        real = self.member_names.get(Path(name).name.lower())
        if real is None:
            raise LpmInputError(self.describe(name), "missing channel file")
        try:
            if self.is_zip:
                with zipfile.ZipFile(self.location) as archive:
                    return archive.read(real)
            return (self.location / real).read_bytes()
        except (OSError, zipfile.BadZipFile, zipfile.LargeZipFile) as exc:
            raise LpmInputError(self.describe(name), f"cannot read ({exc})") from None

    def read_text(self, name: str) -> str:
        """One file of the export as text; binary content is refused."""
        data = self.read_bytes(name)
        if not data.strip():
            raise LpmInputError(self.describe(name), "empty file")
        if b"\x00" in data:
            raise LpmInputError(self.describe(name), "binary content, not an EV5 text file")
        try:
            return data.decode("utf-8")
        except UnicodeDecodeError:
            text = data.decode("latin-1")
            printable = sum(ch.isprintable() or ch in "\r\n\t" for ch in text)
            if printable < 0.95 * len(text):
                raise LpmInputError(
                    self.describe(name), "binary content, not an EV5 text file"
                ) from None
            return text


def open_export(path: str | Path) -> Export:
    """Locate the ``.EV5`` file and the channel files of an export.

    Parameters
    ----------
    path : str or Path
        The export folder, its ``.EV5`` file, or a ``.zip`` of the export.
    """
    path = Path(path)
    if not path.exists():
        raise LpmInputError(path, "no such file or folder")
    if path.is_dir():
        names = {p.name.lower(): p.name for p in path.iterdir() if p.is_file()}
        return Export(path, _single_ev5(path, names), names, is_zip=False)
    if path.suffix.lower() == ".zip":
        try:
            with zipfile.ZipFile(path) as archive:
                members = [m for m in archive.namelist() if not m.endswith("/")]
                bad = archive.testzip()
        except (zipfile.BadZipFile, OSError, EOFError) as exc:
            raise LpmInputError(path, f"corrupt zip archive ({exc})") from None
        if bad is not None:
            raise LpmInputError(path, f"corrupt zip archive (bad member {bad})")
        names = {Path(m).name.lower(): m for m in members}
        return Export(path, _single_ev5(path, names), names, is_zip=True)
    if path.suffix.lower() == ".ev5":
        if path.stat().st_size == 0:
            raise LpmInputError(path, "empty file")
        names = {p.name.lower(): p.name for p in path.parent.iterdir() if p.is_file()}
        return Export(path.parent, path.name, names, is_zip=False)
    raise LpmInputError(path, "not an EV5 export (expected a folder, a .EV5 file or a .zip)")


def _single_ev5(location: Path, names: dict[str, str]) -> str:
    ev5 = sorted(real for low, real in names.items() if low.endswith(".ev5"))
    if not ev5:
        raise LpmInputError(location, "no .EV5 file in the export")
    if len(ev5) > 1:
        raise LpmInputError(location, f"several .EV5 files in the export: {', '.join(ev5)}")
    return ev5[0]


def parse_sections(text: str, source: str) -> tuple[dict[str, list[list[str]]], list[str]]:
    """Split an EV5 text into sections of records; also return the ``#`` comments."""
    sections: dict[str, list[list[str]]] = {}
    comments: list[str] = []
    current: str | None = None
    for raw in text.splitlines():
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            comments.append(line[1:].strip())
            continue
        match = SECTION.match(line)
        if match:
            current = match.group(1)
            sections.setdefault(current, [])
            continue
        if current is None:
            raise LpmInputError(source, "not an EV5 file (record before any section header)")
        sections[current].append([field.strip() for field in line.split("|")])
    if "EV5" not in sections and "TEST" not in sections:
        raise LpmInputError(source, "not an EV5 file (no EV5 or TEST section)")
    return sections, comments


def _number(value: str, source: str, what: str) -> float:
    try:
        number = float(value)
    except ValueError:
        raise LpmInputError(source, f"{what} is not a number ({value!r})") from None
    if not np.isfinite(number):
        raise LpmInputError(source, f"{what} is not finite ({value!r})")
    return number


def parse_channel(record: list[str], source: str) -> ChannelInfo:
    """One INSTRUMENTATION record as ChannelInfo."""
    if len(record) < N_INSTRUMENTATION_FIELDS - 1:
        raise LpmInputError(source, f"INSTRUMENTATION record has {len(record)} fields, expected 20")
    record = record + [""] * (N_INSTRUMENTATION_FIELDS - len(record))
    curve = int(_number(record[1], source, "CURNO"))
    what = f"channel {curve}"
    prefilter = record[8]
    return ChannelInfo(
        vehicle=int(_number(record[0], source, f"{what} VEHNO")),
        curve=curve,
        sensor_type=record[2].upper(),
        location=record[3],
        attachment=record[4].upper(),
        axis=record[5].upper(),
        x_units=record[6].upper(),
        y_units=record[7].upper(),
        prefilter_hz=float(prefilter) if re.fullmatch(r"[0-9.]+", prefilter) else None,
        first_sample=int(_number(record[14], source, f"{what} NFP")),
        last_sample=int(_number(record[15], source, f"{what} NLP")),
        delt_s=_number(record[16], source, f"{what} DELT") * 1e-6,
        data_status=record[17].upper(),
        channel_status=record[18].upper(),
        comment=record[19],
    )


def read_channel(export: Export, info: ChannelInfo) -> tuple[np.ndarray, np.ndarray]:
    """Times [s] and values [YUNITS] of one channel, checked against its metadata."""
    name = f"{export.stem}.{info.curve:03d}"
    where = export.describe(name)
    text = export.read_text(name)
    rows = [line.split() for line in text.splitlines() if line.strip()]
    if any(len(row) != 2 for row in rows):
        raise LpmInputError(where, "expected two columns, time and value, on every line")
    try:
        data = np.array(rows, dtype=float)
    except ValueError:
        raise LpmInputError(where, "non-numeric sample") from None
    if not np.all(np.isfinite(data)):
        raise LpmInputError(where, "NaN or infinite sample")
    if data.shape[0] != info.n_samples:
        raise LpmInputError(
            where, f"truncated: {data.shape[0]} samples, the EV5 file announces {info.n_samples}"
        )
    if not info.delt_s > 0:
        raise LpmInputError(where, f"DELT must be positive, got {info.delt_s * 1e6:g} us")
    expected = (info.first_sample + np.arange(info.n_samples)) * info.delt_s
    tolerance = max(1e-6, 0.01 * info.delt_s)
    worst = float(np.max(np.abs(data[:, 0] - expected)))
    if worst > tolerance:
        raise LpmInputError(
            where, f"times disagree with DELT = {info.delt_s * 1e6:g} us (off by up to {worst:g} s)"
        )
    return expected, data[:, 1]


def _acceleration_units(info: ChannelInfo, source: str) -> float:
    factor = UNIT_TO_MPS2.get(info.y_units.replace(" ", ""))
    if factor is None:
        raise LpmInputError(source, f"channel {info.curve} has unknown units {info.y_units!r}")
    return factor


def choose_channels(
    channels: Sequence[ChannelInfo], requested: Sequence[int] | None, source: str
) -> tuple[list[ChannelInfo], str]:
    """The acceleration channel(s) to use and why.

    Vehicle 1, SENATT VECG, axis X, status AM (the primary first); failing that, the mean of the
    primary rear-seat crossmember X channels (FLLR, FLRR) with status AM. ``requested`` curve
    numbers override. A channel marked CF or NO is never used.
    """
    if requested:
        by_curve = {info.curve: info for info in channels}
        chosen = []
        for curve in requested:
            if curve not in by_curve:
                raise LpmInputError(source, f"no channel {curve} in the export")
            info = by_curve[curve]
            if not info.usable:
                raise LpmInputError(
                    source, f"channel {curve} is marked {info.data_status} and cannot be used"
                )
            chosen.append(info)
        return chosen, "channel(s) requested with --channel"

    def candidates(attachments: tuple[str, ...]) -> list[ChannelInfo]:
        return [
            info
            for info in channels
            if info.vehicle == 1
            and info.attachment in attachments
            and info.axis.startswith("X")
            and info.data_status == "AM"
            and info.sensor_type in ("AC", "")
        ]

    vecg = candidates(("VECG",))
    if vecg:
        vecg.sort(key=lambda info: info.channel_status != "P")
        return [vecg[0]], "vehicle CG (VECG) X accelerometer"
    seats = [info for info in candidates(("FLLR", "FLRR")) if info.channel_status == "P"]
    if seats:
        return (
            seats,
            "no usable VECG X channel: mean of the primary rear-seat crossmember X channels",
        )
    raise LpmInputError(
        source, "no usable vehicle-1 X acceleration channel (VECG or FLLR/FLRR with status AM)"
    )


def read_ev5(path: str | Path, channels: Sequence[int] | None = None) -> CrashTest:
    """Read an NHTSA EV5 export into a CrashTest.

    Parameters
    ----------
    path : str or Path
        The export folder, its ``.EV5`` file, or a ``.zip`` of the export.
    channels : sequence of int, optional
        Curve numbers to average instead of the automatic choice.

    Raises
    ------
    LpmInputError
        For every malformed or unusable input, naming the file.
    """
    export = open_export(path)
    source = export.describe(export.ev5_name)
    sections, comments = parse_sections(export.read_text(export.ev5_name), source)
    test = sections.get("TEST") or []
    if not test:
        raise LpmInputError(source, "no TEST record")
    test_record = test[0]
    if len(test_record) <= CLSSPD_FIELD or not test_record[CLSSPD_FIELD]:
        raise LpmInputError(source, "missing impact speed (TEST CLSSPD)")
    impact_speed_kmh = _number(test_record[CLSSPD_FIELD], source, "impact speed (CLSSPD)")
    if impact_speed_kmh <= 0:
        raise LpmInputError(source, f"impact speed must be positive, got {impact_speed_kmh:g}")
    vehicle_1 = [rec for rec in sections.get("VEHICLE", []) if rec and rec[0] == "1"]
    if not vehicle_1 or len(vehicle_1[0]) <= VEHTWT_FIELD or not vehicle_1[0][VEHTWT_FIELD]:
        raise LpmInputError(source, "missing test mass (VEHICLE 1 VEHTWT)")
    mass_kg = _number(vehicle_1[0][VEHTWT_FIELD], source, "test mass (VEHTWT)")
    if mass_kg <= 0:
        raise LpmInputError(source, f"test mass must be positive, got {mass_kg:g} kg")
    if "INSTRUMENTATION" not in sections or not sections["INSTRUMENTATION"]:
        raise LpmInputError(source, "no INSTRUMENTATION section")
    infos = [parse_channel(rec, source) for rec in sections["INSTRUMENTATION"]]
    chosen, why = choose_channels(infos, channels, source)
    signals = []
    for info in chosen:
        factor = _acceleration_units(info, source)
        time_s, values = read_channel(export, info)
        signals.append((time_s, values * factor, info))
    reference = signals[0][0]
    for time_s, _, info in signals[1:]:
        if time_s.shape != reference.shape or not np.allclose(time_s, reference):
            raise LpmInputError(
                source, f"channel {info.curve} is sampled differently from {chosen[0].curve}"
            )
    acceleration = np.mean([values for _, values, _ in signals], axis=0)
    # A requested channel off the vehicle structure (another vehicle, a local axis: an
    # occupant's or a part's sensor, not an accelerometer) is not what the model describes.
    warnings = [
        f"channel {info.curve} ({info.attachment}, axis {info.axis}, vehicle {info.vehicle}) is "
        "not a vehicle-1 structure X accelerometer (global axis XG): the model is of the "
        "vehicle's structure"
        for info in (chosen if channels else [])
        if info.vehicle != 1
        or not info.axis.startswith("X")
        or info.axis.endswith("L")
        or info.sensor_type not in ("AC", "")
    ]
    number = next(
        (m.group(1) for c in comments if (m := re.search(r"Test Number:\s*(\S+)", c))),
        export.stem.lstrip("vV"),
    )
    return CrashTest(
        test_number=number,
        title=test_record[1] if len(test_record) > 1 else "",
        test_type=(test_record[TSTCNF_FIELD] if len(test_record) > TSTCNF_FIELD else "").upper()
        or "UNK",
        impact_speed_kmh=impact_speed_kmh,
        mass_kg=mass_kg,
        channels=infos,
        chosen=chosen,
        time_s=reference,
        acceleration_mps2=acceleration,
        source=str(path),
        choice_note=why,
        warnings=warnings,
    )


def read_export_channel(path: str | Path, curve: int) -> tuple[ChannelInfo, np.ndarray, np.ndarray]:
    """Metadata, times [s] and values [YUNITS] of any one channel of an export."""
    export = open_export(path)
    source = export.describe(export.ev5_name)
    sections, _ = parse_sections(export.read_text(export.ev5_name), source)
    for record in sections.get("INSTRUMENTATION", []):
        info = parse_channel(record, source)
        if info.curve == curve:
            return (info, *read_channel(export, info))
    raise LpmInputError(source, f"no channel {curve} in the export")
