"""Residuals of Eq. 8-9 and their exact Jacobian, compiled: the engine of the Ipopt stage.

``sum(r^2) = Etot`` with r the stacked ``(x_sim - x_meas) sqrt(1000 / L)`` of every test, for
a model with any effects. The Jacobian dr/d(values) comes from forward sensitivities along the
simulation (:func:`lpm.model.dynamics.sensitivity_step_function`): the columns of the 18 paper
parameters through the Jacobian of the per-crash constants, then one per effect parameter,
all exact derivatives by CasADi. One function per test is generated as C and compiled once per
model structure and record length bucket (:func:`bucket_length`): the crash's constants (impact
speed, mass, Cest, scaling speeds, step, initial state), the weight and the measured record
(padded to the bucket) are its inputs, so the cache serves any data of the same structure; the
caller keeps the first L samples of each test and stacks the tests.
"""

from __future__ import annotations

import copy
import math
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

# Compiled record lengths: 2^(k/8) rounded up to a multiple of 8, so that a record of 100 to
# 10,000 samples is padded by at most 12 % of its length (4.5 % on average) and those lengths
# need 55 libraries per model structure and kind.
LADDER_STEPS_PER_DOUBLING = 8
LADDER_MULTIPLE = 8


def bucket_length(n_samples: int) -> int:
    """The length a record of ``n_samples`` is padded to: the smallest ``2^(k/8)`` rounded up
    to a multiple of 8 at or above it."""
    k = max(math.ceil(LADDER_STEPS_PER_DOUBLING * math.log2(max(n_samples, 1))) - 1, 0)
    while True:
        length = LADDER_MULTIPLE * math.ceil(2 ** (k / LADDER_STEPS_PER_DOUBLING) / LADDER_MULTIPLE)
        if length >= n_samples:
            return length
        k += 1


def crash_arguments(model: VehicleModel, impact_speed_kmh: float) -> list:
    """The crash's inputs of :func:`residual_jacobian_function` after (values, eps, cest): v0,
    mass, scaling speeds, step, then the initial state."""
    v0, mass, _, speeds, dt = model.crash_inputs(impact_speed_kmh)
    return [v0, mass, speeds, dt, np.array(initial_state(model.effects, v0 / 3.6), dtype=float)]


def objective_hessian_function(
    model: VehicleModel, impact_speeds_kmh: Sequence[float], lengths: Sequence[int], form: Form
) -> ca.Function:
    """``f(values, eps, s_1, ..., s_T) -> (Etot, gradient, Hessian)`` in every parameter, the
    Hessian exact (second-order terms of the residuals included), by CasADi's automatic
    differentiation of the residuals (every crash's constants built in)."""
    values = ca.MX.sym("values", len(model.parameter_names))
    eps = ca.MX.sym("eps")
    data = [ca.MX.sym(f"s{i}", length) for i, length in enumerate(lengths)]
    total = 0
    for speed, measured in zip(impact_speeds_kmh, data, strict=True):
        residuals = residual_jacobian_function(model, measured.numel(), form, False)
        crash = [ca.DM(np.asarray(value, dtype=float)) for value in crash_arguments(model, speed)]
        weight = residual_weight(measured.numel())
        cest = ca.DM(model.cest.as_array())
        total += ca.sumsqr(residuals(values, eps, cest, *crash, measured, weight))
    hessian, gradient = ca.hessian(total, values)
    label = "_".join([form, model.integrator, *model.effect_names, *map(str, lengths)])
    return ca.Function(f"hess_{label}", [values, eps, *data], [total, gradient, hessian])


