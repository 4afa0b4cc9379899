"""Residuals of Eq. 8-9 and their exact Jacobian, compiled: the engine of the Ipopt stage.

``sum(r^2) = Etot`` with r the stacked ``(x_sim - x_meas) sqrt(1000 / L)`` of every test. The
Jacobian dr/dtheta comes from forward sensitivities along the simulation
(:func:`lpm.model.equations.sensitivity_step_function`) times the Jacobian of the per-crash
constants, both exact derivatives by CasADi. The whole function is generated as C and compiled
once per set of test lengths (the measured data are inputs, not constants, so the cache serves any
data of the same lengths).

With an effect of :mod:`lpm.model.effects`, the residuals are those of the extended model and the
Jacobian has a column for each of the effect's parameters after the 18 of theta.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from lpm.fit.objective import Measurement
from lpm.model.compiled import compiled_function
from lpm.model.effects import effect_named, effect_sensitivity_step, effect_step_function
from lpm.model.equations import (
    Form,
    constants_function,
    model_inputs,
    n_constants,
    sensitivity_step_function,
    step_function,
)
from lpm.model.parameters import N_PARAMETERS
from lpm.model.vehicle import VehicleModel


def _step(form: Form, integrator: str, effect: str | None, with_jacobian: bool):
    """``step(state, constants, mass_kg, dt, eps, extra) -> next state`` (with the sensitivity
    appended when ``with_jacobian``), its number of states, and of effect parameters."""
    if effect is not None:
        described = effect_named(effect)
        if with_jacobian:
            step = effect_sensitivity_step(effect, form)
        else:
            full = effect_step_function(effect, form)
            inputs = full.sx_in()
            step = ca.Function(full.name() + "_state", inputs, full.call(inputs)[:1])
        return step, described.n_states, len(described.parameters)
    plain = (sensitivity_step_function if with_jacobian else step_function)(form, integrator)
    inputs = [*plain.sx_in(), ca.SX.sym("extra", 0)]
    return ca.Function(plain.name() + "_with_extra", inputs, plain.call(inputs[:-1])), 2, 0


def residual_jacobian_function(
    model: VehicleModel,
    impact_speeds_kmh: Sequence[float],
    lengths: Sequence[int],
    form: Form,
    with_jacobian: bool = True,
    effect: str | None = None,
) -> ca.Function:
    """``f(theta, extra, eps, s_1, ..., s_T) -> (r, J)`` (or ``-> r``) as a CasADi function;
    ``extra`` holds the effect's parameters (empty without an effect)."""
    n_q = n_constants(form)
    step, n_s, n_e = _step(form, model.integrator, effect, with_jacobian)
    theta = ca.MX.sym("theta", N_PARAMETERS)
    extra = ca.MX.sym("extra", n_e)
    eps = ca.MX.sym("eps")
    data, residuals, jacobians = [], [], []
    for speed, length in zip(impact_speeds_kmh, lengths, strict=True):
        measured = ca.MX.sym(f"s{len(data)}", length)
        data.append(measured)
        v0, mass, cest, speeds, dt = model_inputs(model, speed)
        q = constants_function(form)(theta, v0, cest, speeds)
        weight = np.sqrt(1000.0 / length)
        initial = effect_named(effect).initial_state(v0 / 3.6) if effect else [0.0, v0 / 3.6]
        start = ca.vertcat(*initial)
        if with_jacobian:
            start = ca.vertcat(start, ca.DM.zeros(n_s * (n_q + n_e)))
        run = step.mapaccum("run", length - 1)
        states = ca.horzcat(start, run(start, q, mass, dt, eps, extra))
        if with_jacobian:
            # Row 0 of S (dx/d(constants, extra)) sits every n_s entries after the states.
            sx = states[n_s::n_s, :].T
            blocks = [ca.mtimes(sx[:, :n_q], ca.jacobian(q, theta))]
            if n_e:
                blocks.append(sx[:, n_q:])
            jacobians.append(weight * ca.horzcat(*blocks))
        residuals.append((states[0, :].T - measured) * weight)
    kind = "resjac" if with_jacobian else "res"
    label = effect or model.integrator
    name = f"{kind}_{form}_{label}_" + "_".join(str(n) for n in lengths)
    outputs = [ca.vertcat(*residuals)] + ([ca.vertcat(*jacobians)] if with_jacobian else [])
    return ca.Function(name, [theta, extra, eps, *data], outputs)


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
    effect : str, optional
        An effect of :mod:`lpm.model.effects` (or ``"control"``) extending the model.
    """

    def __init__(
        self,
        model: VehicleModel,
        measurements: Sequence[Measurement],
        form: Form = "smooth",
        effect: str | None = None,
    ) -> None:
        self.measurements = list(measurements)
        speeds = [m.impact_speed_kmh for m in self.measurements]
        lengths = [m.displacement_m.size for m in self.measurements]
        self.with_jacobian, self.without_jacobian = (
            compiled_function(
                residual_jacobian_function(model, speeds, lengths, form, jacobian, effect)
            )
            for jacobian in (True, False)
        )
        self._data = [m.displacement_m for m in self.measurements]

    def residuals(self, theta: np.ndarray, eps: float, extra: np.ndarray = ()) -> np.ndarray:
        """Residuals r (N,) alone."""
        return np.asarray(
            self.without_jacobian(np.asarray(theta, dtype=float), extra, eps, *self._data)
        ).ravel()

    def __call__(
        self, theta: np.ndarray, eps: float, extra: np.ndarray = ()
    ) -> tuple[np.ndarray, np.ndarray]:
        """Residuals r (N,) and Jacobian (N, 18 + effect parameters) in (theta, extra)."""
        r, jac = self.with_jacobian(np.asarray(theta, dtype=float), extra, eps, *self._data)
        return np.asarray(r).ravel(), np.asarray(jac)
