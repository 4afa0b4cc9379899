"""Reader for a plain CSV crash pulse: ``time [s]`` and ``acceleration [g]`` or ``[m/s^2]``.

The impact speed and the test mass come from the command line or from a sidecar
``<pulse>.json`` beside the CSV file: ``{"impact_speed_kmh": 56.3, "mass_kg": 1650}``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from lpm.errors import LpmInputError
from lpm.io.crashtest import UNKNOWN_TEST_TYPE, CrashTest
from lpm.units import STANDARD_GRAVITY

ACCELERATION_COLUMNS = {"acceleration [g]": STANDARD_GRAVITY, "acceleration [m/s^2]": 1.0}
SIDECAR_KEYS = ("impact_speed_kmh", "mass_kg")


def read_sidecar(path: Path) -> dict[str, float | None]:
    """The impact speed [km/h] and mass [kg] of a sidecar ``<pulse>.json`` (None when absent).

    Raises
    ------
    LpmInputError
        When the sidecar is not JSON, not an object, or a value is not a positive number.
    """
    values: dict[str, float | None] = dict.fromkeys(SIDECAR_KEYS)
    if not path.is_file():
        return values
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LpmInputError(path, f"not a readable JSON file ({exc.__class__.__name__})") from None
    if not isinstance(data, dict):
        raise LpmInputError(path, "expected a JSON object with impact_speed_kmh and mass_kg")
    for key in SIDECAR_KEYS:
        value = data.get(key)
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise LpmInputError(path, f"{key} must be a number, got {value!r}")
        if not (math.isfinite(value) and value > 0):
            raise LpmInputError(path, f"{key} must be positive and finite, got {value!r}")
        values[key] = float(value)
    return values


def read_csv_test(path: str | Path, impact_speed_kmh: float, mass_kg: float) -> CrashTest:
    """Read a CSV pulse with the impact speed [km/h] and test mass [kg] it was run at.

    Raises
    ------
    LpmInputError
        When the file is missing, malformed, non-numeric or unevenly sampled.
    """
    path = Path(path)
    if not path.is_file():
        raise LpmInputError(path, "no such file")
    try:
        frame = pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise LpmInputError(path, f"not a readable CSV file ({exc.__class__.__name__})") from None
    if "time [s]" not in frame.columns:
        raise LpmInputError(path, "no 'time [s]' column")
    column = next((c for c in ACCELERATION_COLUMNS if c in frame.columns), None)
    if column is None:
        raise LpmInputError(path, "no 'acceleration [g]' or 'acceleration [m/s^2]' column")
    try:
        time_s = frame["time [s]"].to_numpy(dtype=float)
        acceleration = frame[column].to_numpy(dtype=float) * ACCELERATION_COLUMNS[column]
    except ValueError:
        raise LpmInputError(path, "non-numeric sample") from None
    if time_s.size < 3:
        raise LpmInputError(path, "fewer than 3 samples")
    if not (np.all(np.isfinite(time_s)) and np.all(np.isfinite(acceleration))):
        raise LpmInputError(path, "NaN or missing sample")
    steps = np.diff(time_s)
    if not np.all(steps > 0) or np.ptp(steps) > 1e-3 * steps.mean():
        raise LpmInputError(path, "times are not evenly spaced and increasing")
    return CrashTest(
        test_number=path.stem,
        title=f"CSV pulse {path.name}",
        test_type=UNKNOWN_TEST_TYPE,
        impact_speed_kmh=float(impact_speed_kmh),
        mass_kg=float(mass_kg),
        channels=[],
        chosen=[],
        time_s=time_s,
        acceleration_mps2=acceleration,
        source=str(path),
        choice_note=f"CSV column '{column}'",
    )
