"""``pip install .`` (not editable) ships the embedded data: the default commands run from any
folder."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parent.parent
NOT_SHIPPED = (".git", ".ci", "build", "*.egg-info", "__pycache__", ".venv", "tests", "notebooks")


def test_a_non_editable_install_runs_identify_from_another_folder(tmp_path):
    source = tmp_path / "src"
    shutil.copytree(PROJECT_ROOT, source, ignore=shutil.ignore_patterns(*NOT_SHIPPED))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    # The dependencies (and setuptools, for the build) come from this environment, as with
    # --system-site-packages; a plain path in a .pth adds no editable install of lpm.
    site = Path(
        subprocess.run(
            [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    )
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    env = {k: v for k, v in os.environ.items() if k not in ("LPM_DATA_DIR", "PYTHONPATH")}
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(python),
            "install",
            "--quiet",
            "--no-deps",
            "--no-build-isolation",
            str(source),
        ],
        check=True,
        env=env,
    )
    shutil.rmtree(source)  # nothing may come from the source tree
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    where = subprocess.run(
        [str(python), "-c", "import lpm.io.data as d; print(d.data_dir())"],
        capture_output=True,
        text=True,
        check=True,
        cwd=elsewhere,
        env=env,
    ).stdout.strip()
    assert Path(where).is_relative_to(venv) and (Path(where) / "virtual_taurus").is_dir()
    lpm = venv / "bin" / "lpm"
    version = subprocess.run([str(lpm), "--version"], capture_output=True, text=True, env=env)
    assert version.returncode == 0 and version.stdout.strip() == "lpm 0.1.0"
    result = subprocess.run(
        [str(lpm), "identify", "--epochs", "2", "--starts", "0", "--out", "X"],
        capture_output=True,
        text=True,
        cwd=elsewhere,
        env=env,
    )
    assert result.returncode == 0, result.stderr
    document = json.loads((elsewhere / "X" / "result.json").read_text())
    assert [row["test"] for row in document["objective"]["per_test"]] == [
        "taurus_15.5",
        "taurus_32.4",
        "taurus_48.3",
    ]
    assert document["verification"][0]["test"] == "taurus_29.9"
