"""What a long command says while it works: plain lines off a terminal, one line when C code is
compiled, one clean line when it cannot be."""

from __future__ import annotations

import warnings

import numpy as np

import metaheur
from lpm.model import compiled, fastsim
from lpm.model.vehicle import paper_model


def test_progress_off_a_terminal_is_a_few_plain_lines(capsys):
    result = metaheur.minimize(
        lambda x: float(np.sum(x**2)),
        [-1.0, -1.0],
        [1.0, 1.0],
        method="firefly",
        seed=0,
        max_epochs=270,
        progress=True,
    )
    err = capsys.readouterr().err
    assert "\r" not in err
    lines = err.splitlines()
    assert 3 <= len(lines) <= 12
    assert lines[0] == "firefly: start, epoch 0/270"
    assert lines[-1].startswith("firefly: finished, epoch 270/270, best=")
    assert f"{result.fun:.6g}" in lines[-1]


def test_a_compilation_is_announced_once(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("LPM_CACHE_DIR", str(tmp_path))
    source = "double lpm_twice(double x) { return 2 * x; }\n"
    first = compiled.compile_cached(source, "twice", ["-O1", "-fPIC", "-shared"])
    notice = capsys.readouterr().err
    assert notice.count("\n") == 1 and notice.startswith("lpm: compiling C code for twice")
    again = compiled.compile_cached(source, "twice", ["-O1", "-fPIC", "-shared"])
    assert again == first and capsys.readouterr().err == ""  # a cache hit is silent


def test_without_a_compiler_one_clean_note(monkeypatch, capsys):
    compiled_x = fastsim.simulate_many(paper_model().theta[None, :], 29.9, 50, backend="c")
    capsys.readouterr()

    def no_compiler(*args, **kwargs):
        raise compiled.CompileError("no C compiler found")

    monkeypatch.setattr(fastsim, "compile_cached", no_compiler)
    fastsim._compiled_library.cache_clear()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            x = fastsim.simulate_many(paper_model().theta[None, :], 29.9, 50)
        err = capsys.readouterr().err
    finally:
        fastsim._compiled_library.cache_clear()
    assert err == "lpm: note: simulations run in CasADi's VM (slower): no C compiler found\n"
    assert np.allclose(x, compiled_x, rtol=1e-9, atol=1e-12)  # the same crash either way
