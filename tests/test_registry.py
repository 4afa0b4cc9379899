"""Effects from outside the library in model.json: from a user's file (``--effects-from`` on
every command that loads a model) and from an installed distribution's ``lpm.effects`` entry
point (a tiny distribution written here and put on sys.path, found by importlib.metadata)."""

from __future__ import annotations

import importlib
import json
import sys

import numpy as np
import pandas as pd
import pytest

from lpm.analysis.discover import candidate_library
from lpm.cli import main
from lpm.model.registry import ENTRY_POINT_GROUP, load_effects
from lpm.model.simulate import simulate
from lpm.model.vehicle import load_model, paper_model
from tests.test_discover import USER_EFFECT

VALUES = {"series_k_npm": 3e5, "series_tau_s": 0.03}
DISTRIBUTION = "lpm-plugin-effects"
ENTRY_POINT = "series_spring_damper = lpm_plugin_effects:SeriesSpringDamper"


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def _commands(model_path, out):
    """Every command that loads a model, with its arguments."""
    return {
        "simulate": ["simulate", model_path, "--v0", 40, "--out", out / "sim.csv"],
        "sensitivity": ["sensitivity", model_path, "--v0", 40, "--out", out / "sens"],
        "predict": ["predict", model_path, "--v0", 40, "--out", out / "pred"],
        "design": ["design", model_path, "--v0", 40, "--max-crush", 0.8, "--vary", "k1_s"]
        + ["--out", out / "design"],
        "identify": ["identify", "--stage", "local", "--start", model_path, "--out", out / "id"],
    }


@pytest.fixture()
def user_model(tmp_path):
    path = tmp_path / "my_effects.py"
    path.write_text(USER_EFFECT)
    effects = tuple(load_effects(path))
    model = paper_model().with_effects(effects, VALUES)
    model.save(tmp_path / "model.json")
    return path, effects, model


def test_a_model_json_records_the_file_of_a_user_effect(user_model, tmp_path):
    path, _, _ = user_model
    document = json.loads((tmp_path / "model.json").read_text())
    assert document["effects"] == ["series_spring_damper"]
    assert document["effect_sources"] == {"series_spring_damper": {"file": str(path.resolve())}}
    assert paper_model().to_dict()["effect_sources"] == {}  # the library's: nothing to say


def test_every_command_names_the_missing_effect_and_its_file(user_model, tmp_path, capsys):
    path, _, _ = user_model
    out = tmp_path / "out"
    for command, argv in _commands(tmp_path / "model.json", out).items():
        code, stdout, err = _run(capsys, *argv)
        assert code == 2, command
        assert len(err.strip().splitlines()) == 1, (command, err)
        assert "series_spring_damper" in err and f"--effects-from {path.resolve()}" in err, err
        assert not out.exists(), command


def test_effects_from_loads_the_model_on_every_command(user_model, tmp_path, capsys):
    path, effects, model = user_model
    out = tmp_path / "out"
    commands = _commands(tmp_path / "model.json", out)
    for command in ("simulate", "sensitivity", "predict", "design"):
        code, _, err = _run(capsys, *commands[command], "--effects-from", path)
        assert code == 0, (command, err)
    simulated = pd.read_csv(out / "sim.csv")["displacement [m]"].to_numpy()
    expected = simulate(model, 40.0).displacement_m
    assert np.allclose(simulated, expected, atol=1e-9)
    # The user effect acts: without it the crash differs.
    plain = simulate(paper_model(), 40.0).displacement_m
    assert np.max(np.abs(plain[:100] - expected[:100])) > 1e-3
    sensitivity = json.loads((out / "sens" / "sensitivity.json").read_text())
    assert "series_k_npm" in sensitivity["parameters"]
    # identify loads it too, then refuses it for what it is (a start with effects).
    code, _, err = _run(capsys, *commands["identify"], "--effects-from", path)
    assert code == 2 and "a model with effects cannot start lpm identify" in err
    assert load_model(tmp_path / "model.json", effects).effect_parameters == VALUES


