"""Reader for a plain CSV crash pulse: ``time [s]`` and ``acceleration [g]`` or ``[m/s^2]``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from lpm.errors import LpmInputError
from lpm.io.crashtest import CrashTest
from lpm.units import STANDARD_GRAVITY

ACCELERATION_COLUMNS = {"acceleration [g]": STANDARD_GRAVITY, "acceleration [m/s^2]": 1.0}


def read_csv_test(
    path: str | Path, impact_speed_kmh: float | None, mass_kg: float | None
) -> CrashTest:
    """Read a CSV pulse; the impact speed [km/h] and mass [kg] come from the caller.

    Raises
    ------
    LpmInputError
        When the file is missing, malformed, non-numeric, unevenly sampled, or the speed or
        mass is missing.
    """
    path = Path(path)
    if not path.is_file():
        raise LpmInputError(path, "no such file")
    if impact_speed_kmh is None or not impact_speed_kmh > 0:
        raise LpmInputError(path, "a CSV test needs a positive impact speed (--v0 KMH)")
    if mass_kg is None or not mass_kg > 0:
        raise LpmInputError(path, "a CSV test needs a positive test mass (--mass KG)")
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
        test_type="UNK",
        impact_speed_kmh=float(impact_speed_kmh),
        mass_kg=float(mass_kg),
        channels=[],
        chosen=[],
        time_s=time_s,
        acceleration_mps2=acceleration,
        source=str(path),
        choice_note=f"CSV column '{column}'",
    )
