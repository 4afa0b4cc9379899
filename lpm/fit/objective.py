"""The identification objective of Eq. 8-9, the one implementation every consumer uses.

E_n = 1000 / L sum_i (x_sim,i - x_meas,i)^2 over the L samples of test n [m^2 x 1000 / L], and
Etot = sum_n E_n. As residuals, r = (x_sim - x_meas) sqrt(1000 / L) per test, sum r^2 = Etot.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np


@dataclass(frozen=True)
class Measurement:
    """A measured displacement on the model grid, starting at impact.

    Attributes
    ----------
    name : str
        Test label.
    impact_speed_kmh : float
        Impact speed [km/h].
    displacement_m : numpy.ndarray
        Displacement samples every ``dt_s`` of the model, first sample 0.
    """

    name: str
    impact_speed_kmh: float
    displacement_m: np.ndarray


def residual_weight(n_samples: int) -> float:
    """sqrt(1000 / L): the weight that makes the sum of squared residuals E_n (Eq. 9)."""
    return float(np.sqrt(1000.0 / n_samples))


def displacement_error(simulated_m, measured_m):
    """E_n of Eq. 9 along the last axis: 1000 / L times the sum of squared displacement
    errors [m^2].

    Works on numpy arrays (one simulation, or many as rows: returns a float or an array; +inf
    where a simulation is not finite) and on CasADi expressions (a row or column).
    """
    diff = simulated_m - measured_m
    if isinstance(diff, ca.MX | ca.SX | ca.DM):
        return ca.sumsqr(diff) / diff.numel() * 1000
    diff = np.asarray(diff, dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):
        error = np.mean(diff * diff, axis=-1) * 1000
    error = np.where(np.isfinite(error), error, np.inf)
    return float(error) if error.ndim == 0 else error
