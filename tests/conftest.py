"""Shared fixtures: the real NHTSA exports and a small virtual export."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from lpm.model.vehicle import paper_model
from lpm.synth import SensorNoise, VirtualTestSpec, write_virtual_test

PROJECT_ROOT = Path(__file__).resolve().parent.parent


def _nhtsa_root() -> Path:
    return Path(os.environ.get("LPM_NHTSA_DIR", PROJECT_ROOT.parent / "shared" / "nhtsa"))


@pytest.fixture(scope="session")
def nhtsa_dir() -> Path:
    """Folder of the real NHTSA exports; skip when absent, fail when it is absent under CI."""
    root = _nhtsa_root()
    if not (root / "v10146").is_dir():
        message = f"real NHTSA exports not found at {root} (set LPM_NHTSA_DIR)"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    return root


@pytest.fixture(scope="session")
def accent_csv() -> Path:
    """The real NHTSA 7504 (Hyundai Accent) pulse as another tool exports it, in ``real``
    beside LPM_NHTSA_DIR; skip when absent, fail when it is absent under CI."""
    path = _nhtsa_root().parent / "real" / "nhtsa7504_accent" / "test-a.pulse.csv"
    if not path.is_file():
        message = f"the real Accent export not found at {path} (set LPM_NHTSA_DIR)"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    return path


@pytest.fixture(scope="session")
def virtual_export(tmp_path_factory) -> Path:
    """A short virtual 32.4 km/h test from the paper preset (clean, low noise)."""
    folder = tmp_path_factory.mktemp("virtual") / "vt"
    spec = VirtualTestSpec(
        paper_model(), 32.4, noise=SensorNoise(noise_g=0.05, ringing_g=0.5), record_s=0.3
    )
    return write_virtual_test(spec, folder, seed=7)


@pytest.fixture()
def export_copy(virtual_export, tmp_path) -> Path:
    """A writable copy of the virtual export to break."""
    target = tmp_path / "vt"
    shutil.copytree(virtual_export, target)
    return target
