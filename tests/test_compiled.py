"""Compiled CasADi functions called on numpy arrays agree with CasADi's own evaluation of the
same function (its virtual machine), matrices in their orientation included."""

from __future__ import annotations

import pickle

import casadi as ca
import numpy as np
import pytest

from lpm.model.compiled import CompiledFunction, compiled_function, compiled_function_of


def _function() -> ca.Function:
    x = ca.SX.sym("x", 3)
    y = ca.SX.sym("y", 2)
    scale = ca.SX.sym("scale")
    vector = ca.sin(x) * scale
    matrix = ca.mtimes(x, y.T) + ca.DM(np.arange(6.0).reshape(3, 2))  # 3 x 2, not symmetric
    return ca.Function("lpm_test_compiled", [x, y, scale], [vector, matrix])


@pytest.fixture(scope="module")
def compiled():
    function = compiled_function(_function())
    if not isinstance(function, CompiledFunction):
        pytest.skip("no C compiler: the function runs in CasADi's virtual machine")
    return function


def test_outputs_equal_casadi_evaluation(compiled):
    reference = _function()
    x, y = np.array([0.3, -1.2, 2.0]), np.array([4.0, -0.5])
    vector, matrix = compiled(x, y, 1.5)
    expected_vector, expected_matrix = (np.asarray(out) for out in reference(x, y, 1.5))
    assert vector.shape == (3, 1) and matrix.shape == (3, 2)
    assert np.allclose(vector, expected_vector, rtol=1e-14, atol=0)
    assert np.allclose(matrix, expected_matrix, rtol=1e-14, atol=0)
    # Each call returns new arrays: an earlier answer is not overwritten.
    again, _ = compiled(2 * x, y, 1.5)
    assert np.allclose(vector, expected_vector) and not np.allclose(again, vector)


def test_a_pickled_function_evaluates_alike(compiled):
    clone = pickle.loads(pickle.dumps(compiled))
    x, y = np.array([0.1, 0.2, 0.3]), np.array([1.0, 2.0])
    for first, second in zip(compiled(x, y, 2.0), clone(x, y, 2.0), strict=True):
        assert np.array_equal(first, second)


def test_wrong_input_sizes_are_refused(compiled):
    with pytest.raises(ValueError, match="input 0 has 2 values, not 3"):
        compiled(np.zeros(2), np.zeros(2), 1.0)
    with pytest.raises(TypeError, match="takes 3 inputs"):
        compiled(np.zeros(3), np.zeros(2))


def test_a_compiled_recipe_is_found_without_building_it(tmp_path, monkeypatch):
    monkeypatch.setenv("LPM_CACHE_DIR", str(tmp_path))
    builds = []

    def build():
        builds.append(1)
        return _function()

    first = compiled_function_of("recipe one", build)
    if not isinstance(first, CompiledFunction):
        pytest.skip("no C compiler: nothing is cached")
    again = compiled_function_of("recipe one", build)
    assert len(builds) == 1  # found by its recipe: not built, not generated again
    x, y = np.array([0.3, -1.2, 2.0]), np.array([4.0, -0.5])
    for expected, found in zip(first(x, y, 1.5), again(x, y, 1.5), strict=True):
        assert np.array_equal(expected, found)
    compiled_function_of("recipe two", build)
    assert len(builds) == 2  # another recipe is built


def test_twins_evaluate_alike_with_buffers_of_their_own(compiled):
    twin = compiled.twin()
    x, y = np.array([0.3, -1.2, 2.0]), np.array([4.0, -0.5])
    assert twin.buffer is not compiled.buffer
    for expected, found in zip(compiled(x, y, 1.5), twin(x, y, 1.5), strict=True):
        assert np.array_equal(expected, found)


def test_bound_inputs_are_set_once_and_kept_by_twins_and_pickles(compiled):
    """A function bound to its last inputs evaluates as the full call with them, call after
    call, in twins and across a pickle, while the unbound function is untouched."""
    reference = _function()
    x, y = np.array([0.3, -1.2, 2.0]), np.array([4.0, -0.5])
    bound = compiled.bound(y, 1.5).twin()
    again = pickle.loads(pickle.dumps(compiled.bound(1.5))).bound(y)
    with pytest.raises(TypeError):
        bound(x, y, 1.5)
    for point in (x, 2 * x):
        expected = [np.asarray(out) for out in reference(point, y, 1.5)]
        for function in (bound, again):
            for found, wanted in zip(function(point), expected, strict=True):
                assert np.allclose(found, wanted.reshape(found.shape), rtol=1e-14, atol=0)
    assert np.array_equal(compiled(x, -y, 2.0)[1], np.asarray(reference(x, -y, 2.0)[1]))