def residual_jacobian_function(
    model: VehicleModel, n_samples: int, form: Form, with_jacobian: bool = True
) -> ca.Function:
    """``f(values, eps, cest, v0_kmh, mass_kg, speeds_kmh, dt_s, start, measured, weight) ->
    (r, J)`` (or ``-> r``) of one test of ``n_samples`` samples as a CasADi function,
    ``values`` every parameter of the model (the 18, then its effects'), ``cest`` Cest's
    (a, b, c); J's columns are dr/d(values), then dr/dc, which is dr/dCest(v0) (the crash sees
    Cest only at its own speed); only the model's structure (form, integrator, effects) is
    built in."""
    effects = model.effects
    n_q, n_s = n_constants(form), n_states(effects)
    n_all = len(model.parameter_names)
    if with_jacobian:
        step = sensitivity_step_function(effects, form, model.integrator)
    else:
        full = step_function(effects, form, model.integrator)
        inputs = full.sx_in()
        step = ca.Function(full.name() + "_state", inputs, full.call(inputs)[:1])
    constants = constants_function(form)
    values = ca.MX.sym("values", n_all)
    theta, p = values[:N_PARAMETERS], values[N_PARAMETERS:]
    eps, v0, mass, dt = (ca.MX.sym(name) for name in ("eps", "v0_kmh", "mass_kg", "dt_s"))
    cest = ca.MX.sym("cest", constants.size_in(2))
    speeds = ca.MX.sym("speeds_kmh", constants.size_in(3))
    start = ca.MX.sym("start", n_s)
    measured = ca.MX.sym("measured", n_samples)
    weight = ca.MX.sym("weight")
    q = constants(theta, v0, cest, speeds)
    initial = start
    if with_jacobian:
        initial = ca.vertcat(start, ca.DM.zeros(n_s * (n_q + n_all - N_PARAMETERS)))
    run = step.mapaccum("run", n_samples - 1)(initial, q, mass, dt, eps, p)
    states = ca.horzcat(initial, run)
    outputs = [(states[0, :].T - measured) * weight]
    if with_jacobian:
        # Row 0 of S (dx/d(constants, p)) sits every n_s entries after the states.
        sx = states[n_s::n_s, :].T
        dq_dtheta = ca.jacobian(q, values)[:, :N_PARAMETERS]
        dq_dcest = ca.jacobian(q, cest)[:, 2]
        sq = sx[:, :n_q]
        outputs.append(
            weight * ca.horzcat(ca.mtimes(sq, dq_dtheta), sx[:, n_q:], ca.mtimes(sq, dq_dcest))
        )
    kind = "resjac" if with_jacobian else "res"
    label = "_".join([form, model.integrator, *model.effect_names, str(n_samples)])
    inputs = [values, eps, cest, v0, mass, speeds, dt, start, measured, weight]
    return ca.Function(f"{kind}_{label}", inputs, outputs)


