"""Central differences, the independent definition the derivative tests compare with."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def central_difference(
    function: Callable[[np.ndarray], np.ndarray], point: np.ndarray, index: int, step: float
) -> np.ndarray:
    """(f(point + step e_index) - f(point - step e_index)) / (2 step)."""
    up, down = point.copy(), point.copy()
    up[index] += step
    down[index] -= step
    return (np.asarray(function(up)) - np.asarray(function(down))) / (2 * step)
