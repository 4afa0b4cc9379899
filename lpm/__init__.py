"""lpm: lumped-parameter crash models identified from NHTSA crash-test exports.

The public names below are imported on first use, so that the command line (:func:`lpm.cli.main`)
starts without importing CasADi, SciPy and Dask first, and a Ctrl-C while it imports them ends
in one line, not a traceback.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from importlib import import_module
from typing import Any

from lpm.errors import INTERRUPTED

__version__ = "0.1.0"

# Public name -> the module that defines it.
_EXPORTS = {
    "EFFECTS": "lpm.model.effects",
    "Effect": "lpm.model.effects",
    "EffectParameter": "lpm.model.effects",
    "Motion": "lpm.model.effects",
    "MotionPoint": "lpm.model.effects",
    "PARAMETER_NAMES": "lpm.model.parameters",
    "Cest": "lpm.model.parameters",
    "ParameterInfo": "lpm.model.parameters",
    "CrashSummary": "lpm.signal.pulse",
    "Pulse": "lpm.signal.pulse",
    "VehicleModel": "lpm.model.vehicle",
    "load_model": "lpm.model.vehicle",
    "paper_model": "lpm.model.vehicle",
    "fleet": "lpm.fleet_run",
    "simulate": "lpm.model.simulate",
    "simulate_many": "lpm.model.fastsim",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'lpm' has no attribute {name!r}")
    value = getattr(import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])


def main(argv: Sequence[str] | None = None) -> int:
    """The ``lpm`` command: :func:`lpm.cli.main`, imported here so that a Ctrl-C during its
    imports ends with one line and exit status 130."""
    try:
        from lpm.cli import main as run
    except KeyboardInterrupt:
        print("lpm: interrupted", file=sys.stderr)
        return INTERRUPTED
    return run(argv)
