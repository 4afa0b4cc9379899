"""Where the embedded default data lives: the virtual 1986 Taurus series in ``lpm/data/``,
installed with the package."""

from __future__ import annotations

import os
from pathlib import Path

DEFAULT_IDENTIFICATION = ("taurus_15.5", "taurus_32.4", "taurus_48.3")
DEFAULT_VERIFICATION = ("taurus_29.9",)


def data_dir() -> Path:
    """The embedded data folder (``$LPM_DATA_DIR`` overrides)."""
    override = os.environ.get("LPM_DATA_DIR")
    return Path(override) if override else Path(__file__).resolve().parents[1] / "data"


def default_tests(names: tuple[str, ...]) -> list[Path]:
    """Paths of embedded virtual tests by name."""
    return [data_dir() / "virtual_taurus" / name for name in names]
