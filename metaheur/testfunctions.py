"""Standard test functions, vectorised over rows: X of shape (P, D) -> (P,)."""

from __future__ import annotations

import numpy as np


def sphere(x: np.ndarray) -> np.ndarray:
    """Sum of squares; minimum 0 at the origin."""
    return np.sum(np.square(x), axis=-1)


def rosenbrock(x: np.ndarray) -> np.ndarray:
    """Rosenbrock's valley; minimum 0 at (1, ..., 1)."""
    return np.sum(
        100.0 * np.square(x[..., 1:] - np.square(x[..., :-1])) + np.square(1.0 - x[..., :-1]),
        axis=-1,
    )


def rastrigin(x: np.ndarray) -> np.ndarray:
    """Rastrigin's function; minimum 0 at the origin, many local minima."""
    return 10.0 * x.shape[-1] + np.sum(np.square(x) - 10.0 * np.cos(2 * np.pi * x), axis=-1)


def ackley(x: np.ndarray) -> np.ndarray:
    """Ackley's function; minimum 0 at the origin."""
    d = x.shape[-1]
    return (
        -20.0 * np.exp(-0.2 * np.sqrt(np.sum(np.square(x), axis=-1) / d))
        - np.exp(np.sum(np.cos(2 * np.pi * x), axis=-1) / d)
        + 20.0
        + np.e
    )


# name: (function, bound half-width, known minimum)
STANDARD = {
    "sphere": (sphere, 5.12, 0.0),
    "rosenbrock": (rosenbrock, 2.048, 0.0),
    "rastrigin": (rastrigin, 5.12, 0.0),
    "ackley": (ackley, 32.768, 0.0),
}
