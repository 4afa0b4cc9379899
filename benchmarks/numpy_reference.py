"""A plain vectorised-numpy forward-Euler loop over a batch: the benchmark's reference."""

from __future__ import annotations

import numpy as np

from lpm.model.parameters import PAPER_CEST, PAPER_SCALING_SPEEDS_KMH, Cest


def simulate_many_numpy(
    theta: np.ndarray,
    impact_speed_kmh: float,
    n_steps: int,
    *,
    mass_kg: float = 1591.0,
    dt_s: float = 1.25e-3,
    cest: Cest = PAPER_CEST,
    scaling_speeds_kmh=PAPER_SCALING_SPEEDS_KMH,
) -> np.ndarray:
    """The paper's scheme written directly in numpy, one vector operation per batch and step."""
    theta = np.atleast_2d(theta)
    n = theta.shape[0]
    crush_est = float(cest(impact_speed_kmh))
    s_damper = np.array(
        [np.interp(impact_speed_kmh, scaling_speeds_kmh, t) for t in theta[:, 12:15]]
    )
    s_spring = np.array(
        [np.interp(impact_speed_kmh, scaling_speeds_kmh, t) for t in theta[:, 15:18]]
    )
    k = theta[:, 0:4] * s_spring[:, None]
    c = theta[:, 4:8] * s_damper[:, None]
    zeros, ends = np.zeros(n), np.full(n, crush_est)
    nodes_k = np.stack([zeros, theta[:, 8] * crush_est, theta[:, 9] * crush_est, ends], axis=1)
    nodes_c = np.stack([zeros, theta[:, 10] * crush_est, theta[:, 11] * crush_est, ends], axis=1)

    def curve(u, nodes, heights):
        value = heights[:, 0].copy()
        for j in range(3):
            a, b = nodes[:, j], nodes[:, j + 1]
            length = b - a
            with np.errstate(divide="ignore", invalid="ignore"):
                ramp = np.where(length > 0, np.clip((u - a) / length, 0, 1), u >= a)
            value += (heights[:, j + 1] - heights[:, j]) * ramp
        return value

    x = np.zeros(n)
    v = np.full(n, impact_speed_kmh / 3.6)
    out = np.empty((n, n_steps))
    for i in range(n_steps):
        out[:, i] = x
        u = np.abs(x)
        a = -(curve(u, nodes_c, c) * v + curve(u, nodes_k, k) * x) / mass_kg
        x, v = x + dt_s * v, v + dt_s * a
    return out