@pytest.fixture()
def installed_plugin(tmp_path, monkeypatch):
    """A distribution offering the user effect as an entry point, installed into a folder of
    sys.path (what pip writes: the module and a .dist-info with entry_points.txt)."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "lpm_plugin_effects.py").write_text(USER_EFFECT)
    info = site / "lpm_plugin_effects-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {DISTRIBUTION}\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\n{ENTRY_POINT}\n")
    monkeypatch.syspath_prepend(str(site))
    importlib.invalidate_caches()
    yield site
    sys.modules.pop("lpm_plugin_effects", None)


def test_an_entry_point_effect_is_a_candidate_and_round_trips(installed_plugin, tmp_path, capsys):
    library = candidate_library()
    assert "series_spring_damper" in library and "unloading_hysteresis" in library
    effect = library["series_spring_damper"]
    model = paper_model().with_effects((effect,), VALUES)
    model.save(tmp_path / "model.json")
    document = json.loads((tmp_path / "model.json").read_text())
    assert document["effect_sources"] == {
        "series_spring_damper": {"entry_point": ENTRY_POINT, "distribution": DISTRIBUTION}
    }
    # Found without --effects-from, and simulated as the model in memory.
    code, _, err = _run(
        capsys, "simulate", tmp_path / "model.json", "--v0", 40, "--out", tmp_path / "s.csv"
    )
    assert code == 0, err
    simulated = pd.read_csv(tmp_path / "s.csv")["displacement [m]"].to_numpy()
    assert np.allclose(simulated, simulate(model, 40.0).displacement_m, atol=1e-9)
    # Uninstalled: the one line says which distribution to install.
    sys.path.remove(str(installed_plugin))
    importlib.invalidate_caches()
    code, _, err = _run(
        capsys, "simulate", tmp_path / "model.json", "--v0", 40, "--out", tmp_path / "t.csv"
    )
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert f"entry point {ENTRY_POINT}: install {DISTRIBUTION}" in err
    assert not (tmp_path / "t.csv").exists()


def test_a_broken_entry_point_is_one_line_naming_it(installed_plugin, tmp_path, capsys):
    info = installed_plugin / "lpm_plugin_effects-1.0.dist-info" / "entry_points.txt"
    info.write_text(f"[{ENTRY_POINT_GROUP}]\nother_name = lpm_plugin_effects:SeriesSpringDamper\n")
    importlib.invalidate_caches()
    code, _, err = _run(capsys, "discover", "--out", tmp_path / "out")
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "entry point other_name" in err and DISTRIBUTION in err
    assert "names the effect 'series_spring_damper'" in err
    assert not (tmp_path / "out").exists()


def test_two_files_defining_one_effect_name_are_refused(user_model, tmp_path, capsys):
    """Which definition would run is not for the order of the options to decide: two files
    defining the same effect name are refused in one line naming both; the same file given
    twice is one file."""
    path, _, _ = user_model
    twin = tmp_path / "twin.py"
    twin.write_text(path.read_text())
    out = tmp_path / "sim.csv"
    model = tmp_path / "model.json"
    argv = ["simulate", model, "--v0", 40, "--out", out, "--effects-from", path]
    code, _, err = _run(capsys, *argv, "--effects-from", twin)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert f"--effects-from {twin}" in err and f"--effects-from {path}" in err
    assert "series_spring_damper" in err and not out.exists()
    code, _, err = _run(capsys, *argv, "--effects-from", path)
    assert code == 0, err


def test_an_effect_taken_from_another_file_than_recorded_is_warned_about(
    user_model, tmp_path, capsys
):
    """model.json records the file of its effect; given another file that defines it, the run
    goes on with a warning naming both (the recorded one, not a copy, is what made it)."""
    path, _, _ = user_model
    copy = tmp_path / "elsewhere" / "copy.py"
    copy.parent.mkdir()
    copy.write_text(path.read_text())
    model = tmp_path / "model.json"
    argv = ["simulate", model, "--v0", 40, "--out", tmp_path / "s.csv"]
    code, _, err = _run(capsys, *argv, "--effects-from", copy)
    assert code == 0, err
    assert f"came from {path.resolve()}; it is taken from {copy.resolve()}" in err
    code, _, err = _run(capsys, *argv, "--effects-from", path)
    assert code == 0 and "came from" not in err
    # Said once, though sensitivity also reads the model for the tests it names.
    sensitivity = ["sensitivity", model, "--v0", 40, "--out", tmp_path / "sens"]
    code, _, err = _run(capsys, *sensitivity, "--effects-from", copy)
    assert code == 0 and err.count("came from") == 1, err
