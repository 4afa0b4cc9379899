"""Reader for a plain CSV crash pulse as engineers export it: a time column and one or more
acceleration columns, found by their common names or named by the user.

Time columns: ``time``, ``t`` with a unit in brackets (``time [s]``, ``Time [ms]``) or as a
suffix (``t_s``, ``time_ms``); without one, seconds. Acceleration columns: ``acceleration``,
``accel``, ``acc``, ``a`` (a first word of these, e.g. ``accel left``), with a unit in brackets
or as a suffix (``[g]``, ``[G]``, ``[m/s2]``, ``[m/s^2]``, ``[m/s²]``, ``_g``, ``_mps2``,
``[ft/s^2]``). A column without a unit takes ``--units``, else the unit whose velocity change
over the record fits the impact speed (the energy balance, see :func:`velocity_change_share`).
Several acceleration columns holding the same quantity (one signal in two units) count once;
different ones are averaged, as the EV5 reader averages the rear crossmember channels.

The sign convention is found from the energy balance: the car stops, so the integrated
acceleration is about minus the impact speed with the vehicle's forward direction positive
(SAE J211, NHTSA), plus the impact speed with the deceleration positive; ``sign`` forces one.

The impact speed, the test mass, whether it is a rigid-barrier test and the filter class the
channel was already filtered to come from the command line or from a sidecar ``<pulse>.json``
beside the CSV file: ``{"impact_speed_kmh": 56.3, "mass_kg": 1650, "barrier": true,
"filter_class": 1000}``.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd

from lpm.errors import LpmInputError
from lpm.io.crashtest import BARRIER_TEST_TYPES, UNKNOWN_TEST_TYPE, CrashTest
from lpm.units import STANDARD_GRAVITY

Sign = Literal["auto", "forward", "deceleration"]
SIGNS = ("auto", "forward", "deceleration")
SIDECAR_KEYS = ("impact_speed_kmh", "mass_kg")
TIME_NAMES = ("time", "t")
ACCELERATION_NAMES = ("acceleration", "accel", "acc", "a")
TIME_UNITS = {"s": 1.0, "ms": 1e-3}
ACCELERATION_UNITS = {"g": STANDARD_GRAVITY, "m/s^2": 1.0, "ft/s^2": 0.3048}
# How a unit may be spelled in a column's name (lower case), and the unit it is.
UNIT_SPELLINGS = {
    "s": "s",
    "sec": "s",
    "ms": "ms",
    "g": "g",
    "g's": "g",
    "m/s^2": "m/s^2",
    "m/s2": "m/s^2",
    "m/s²": "m/s^2",
    "m s^-2": "m/s^2",
    "mps2": "m/s^2",
    "ft/s^2": "ft/s^2",
    "ft/s2": "ft/s^2",
    "ft/s²": "ft/s^2",
    "fps2": "ft/s^2",
}
# A crash's velocity change over the record is the impact speed times 1 plus the restitution
# (0 to 1), less where the record ends before the rebound: a unit is plausible when it puts the
# velocity change between these shares of the impact speed (their ratio, 3.1, is below the
# 3.28 between m/s^2 and ft/s^2, so at most one unit fits).
PLAUSIBLE_SHARES = (0.7, 2.2)
# A velocity change this small a share of the impact speed tells no sign.
SIGN_SHARE = 0.25
# Acceleration columns equal within this share of their largest value are one quantity.
SAME_SHARE = 1e-6
LONGEST_RECORD_S = 10.0  # a unit-less time column spanning more is not in seconds
ACCEPTED_TIME = "time, t, t_s, time [s], time [ms] (any case; unit in [] or as a _suffix)"
ACCEPTED_ACCELERATION = (
    "acceleration, accel, acc, a (any case), with or without a unit: acceleration [g], [G], "
    "[m/s2], [m/s^2], [m/s²], [ft/s^2], accel_g, accel_mps2"
)


def split_name(column: str) -> tuple[str, str | None]:
    """A column's name split into its quantity and unit (lower case): ``Time [ms]`` gives
    ``("time", "ms")``, ``accel_mps2`` ``("accel", "m/s^2")``, ``a`` ``("a", None)``; a unit
    that is not one of :data:`UNIT_SPELLINGS` is returned as written."""
    text = column.strip().lower()
    bracketed = re.fullmatch(r"(.*?)\s*[\[(]\s*(.*?)\s*[\])]", text)
    if bracketed:
        name, unit = bracketed.groups()
        return name.strip(), UNIT_SPELLINGS.get(unit.replace(" ", ""), unit)
    name, _, suffix = text.rpartition("_")
    if name and suffix in UNIT_SPELLINGS:
        return name.strip(), UNIT_SPELLINGS[suffix]
    return text, None


def _is_time(column: str) -> bool:
    return split_name(column)[0] in TIME_NAMES


def _is_acceleration(column: str) -> bool:
    words = re.split(r"[\s_\-.]+", split_name(column)[0])
    return bool(words) and words[0] in ACCELERATION_NAMES


def _columns_found(frame: pd.DataFrame) -> str:
    return ", ".join(repr(str(c)) for c in frame.columns)


def read_sidecar(path: Path) -> dict[str, Any]:
    """The impact speed [km/h], mass [kg], ``barrier`` flag and channel ``filter_class`` of a
    sidecar ``<pulse>.json`` (None when absent).

    Raises
    ------
    LpmInputError
        When the sidecar is not JSON, not an object, a value is not a positive number, or
        ``barrier`` is not true or false.
    """
    values: dict[str, Any] = dict.fromkeys((*SIDECAR_KEYS, "barrier", "filter_class"))
    if not path.is_file():
        return values
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LpmInputError(path, f"not a readable JSON file ({exc.__class__.__name__})") from None
    if not isinstance(data, dict):
        raise LpmInputError(path, "expected a JSON object with impact_speed_kmh and mass_kg")
    for key in (*SIDECAR_KEYS, "filter_class"):
        value = data.get(key)
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise LpmInputError(path, f"{key} must be a number, got {value!r}")
        if not (math.isfinite(value) and value > 0):
            raise LpmInputError(path, f"{key} must be positive and finite, got {value!r}")
        values[key] = float(value)
    barrier = data.get("barrier")
    if barrier is not None and not isinstance(barrier, bool):
        raise LpmInputError(path, f"barrier must be true or false, got {barrier!r}")
    values["barrier"] = barrier
    return values


def _time_column(path: Path, frame: pd.DataFrame, given: str | None) -> str:
    if given is not None:
        if given not in frame.columns:
            raise LpmInputError(
                path, f"no column {given!r} (--time-column); columns: {_columns_found(frame)}"
            )
        return given
    found = [str(c) for c in frame.columns if _is_time(str(c))]
    if len(found) != 1:
        problem = "no time column" if not found else f"several time columns ({', '.join(found)})"
        raise LpmInputError(
            path,
            f"{problem}: columns {_columns_found(frame)}; accepted: {ACCEPTED_TIME}; or give "
            "--time-column NAME",
        )
    return found[0]


def _acceleration_columns(path: Path, frame: pd.DataFrame, given: Sequence[str]) -> list[str]:
    if given:
        missing = [c for c in given if c not in frame.columns]
        if missing:
            raise LpmInputError(
                path,
                f"no column {', '.join(map(repr, missing))} (--accel-column); columns: "
                f"{_columns_found(frame)}",
            )
        return list(dict.fromkeys(given))
    found = [str(c) for c in frame.columns if _is_acceleration(str(c))]
    if not found:
        raise LpmInputError(
            path,
            f"no acceleration column: columns {_columns_found(frame)}; accepted: "
            f"{ACCEPTED_ACCELERATION}; or give --accel-column NAME",
        )
    return found


def _numbers(path: Path, frame: pd.DataFrame, column: str) -> np.ndarray:
    try:
        values = frame[column].to_numpy(dtype=float)
    except ValueError:
        raise LpmInputError(path, f"non-numeric sample in column {column!r}") from None
    if not np.all(np.isfinite(values)):
        raise LpmInputError(path, f"NaN or missing sample in column {column!r}")
    return values


def _unit(path: Path, column: str, given: str | None, option: str, units: dict) -> str | None:
    """The column's unit: its name's, else ``given``; a contradiction or an unknown unit in
    the name is refused."""
    named = split_name(column)[1]
    if named is not None and named not in units:
        raise LpmInputError(
            path, f"column {column!r}: unknown unit {named!r} (known: {', '.join(units)})"
        )
    if named is not None and given is not None and named != given:
        raise LpmInputError(path, f"column {column!r} is in {named}; {option} {given} says not")
    return named or given


def velocity_change_share(
    time_s: np.ndarray, values: np.ndarray, impact_speed_kmh: float
) -> float:
    """The velocity change over the record (the trapezoid integral of ``values`` over time,
    in the values' unit times s) as a share of the impact speed [m/s]."""
    return float(np.trapezoid(values, time_s)) / (impact_speed_kmh / 3.6)


def read_csv_test(
    path: str | Path,
    impact_speed_kmh: float,
    mass_kg: float,
    *,
    time_column: str | None = None,
    accel_columns: Sequence[str] = (),
    units: str | None = None,
    time_units: str | None = None,
    sign: Sign = "auto",
    barrier: bool = False,
    filter_class: float | None = None,
) -> CrashTest:
    """Read a CSV pulse with the impact speed [km/h] and test mass [kg] it was run at.

    Parameters
    ----------
    path : str or Path
        The CSV file.
    impact_speed_kmh, mass_kg : float
        The test's impact speed and mass.
    time_column : str, optional
        The time column's name (default: the one column named as :data:`TIME_NAMES`).
    accel_columns : sequence of str
        The acceleration columns to average (default: every one named as
        :data:`ACCELERATION_NAMES`).
    units, time_units : str, optional
        The unit of acceleration columns (``g``, ``m/s^2``, ``ft/s^2``) and of the time
        column (``s``, ``ms``) whose names state none.
    sign : {"auto", "forward", "deceleration"}
        Forward positive (SAE J211), the deceleration positive, or found from the energy
        balance.
    barrier : bool
        The test is known to be a rigid-barrier test (a sidecar's ``"barrier": true``).
    filter_class : float, optional
        The CFC the channel was already filtered to, for the notes.

    Raises
    ------
    LpmInputError
        When the file is missing, malformed, non-numeric or unevenly sampled, a column is
        not found (the message lists the columns and the names accepted), or its unit or
        sign cannot be told.
    """
    path = Path(path)
    if not path.is_file():
        raise LpmInputError(path, "no such file")
    try:
        frame = pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise LpmInputError(path, f"not a readable CSV file ({exc.__class__.__name__})") from None
    time_name = _time_column(path, frame, time_column)
    columns = _acceleration_columns(path, frame, accel_columns)
    if time_name in columns:
        raise LpmInputError(path, f"column {time_name!r} cannot be time and acceleration")
    raw_time = _numbers(path, frame, time_name)
    if raw_time.size < 3:
        raise LpmInputError(path, "fewer than 3 samples")
    notes = []
    time_unit = _unit(path, time_name, time_units, "--time-units", TIME_UNITS)
    if time_unit is None:
        if np.ptp(raw_time) > LONGEST_RECORD_S:
            raise LpmInputError(
                path,
                f"column {time_name!r} states no unit and spans {np.ptp(raw_time):g}: give "
                "--time-units s or ms",
            )
        time_unit = "s"
        notes.append(f"time column {time_name!r} states no unit: taken in s")
    time_s = raw_time * TIME_UNITS[time_unit]
    steps = np.diff(time_s)
    if not np.all(steps > 0) or np.ptp(steps) > 1e-3 * steps.mean():
        raise LpmInputError(path, "times are not evenly spaced and increasing")
    signals = []
    for column in columns:
        values = _numbers(path, frame, column)
        unit = _unit(path, column, units, "--units", ACCELERATION_UNITS)
        if unit is None:
            unit = _plausible_unit(path, column, time_s, values, impact_speed_kmh)
            notes.append(f"column {column!r} states no unit: {unit} by the energy balance")
        signals.append(values * ACCELERATION_UNITS[unit])
    kept, names = [signals[0]], [columns[0]]
    for column, values in zip(columns[1:], signals[1:], strict=True):
        scale = SAME_SHARE * max(float(np.max(np.abs(values))), 1e-300)
        if not any(np.allclose(values, other, rtol=0.0, atol=scale) for other in kept):
            kept.append(values)
            names.append(column)
    acceleration = np.mean(kept, axis=0)
    choice = f"CSV column '{names[0]}'"
    if len(kept) > 1:
        changes = ", ".join(
            f"{c} {3.6 * np.trapezoid(v, time_s):+.1f} km/h"
            for c, v in zip(names, kept, strict=True)
        )
        choice = (
            f"mean of CSV columns {', '.join(repr(n) for n in names)}, as the EV5 reader "
            f"averages the crossmember channels (velocity change {changes})"
        )
    convention, acceleration = _sign(path, time_s, acceleration, impact_speed_kmh, sign)
    notes.append(convention)
    if barrier:
        notes.append("a rigid-barrier test (sidecar)")
    if filter_class is not None:
        notes.append(f"already filtered to CFC {filter_class:g} (sidecar)")
    return CrashTest(
        test_number=path.stem,
        title=f"CSV pulse {path.name}",
        test_type=BARRIER_TEST_TYPES[0] if barrier else UNKNOWN_TEST_TYPE,
        impact_speed_kmh=float(impact_speed_kmh),
        mass_kg=float(mass_kg),
        channels=[],
        chosen=[],
        time_s=time_s,
        acceleration_mps2=acceleration,
        source=str(path),
        choice_note="; ".join([choice, *notes]),
    )


def _plausible_unit(
    path: Path, column: str, time_s: np.ndarray, values: np.ndarray, impact_speed_kmh: float
) -> str:
    """The one acceleration unit that puts the velocity change over the record within
    :data:`PLAUSIBLE_SHARES` of the impact speed; refused when none does."""
    share = abs(velocity_change_share(time_s, values, impact_speed_kmh))
    low, high = PLAUSIBLE_SHARES
    fits = [u for u, f in ACCELERATION_UNITS.items() if low <= share * f <= high]
    if not fits:
        raise LpmInputError(
            path,
            f"column {column!r} states no unit and no unit ({', '.join(ACCELERATION_UNITS)}) "
            f"makes its velocity change {low:g} to {high:g} times the impact speed of "
            f"{impact_speed_kmh:g} km/h: give --units",
        )
    return fits[0]


def _sign(
    path: Path, time_s: np.ndarray, acceleration: np.ndarray, impact_speed_kmh: float, sign: Sign
) -> tuple[str, np.ndarray]:
    """The sign convention (a note) and the acceleration with the vehicle's forward
    direction positive."""
    share = velocity_change_share(time_s, acceleration, impact_speed_kmh)
    change = f"the velocity change over the record is {share * impact_speed_kmh:+.1f} km/h"
    if sign == "auto":
        if abs(share) < SIGN_SHARE:
            raise LpmInputError(
                path,
                f"{change} for an impact at {impact_speed_kmh:g} km/h: the sign convention "
                "cannot be told; give --sign forward or --sign deceleration",
            )
        sign = "forward" if share < 0 else "deceleration"
        how = f"by the energy balance ({change})"
    else:
        how = "as given (--sign)"
    if sign == "forward":
        return f"sign: forward positive (SAE J211, NHTSA) {how}", acceleration
    return f"sign: deceleration positive {how}; negated", -acceleration
