"""The paper's single-mass model (Eq. 3-7) as CasADi functions, exact and smooth.

m x'' + c(|x|, v0) x' + k(|x|, v0) x = 0 with piecewise-linear setpoint functions
(Fig. 2b) scaled by piecewise-linear functions of the impact speed (Fig. 2c).

The piecewise-linear curves are written as sums of ramps,
``f(u) = f1 + sum_j (f_{j+1} - f_j) ramp(u; u_j, u_{j+1})`` with
``ramp(u; a, b) = clip((u - a) / (b - a), 0, 1)``, which is flat beyond the last node and stays
defined when two nodes coincide (the ramp becomes a step). The smooth form replaces each hinge
``max(z, 0)`` by ``(z + sqrt(z^2 + eps^2)) / 2``, the segment length ``b - a`` by
``sqrt((b - a)^2 + eps^2)`` and ``|x|`` by ``sqrt(x^2 + eps^2)``; it tends to the exact form
as the width ``eps`` [m] shrinks.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Literal

import casadi as ca
import numpy as np

from lpm.model.parameters import (
    BREAKPOINTS,
    DAMPER,
    N_PARAMETERS,
    SPRING,
)
from lpm.model.vehicle import VehicleModel
from lpm.signal.pulse import Pulse, crop_at_return

Form = Literal["exact", "smooth"]
N_COEFFICIENTS = 13  # scaled spring heights (4), damper heights (4), breakpoints (4), Cest
N_SEGMENT_CONSTANTS = 26  # per curve: first height, then (start, end, slope, step) x 3
DEFAULT_SMOOTHING_M = 1e-3


def _ramp_exact(u, a, b):
    inside = ca.fmin(ca.fmax((u - a) / (b - a), 0), 1)
    return ca.if_else(b > a, inside, u >= a)


def _hinge_smooth(z, eps):
    return 0.5 * (z + ca.sqrt(z * z + eps * eps))


def _ramp_smooth(u, a, b, eps):
    length = ca.sqrt((b - a) * (b - a) + eps * eps)
    return (_hinge_smooth(u - a, eps) - _hinge_smooth(u - a - length, eps)) / length


def piecewise_linear(u, nodes, heights, form: Form = "exact", eps=DEFAULT_SMOOTHING_M):
    """Piecewise-linear curve through (nodes[j], heights[j]), flat outside the nodes.

    Parameters
    ----------
    u : casadi expression
        Where to evaluate.
    nodes, heights : sequences of casadi expressions
        Node positions (non-decreasing for a proper curve) and heights, equally many.
    form : {"exact", "smooth"}
        Exact piecewise-linear or the smoothed form with width ``eps``.
    """
    value = heights[0]
    for j in range(len(nodes) - 1):
        if form == "exact":
            ramp = _ramp_exact(u, nodes[j], nodes[j + 1])
        else:
            ramp = _ramp_smooth(u, nodes[j], nodes[j + 1], eps)
        value = value + (heights[j + 1] - heights[j]) * ramp
    return value


def segment_table(nodes, heights):
    """The exact curve's per-crash constants: first height, then per segment its start, end,
    slope and step height.

    ``f(u) = f1 + sum_j slope_j (clip(u, start_j, end_j) - start_j) + step_j [u >= start_j]``
    equals :func:`piecewise_linear` (exact) and needs no division per time step: a segment of
    positive length has a slope and no step, an empty one a step and no slope.
    """
    table = [heights[0]]
    for j in range(len(nodes) - 1):
        a, b, rise = nodes[j], nodes[j + 1], heights[j + 1] - heights[j]
        proper = b > a
        table += [a, b, ca.if_else(proper, rise / (b - a), 0), ca.if_else(proper, 0, rise)]
    return table


def _evaluate_segments(u, table):
    value = table[0]
    for j in range(1, len(table), 4):
        a, b, slope, step = table[j : j + 4]
        value = value + slope * (ca.fmin(ca.fmax(u, a), b) - a) + step * (u >= a)
    return value


def crash_coefficients(theta, impact_speed_kmh, cest_abc, scaling_speeds_kmh):
    """The per-crash constants of Eq. 4-7 at one impact speed.

    Returns a 13-vector: spring heights k(v0) (4) [N/m], damper heights c(v0) (4) [N s/m],
    spring breakpoints p1 Cest, p2 Cest and damper breakpoints p3 Cest, p4 Cest [m], Cest [m].
    The scaling functions use the exact form: the impact speed is data, not a decision.
    """
    speeds = [scaling_speeds_kmh[i] for i in range(3)]
    s_damper = piecewise_linear(impact_speed_kmh, speeds, [theta[i] for i in range(12, 15)])
    s_spring = piecewise_linear(impact_speed_kmh, speeds, [theta[i] for i in range(15, 18)])
    cest = cest_abc[0] * ca.exp(cest_abc[1] * impact_speed_kmh / 3.6) + cest_abc[2]
    return ca.vertcat(
        s_spring * theta[SPRING],
        s_damper * theta[DAMPER],
        cest * theta[BREAKPOINTS],
        cest,
    )


def crash_constants(q, form: Form = "exact"):
    """What the acceleration of a form needs per crash, from the 13 coefficients ``q``.

    The smooth form uses ``q`` itself; the exact form its two segment tables (26 numbers).
    """
    if form == "smooth":
        return q
    cest = q[12]
    spring = segment_table([0, q[8], q[9], cest], [q[i] for i in range(4)])
    damper = segment_table([0, q[10], q[11], cest], [q[i] for i in range(4, 8)])
    return ca.vertcat(*spring, *damper)


def crush_of(x, form: Form = "exact", eps=DEFAULT_SMOOTHING_M):
    """|x|, or its smooth form sqrt(x^2 + eps^2)."""
    return ca.fabs(x) if form == "exact" else ca.sqrt(x * x + eps * eps)


def characteristics(crush, constants, form: Form = "exact", eps=DEFAULT_SMOOTHING_M):
    """Spring k(|x|, v0) [N/m] and damper c(|x|, v0) [N s/m] at a crush, from
    :func:`crash_constants`."""
    if form == "exact":
        spring = _evaluate_segments(crush, [constants[i] for i in range(13)])
        damper = _evaluate_segments(crush, [constants[i] for i in range(13, 26)])
    else:
        q = constants
        nodes_k, nodes_c = [0, q[8], q[9], q[12]], [0, q[10], q[11], q[12]]
        spring = piecewise_linear(crush, nodes_k, [q[i] for i in range(4)], form, eps)
        damper = piecewise_linear(crush, nodes_c, [q[i] for i in range(4, 8)], form, eps)
    return spring, damper


def acceleration(x, v, constants, mass_kg, form: Form = "exact", eps=DEFAULT_SMOOTHING_M):
    """Eq. 3 solved for x'': -(c(|x|) x' + k(|x|) x) / m, from :func:`crash_constants`."""
    spring, damper = characteristics(crush_of(x, form, eps), constants, form, eps)
    return -(damper * v + spring * x) / mass_kg


def n_constants(form: Form) -> int:
    """Length of the per-crash constants of a form."""
    return N_SEGMENT_CONSTANTS if form == "exact" else N_COEFFICIENTS


@lru_cache(maxsize=8)
def acceleration_function(form: Form = "exact") -> ca.Function:
    """SX function ``acc(x, v, constants, mass_kg, eps) -> x''``."""
    x, v, m, eps = (ca.SX.sym(name) for name in ("x", "v", "mass_kg", "eps"))
    constants = ca.SX.sym("constants", n_constants(form))
    return ca.Function(
        f"acc_{form}",
        [x, v, constants, m, eps],
        [acceleration(x, v, constants, m, form, eps)],
        ["x", "v", "constants", "mass_kg", "eps"],
        ["a"],
    )


@lru_cache(maxsize=4)
def constants_function(form: Form = "exact") -> ca.Function:
    """SX function ``const(theta, v0_kmh, cest_abc, speeds_kmh) -> per-crash constants``."""
    theta = ca.SX.sym("theta", N_PARAMETERS)
    v0 = ca.SX.sym("v0_kmh")
    cest = ca.SX.sym("cest", 3)
    speeds = ca.SX.sym("speeds_kmh", 3)
    q = crash_coefficients(theta, v0, cest, speeds)
    return ca.Function(
        f"const_{form}",
        [theta, v0, cest, speeds],
        [crash_constants(q, form)],
        ["theta", "v0_kmh", "cest", "speeds_kmh"],
        ["constants"],
    )


@lru_cache(maxsize=8)
def step_function(form: Form = "exact", integrator: str = "euler") -> ca.Function:
    """SX function ``step(state, constants, mass_kg, dt, eps) -> next state``, state (x, v)."""
    state = ca.SX.sym("state", 2)
    q = ca.SX.sym("constants", n_constants(form))
    m, dt, eps = ca.SX.sym("mass_kg"), ca.SX.sym("dt"), ca.SX.sym("eps")
    acc = acceleration_function(form)

    def rate(s):
        return ca.vertcat(s[1], acc(s[0], s[1], q, m, eps))

    if integrator == "euler":
        nxt = state + dt * rate(state)
    elif integrator == "rk4":
        r1 = rate(state)
        r2 = rate(state + 0.5 * dt * r1)
        r3 = rate(state + 0.5 * dt * r2)
        r4 = rate(state + dt * r3)
        nxt = state + dt / 6 * (r1 + 2 * r2 + 2 * r3 + r4)
    else:
        raise ValueError(f"unknown integrator {integrator!r}")
    return ca.Function(f"step_{form}_{integrator}", [state, q, m, dt, eps], [nxt])


@lru_cache(maxsize=8)
def sensitivity_step_function(form: Form = "smooth", integrator: str = "euler") -> ca.Function:
    """One step of the state and of its forward sensitivity to the per-crash constants.

    ``sens(aug, constants, mass_kg, dt, eps) -> next aug`` with ``aug = (x, v, vec(S))``,
    S = d(x, v)/d(constants) (2 x n, column-major), S_next = (d step/d state) S
    + d step/d constants: exact derivatives of the step, by CasADi's algorithmic
    differentiation of one step only.
    """
    n = n_constants(form)
    aug = ca.SX.sym("aug", 2 + 2 * n)
    q = ca.SX.sym("constants", n)
    m, dt, eps = ca.SX.sym("mass_kg"), ca.SX.sym("dt"), ca.SX.sym("eps")
    state, sens = aug[:2], ca.reshape(aug[2:], 2, n)
    nxt = step_function(form, integrator)(state, q, m, dt, eps)
    sens_next = ca.mtimes(ca.jacobian(nxt, state), sens) + ca.jacobian(nxt, q)
    return ca.Function(
        f"sens_{form}_{integrator}", [aug, q, m, dt, eps], [ca.vertcat(nxt, ca.vec(sens_next))]
    )


@lru_cache(maxsize=32)
def simulator(n_steps: int, form: Form = "exact", integrator: str = "euler") -> ca.Function:
    """CasADi function simulating one crash for ``n_steps`` samples.

    ``sim(theta, v0_kmh, mass_kg, cest, speeds_kmh, dt, eps) -> (x, v, a)``, each a
    1 x n_steps row starting at impact (x = 0, v = v0).
    """
    if n_steps < 2:
        raise ValueError("n_steps must be at least 2")
    theta = ca.MX.sym("theta", N_PARAMETERS)
    v0 = ca.MX.sym("v0_kmh")
    m, dt, eps = ca.MX.sym("mass_kg"), ca.MX.sym("dt"), ca.MX.sym("eps")
    cest, speeds = ca.MX.sym("cest", 3), ca.MX.sym("speeds_kmh", 3)
    q = constants_function(form)(theta, v0, cest, speeds)
    start = ca.vertcat(0, v0 / 3.6)
    run = step_function(form, integrator).mapaccum("run", n_steps - 1)
    states = ca.horzcat(start, run(start, q, m, dt, eps))
    acc = acceleration_function(form).map(n_steps)
    a = acc(states[0, :], states[1, :], q, m, eps)
    return ca.Function(
        f"sim_{form}_{integrator}_{n_steps}",
        [theta, v0, m, cest, speeds, dt, eps],
        [states[0, :], states[1, :], a],
        ["theta", "v0_kmh", "mass_kg", "cest", "speeds_kmh", "dt", "eps"],
        ["x", "v", "a"],
    )


def model_inputs(model: VehicleModel, impact_speed_kmh: float) -> list:
    """The fixed inputs of :func:`simulator` for a model at an impact speed (after theta)."""
    return [
        impact_speed_kmh,
        model.mass_kg,
        model.cest.as_array(),
        np.array(model.scaling_speeds_kmh),
        model.dt_s,
    ]


def simulate(
    model: VehicleModel,
    impact_speed_kmh: float,
    *,
    duration_s: float | None = None,
    form: Form = "exact",
    eps: float = DEFAULT_SMOOTHING_M,
    max_duration_s: float = 2.0,
) -> Pulse:
    """Simulate a rigid-barrier crash.

    Parameters
    ----------
    model : VehicleModel
        The model and its settings (step, integrator).
    impact_speed_kmh : float
        Impact speed [km/h].
    duration_s : float, optional
        Fixed duration [s]. Without it the crash runs until x returns to 0 after the maximum
        crush (at most ``max_duration_s``).
    form : {"exact", "smooth"}
        Model form.
    eps : float
        Smoothing width [m] of the smooth form.

    Returns
    -------
    Pulse
        Time, acceleration, velocity and displacement from impact.
    """
    total = duration_s if duration_s is not None else max_duration_s
    n_steps = int(round(total / model.dt_s)) + 1
    if model.effect is not None:
        from lpm.model.effects import simulate_effect

        x, v, a = simulate_effect(model, impact_speed_kmh, n_steps, form, eps)
    else:
        sim = simulator(n_steps, form, model.integrator)
        x, v, a = (
            np.asarray(out).ravel()
            for out in sim(model.theta, *model_inputs(model, impact_speed_kmh), eps)
        )
    note = ""
    if duration_s is None:
        keep, returned = crop_at_return(x)
        if not returned:
            note = f"x did not return to 0 within {max_duration_s} s"
        x, v, a = x[:keep], v[:keep], a[:keep]
    return Pulse(np.arange(x.size) * model.dt_s, a, v, x, note)


def displacement_error(simulated_m, measured_m):
    """E_n of Eq. 9: the sum of squared displacement errors [m^2] over L samples, / L * 1000.

    Works on numpy arrays (returns a float) and on CasADi expressions.
    """
    diff = simulated_m - measured_m
    if isinstance(diff, ca.MX | ca.SX | ca.DM):
        return ca.sumsqr(diff) / diff.numel() * 1000
    diff = np.asarray(diff, dtype=float)
    return float(np.sum(diff * diff)) / diff.size * 1000