def recipe(model: VehicleModel, n_samples: int, form: Form, with_jacobian: bool = True) -> str:
    """Everything :func:`residual_jacobian_function` makes its function of: this module's
    source, the serialised step and constants functions, the structure and the length (the
    key of :func:`lpm.model.compiled.compiled_function_of`)."""
    effects, integrator = model.effects, model.integrator
    if with_jacobian:
        step = sensitivity_step_function(effects, form, integrator)
    else:
        step = step_function(effects, form, integrator)
    structure = (form, integrator, with_jacobian, model.effect_names, len(model.parameter_names))
    return "\n".join(
        [
            Path(__file__).read_text(),
            step.serialize(),
            constants_function(form).serialize(),
            repr((*structure, n_states(effects), n_samples)),
        ]
    )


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
    cest_speeds_kmh : sequence of float
        Speeds whose Cest values [m] follow the model's values in every vector evaluated
        (:attr:`lpm.fit.problem.IdentificationProblem.cest_speeds_kmh`): each test at one of
        them sees Cest at its speed from there, with its Jacobian column; none by default.
    """

    def __init__(
        self,
        model: VehicleModel,
        measurements: Sequence[Measurement],
        form: Form = "smooth",
        cest_speeds_kmh: Sequence[float] = (),
    ) -> None:
        self.measurements = list(measurements)
        lengths = [m.displacement_m.size for m in self.measurements]
        functions = {
            bucket: tuple(
                compiled_function_of(
                    recipe(model, bucket, form, jacobian),
                    lambda bucket=bucket, jacobian=jacobian: residual_jacobian_function(
                        model, bucket, form, jacobian
                    ),
                )
                for jacobian in (True, False)
            )
            for bucket in sorted({bucket_length(n) for n in lengths})
        }
        self._n_model = len(model.parameter_names)
        self._cest_speeds = tuple(float(v) for v in cest_speeds_kmh)
        self._cest = model.cest.as_array()
        # Per test: its length, its (with Jacobian, without) functions of (values, eps, cest),
        # the index of its speed among the refined Cest speeds (None: the model's Cest) and
        # the model's Cest at its speed.
        self._tests = []
        for m, n in zip(self.measurements, lengths, strict=True):
            padded = np.zeros(bucket_length(n))
            padded[:n] = m.displacement_m
            arguments = [*crash_arguments(model, m.impact_speed_kmh), padded, residual_weight(n)]
            pair = tuple(_bound(f, arguments) for f in functions[bucket_length(n)])
            speed = m.impact_speed_kmh
            column = self._cest_speeds.index(speed) if speed in self._cest_speeds else None
            self._tests.append((n, *pair, column, float(model.cest(m.impact_speed_kmh))))
        self._model, self._form = model, form
        self._second_order: ca.Function | None = None

    @property
    def size(self) -> int:
        """The length of the vectors evaluated (the model's parameters, then the Cest values)."""
        return self._n_model + len(self._cest_speeds)

    def twin(self) -> Residuals:
        """The same compiled functions with buffers of their own, for another thread (CasADi's
        own functions are shared: a call of one checks out its own memory)."""
        twin = copy.copy(self)
        twin._tests = [
            (n, *(f.twin() if isinstance(f, CompiledFunction) else f for f in pair), column, at)
            for n, *pair, column, at in self._tests
        ]
        twin._second_order = None
        return twin

    def _cest_of(self, values: np.ndarray, column: int | None, at_speed: float) -> np.ndarray:
        """Cest's (a, b, c) a test sees: the model's, its offset moved so that Cest at the
        test's speed is the refined value."""
        if column is None:
            return self._cest
        return self._cest + np.array([0.0, 0.0, values[self._n_model + column] - at_speed])

    def residuals(self, values: np.ndarray, eps: float) -> np.ndarray:
        """Residuals r (N,) alone, at a vector of :attr:`size`."""
        values = np.asarray(values, dtype=float)
        model_values = values[: self._n_model]
        return np.concatenate(
            [
                np.asarray(alone(model_values, eps, self._cest_of(values, column, at))).ravel()[:n]
                for n, _, alone, column, at in self._tests
            ]
        )

    def __call__(self, values: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
        """Residuals r (N,) and their Jacobian (N, :attr:`size`) at a vector of :attr:`size`."""
        values = np.asarray(values, dtype=float)
        model_values = values[: self._n_model]
        rs, jacobians = [], []
        for n, both, _, column, at in self._tests:
            r, jac = both(model_values, eps, self._cest_of(values, column, at))
            jac = np.asarray(jac)[:n]
            block = jac[:, : self._n_model]
            if self._cest_speeds:
                block = np.hstack([block, np.zeros((n, len(self._cest_speeds)))])
                if column is not None:
                    block[:, self._n_model + column] = jac[:, self._n_model]
            rs.append(np.asarray(r).ravel()[:n])
            jacobians.append(block)
        return np.concatenate(rs), np.vstack(jacobians)

    def second_order(self, values: np.ndarray, eps: float) -> tuple[float, np.ndarray, np.ndarray]:
        """Etot, its gradient (parameters,) and its exact Hessian (parameters, parameters) at
        every parameter's value; the function is compiled on first use. Not offered with
        refined Cest values."""
        if self._cest_speeds:
            raise ValueError("the exact Hessian does not cover refined Cest values")
        if self._second_order is None:
            speeds = [m.impact_speed_kmh for m in self.measurements]
            lengths = [m.displacement_m.size for m in self.measurements]
            self._second_order = compiled_function(
                objective_hessian_function(self._model, speeds, lengths, self._form)
            )
        data = [m.displacement_m for m in self.measurements]
        total, gradient, hessian = self._second_order(np.asarray(values, dtype=float), eps, *data)
        etot = float(np.asarray(total).ravel()[0])
        return etot, np.asarray(gradient).ravel(), np.asarray(hessian)


def _bound(function: CompiledFunction | ca.Function, arguments: list):
    """``function`` of (values, eps, cest) alone, its other inputs ``arguments``."""
    if isinstance(function, CompiledFunction):
        return function.bound(*arguments)
    return lambda values, eps, cest: function(values, eps, cest, *arguments)
