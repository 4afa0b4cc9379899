"""Where the embedded default data lives: the virtual 1986 Taurus series, ``data/`` of the
project, installed with the package as ``lpm/data/``."""

from __future__ import annotations

import os
from pathlib import Path

DEFAULT_IDENTIFICATION = ("taurus_15.5", "taurus_32.4", "taurus_48.3")
DEFAULT_VERIFICATION = ("taurus_29.9",)


def data_dir() -> Path:
    """The embedded data folder (``$LPM_DATA_DIR`` overrides)."""
    override = os.environ.get("LPM_DATA_DIR")
    if override:
        return Path(override)
    here = Path(__file__).resolve()
    installed, checkout = here.parents[1] / "data", here.parents[2] / "data"
    return installed if installed.is_dir() else checkout


def default_tests(names: tuple[str, ...]) -> list[Path]:
    """Paths of embedded virtual tests by name."""
    return [data_dir() / "virtual_taurus" / name for name in names]
