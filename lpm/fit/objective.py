"""The identification objective of Eq. 8-9 as a CasADi function of the parameter vector."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from lpm.model.equations import (
    DEFAULT_SMOOTHING_M,
    Form,
    displacement_error,
    model_inputs,
    simulator,
)
from lpm.model.parameters import N_PARAMETERS
from lpm.model.vehicle import VehicleModel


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


class CrashObjective:
    """Etot = sum_n E_n (Eq. 8-9) over measured crashes, for one model form.

    Parameters
    ----------
    model : VehicleModel
        Supplies mass, Cest, scaling speeds, step and integrator; its theta is not used.
    measurements : sequence of Measurement
        The crashes to compare with.
    form : {"exact", "smooth"}
        Model form.

    Attributes
    ----------
    function : casadi.Function
        ``f(theta, eps) -> (Etot, E)`` with E the per-test errors (a column).
    """

    def __init__(
        self, model: VehicleModel, measurements: Sequence[Measurement], form: Form = "exact"
    ) -> None:
        self.model = model
        self.measurements = list(measurements)
        self.form = form
        theta = ca.MX.sym("theta", N_PARAMETERS)
        eps = ca.MX.sym("eps")
        errors = [
            displacement_error(x, ca.DM(meas.displacement_m).T)
            for x, meas in zip(self._displacements(theta, eps), self.measurements, strict=True)
        ]
        per_test = ca.vertcat(*errors)
        self.function = ca.Function(
            "objective",
            [theta, eps],
            [ca.sum1(per_test), per_test],
            ["theta", "eps"],
            ["total", "per_test"],
        )

    def _displacements(self, theta, eps) -> list:
        """Simulated displacement rows of every measurement, as CasADi expressions."""
        rows = []
        for meas in self.measurements:
            sim = simulator(meas.displacement_m.size, self.form, self.model.integrator)
            x, _, _ = sim(theta, *model_inputs(self.model, meas.impact_speed_kmh), eps)
            rows.append(x)
        return rows

    def residual_function(self, theta, eps):
        """Stacked residuals r with sum(r^2) = Etot: each test's (x - s) * sqrt(1000 / L)."""
        parts = [
            (x - ca.DM(meas.displacement_m).T) * np.sqrt(1000.0 / meas.displacement_m.size)
            for x, meas in zip(self._displacements(theta, eps), self.measurements, strict=True)
        ]
        return ca.vertcat(*[ca.vec(part) for part in parts])

    def per_test(self, theta: np.ndarray, eps: float = DEFAULT_SMOOTHING_M) -> np.ndarray:
        """E_n for each measurement."""
        return np.asarray(self.function(theta, eps)[1]).ravel()

    def __call__(self, theta: np.ndarray, eps: float = DEFAULT_SMOOTHING_M) -> float:
        """Etot at ``theta``."""
        return float(self.function(theta, eps)[0])
