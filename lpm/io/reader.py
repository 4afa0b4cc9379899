"""One entry point for reading a crash test from any supported input."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from lpm.io.crashtest import CrashTest
from lpm.io.csv_pulse import read_csv_test
from lpm.io.ev5 import read_ev5


def test_name(path: str | Path) -> str:
    """The name a test's outputs take: the folder's name, or the file's name less its suffix."""
    location = Path(path)
    return location.name if location.is_dir() else location.stem


def read_test(
    path: str | Path,
    *,
    channels: Sequence[int] | None = None,
    impact_speed_kmh: float | None = None,
    mass_kg: float | None = None,
) -> CrashTest:
    """Read a crash test: an EV5 export (folder, ``.EV5``, ``.zip``) or a CSV pulse.

    Parameters
    ----------
    path : str or Path
        The input.
    channels : sequence of int, optional
        EV5 curve numbers to average instead of the automatic choice.
    impact_speed_kmh, mass_kg : float, optional
        Needed for a CSV pulse; they override the export's values for an EV5 export.
    """
    path = Path(path)
    if path.suffix.lower() == ".csv":
        return read_csv_test(path, impact_speed_kmh, mass_kg)
    test = read_ev5(path, channels)
    overrides = {}
    if impact_speed_kmh is not None:
        overrides["impact_speed_kmh"] = float(impact_speed_kmh)
    if mass_kg is not None:
        overrides["mass_kg"] = float(mass_kg)
    if overrides:
        test = replace(test, **overrides)
    return test
