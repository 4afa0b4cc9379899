"""Residuals of Eq. 8-9 and their exact Jacobian, compiled: the engine of the Ipopt stage.

``sum(r^2) = Etot`` with r the stacked ``(x_sim - x_meas) sqrt(1000 / L)`` of every test, for
a model with any effects. The Jacobian dr/d(values) comes from forward sensitivities along the
simulation (:func:`lpm.model.dynamics.sensitivity_step_function`): the columns of the 18 paper
parameters through the Jacobian of the per-crash constants, then one per effect parameter,
all exact derivatives by CasADi. The whole function is generated as C and compiled once per
model structure and set of test lengths (the measured data are inputs, not constants, so the
cache serves any data of the same lengths).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from pathlib import Path

import casadi as ca
import numpy as np

from lpm.fit.objective import Measurement, residual_weight
from lpm.model.compiled import CompiledFunction, compiled_function, compiled_function_of
from lpm.model.dynamics import (
    initial_state,
    n_states,
    sensitivity_step_function,
    step_function,
)
from lpm.model.equations import Form, constants_function, n_constants
from lpm.model.parameters import N_PARAMETERS
from lpm.model.vehicle import VehicleModel


def objective_hessian_function(
    model: VehicleModel, impact_speeds_kmh: Sequence[float], lengths: Sequence[int], form: Form
) -> ca.Function:
    """``f(values, eps, s_1, ..., s_T) -> (Etot, gradient, Hessian)`` in every parameter, the
    Hessian exact (second-order terms of the residuals included), by CasADi's automatic
    differentiation of the residuals."""
    residuals = residual_jacobian_function(model, impact_speeds_kmh, lengths, form, False)
    values = ca.MX.sym("values", len(model.parameter_names))
    eps = ca.MX.sym("eps")
    data = [ca.MX.sym(f"s{i}", length) for i, length in enumerate(lengths)]
    total = ca.sumsqr(residuals(values, eps, *data))
    hessian, gradient = ca.hessian(total, values)
    name = residuals.name().replace("res_", "hess_", 1)
    return ca.Function(name, [values, eps, *data], [total, gradient, hessian])


def residual_jacobian_function(
    model: VehicleModel,
    impact_speeds_kmh: Sequence[float],
    lengths: Sequence[int],
    form: Form,
    with_jacobian: bool = True,
) -> ca.Function:
    """``f(values, eps, s_1, ..., s_T) -> (r, J)`` (or ``-> r``) as a CasADi function, ``values``
    every parameter of the model (the 18, then its effects')."""
    effects = model.effects
    n_q, n_s = n_constants(form), n_states(effects)
    n_all = len(model.parameter_names)
    if with_jacobian:
        step = sensitivity_step_function(effects, form, model.integrator)
    else:
        full = step_function(effects, form, model.integrator)
        inputs = full.sx_in()
        step = ca.Function(full.name() + "_state", inputs, full.call(inputs)[:1])
    values = ca.MX.sym("values", n_all)
    theta, p = values[:N_PARAMETERS], values[N_PARAMETERS:]
    eps = ca.MX.sym("eps")
    data, residuals, jacobians = [], [], []
    for speed, length in zip(impact_speeds_kmh, lengths, strict=True):
        measured = ca.MX.sym(f"s{len(data)}", length)
        data.append(measured)
        v0, mass, cest, speeds, dt = model.crash_inputs(speed)
        q = constants_function(form)(theta, v0, cest, speeds)
        weight = residual_weight(length)
        start = ca.vertcat(*initial_state(effects, v0 / 3.6))
        if with_jacobian:
            start = ca.vertcat(start, ca.DM.zeros(n_s * (n_q + n_all - N_PARAMETERS)))
        states = ca.horzcat(start, step.mapaccum("run", length - 1)(start, q, mass, dt, eps, p))
        if with_jacobian:
            # Row 0 of S (dx/d(constants, p)) sits every n_s entries after the states.
            sx = states[n_s::n_s, :].T
            dq_dtheta = ca.jacobian(q, values)[:, :N_PARAMETERS]
            jacobian = ca.horzcat(ca.mtimes(sx[:, :n_q], dq_dtheta), sx[:, n_q:])
            jacobians.append(weight * jacobian)
        residuals.append((states[0, :].T - measured) * weight)
    kind = "resjac" if with_jacobian else "res"
    label = "_".join([form, model.integrator, *model.effect_names, *map(str, lengths)])
    outputs = [ca.vertcat(*residuals)] + ([ca.vertcat(*jacobians)] if with_jacobian else [])
    return ca.Function(f"{kind}_{label}", [values, eps, *data], outputs)


def recipe(
    model: VehicleModel,
    impact_speeds_kmh: Sequence[float],
    lengths: Sequence[int],
    form: Form,
    with_jacobian: bool = True,
) -> str:
    """Everything :func:`residual_jacobian_function` makes its function of: this module's
    source, the serialised step and constants functions, and every constant of every crash
    (the key of :func:`lpm.model.compiled.compiled_function_of`)."""
    effects, integrator = model.effects, model.integrator
    if with_jacobian:
        step = sensitivity_step_function(effects, form, integrator)
    else:
        step = step_function(effects, form, integrator)
    parts = [
        Path(__file__).read_text(),
        step.serialize(),
        constants_function(form).serialize(),
        repr((form, integrator, with_jacobian, model.effect_names, len(model.parameter_names))),
    ]
    for speed, length in zip(impact_speeds_kmh, lengths, strict=True):
        crash = model.crash_inputs(speed)
        inputs = [np.asarray(value, dtype=float).tolist() for value in crash]
        start = initial_state(effects, crash[0] / 3.6)
        parts.append(repr((inputs, [float(value) for value in start], length)))
        parts.append(repr(residual_weight(length)))
    return "\n".join(parts)


class Residuals:
    """Compiled residuals and Jacobian of a model against a set of measurements.

    Parameters
    ----------
    model : VehicleModel
        Its effects, mass, Cest, scaling speeds, step and integrator (its values are not used).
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
        self.with_jacobian, self.without_jacobian = (
            compiled_function_of(
                recipe(model, speeds, lengths, form, jacobian),
                lambda jacobian=jacobian: residual_jacobian_function(
                    model, speeds, lengths, form, jacobian
                ),
            )
            for jacobian in (True, False)
        )
        self._data = [m.displacement_m for m in self.measurements]
        self._model, self._speeds, self._lengths, self._form = model, speeds, lengths, form
        self._second_order: ca.Function | None = None

    def twin(self) -> Residuals:
        """The same compiled functions with buffers of their own, for another thread (CasADi's
        own functions are shared: a call of one checks out its own memory)."""
        twin = copy.copy(self)
        twin.with_jacobian, twin.without_jacobian = (
            function.twin() if isinstance(function, CompiledFunction) else function
            for function in (self.with_jacobian, self.without_jacobian)
        )
        twin._second_order = None
        return twin

    def residuals(self, values: np.ndarray, eps: float) -> np.ndarray:
        """Residuals r (N,) alone, at every parameter's value."""
        return np.asarray(
            self.without_jacobian(np.asarray(values, dtype=float), eps, *self._data)
        ).ravel()

    def __call__(self, values: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
        """Residuals r (N,) and their Jacobian (N, parameters) at every parameter's value."""
        r, jac = self.with_jacobian(np.asarray(values, dtype=float), eps, *self._data)
        return np.asarray(r).ravel(), np.asarray(jac)

    def second_order(self, values: np.ndarray, eps: float) -> tuple[float, np.ndarray, np.ndarray]:
        """Etot, its gradient (parameters,) and its exact Hessian (parameters, parameters) at
        every parameter's value; the function is compiled on first use."""
        if self._second_order is None:
            self._second_order = compiled_function(
                objective_hessian_function(self._model, self._speeds, self._lengths, self._form)
            )
        total, gradient, hessian = self._second_order(
            np.asarray(values, dtype=float), eps, *self._data
        )
        etot = float(np.asarray(total).ravel()[0])
        return etot, np.asarray(gradient).ravel(), np.asarray(hessian)
