"""Residuals of Eq. 8-9 and their exact Jacobian, compiled: the engine of the Ipopt stage.

``sum(r^2) = Etot`` with r the stacked ``(x_sim - x_meas) sqrt(1000 / L)`` of every test. The
Jacobian dr/dtheta comes from forward sensitivities along the simulation
(:func:`lpm.model.sensitivity_step_function`) times the Jacobian of the per-crash constants,
both exact derivatives by CasADi. The whole function is generated as C and compiled once per
set of test lengths (the measured data are inputs, not constants, so the cache serves any data
of the same lengths).
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from lpm.compiled import compiled_function
from lpm.model import (
    Form,
    constants_function,
    model_inputs,
    n_constants,
    sensitivity_step_function,
    step_function,
)
from lpm.objective import Measurement
from lpm.parameters import N_PARAMETERS
from lpm.vehicle import VehicleModel


def residual_jacobian_function(
    model: VehicleModel,
    impact_speeds_kmh: Sequence[float],
    lengths: Sequence[int],
    form: Form,
    with_jacobian: bool = True,
) -> ca.Function:
    """``f(theta, eps, s_1, ..., s_T) -> (r, J)`` (or ``-> r``) as a CasADi function."""
    theta = ca.MX.sym("theta", N_PARAMETERS)
    eps = ca.MX.sym("eps")
    n_q = n_constants(form)
    sens = sensitivity_step_function(form, model.integrator)
    plain = step_function(form, model.integrator)
    data, residuals, jacobians = [], [], []
    for speed, length in zip(impact_speeds_kmh, lengths, strict=True):
        measured = ca.MX.sym(f"s{len(data)}", length)
        data.append(measured)
        v0, mass, cest, speeds, dt = model_inputs(model, speed)
        q = constants_function(form)(theta, v0, cest, speeds)
        weight = np.sqrt(1000.0 / length)
        if with_jacobian:
            start = ca.vertcat(0, v0 / 3.6, ca.DM.zeros(2 * n_q))
            states = ca.horzcat(start, sens.mapaccum("run", length - 1)(start, q, mass, dt, eps))
            jacobians.append(weight * ca.mtimes(states[2::2, :].T, ca.jacobian(q, theta)))
        else:
            start = ca.vertcat(0, v0 / 3.6)
            states = ca.horzcat(start, plain.mapaccum("run", length - 1)(start, q, mass, dt, eps))
        residuals.append((states[0, :].T - measured) * weight)
    kind = "resjac" if with_jacobian else "res"
    name = f"{kind}_{form}_{model.integrator}_" + "_".join(str(n) for n in lengths)
    outputs = [ca.vertcat(*residuals)] + ([ca.vertcat(*jacobians)] if with_jacobian else [])
    return ca.Function(name, [theta, eps, *data], outputs)


class Residuals:
    """Compiled residuals and Jacobian of a set of measurements.

    Parameters
    ----------
    model : VehicleModel
        Mass, Cest, scaling speeds, step, integrator.
    measurements : sequence of Measurement
        The crashes to compare with.
    form : {"smooth", "exact"}
        Model form (the exact form's Jacobian exists almost everywhere).
    """

    def __init__(
        self, model: VehicleModel, measurements: Sequence[Measurement], form: Form = "smooth"
    ) -> None:
        self.measurements = list(measurements)
        speeds = [m.impact_speed_kmh for m in self.measurements]
        lengths = [m.displacement_m.size for m in self.measurements]
        self.with_jacobian = compiled_function(
            residual_jacobian_function(model, speeds, lengths, form, with_jacobian=True)
        )
        self.without_jacobian = compiled_function(
            residual_jacobian_function(model, speeds, lengths, form, with_jacobian=False)
        )
        self._data = [m.displacement_m for m in self.measurements]

    def residuals(self, theta: np.ndarray, eps: float) -> np.ndarray:
        """Residuals r (N,) alone."""
        return np.asarray(
            self.without_jacobian(np.asarray(theta, dtype=float), eps, *self._data)
        ).ravel()

    def __call__(self, theta: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
        """Residuals r (N,) and Jacobian dr/dtheta (N, 18)."""
        r, jac = self.with_jacobian(np.asarray(theta, dtype=float), eps, *self._data)
        return np.asarray(r).ravel(), np.asarray(jac)
