"""The paper's single-mass model (Eq. 3-7) as CasADi expressions, exact and smooth: the
speed-scaled spring and damper curves. The equations of motion that use them, with or without
effects, are in :mod:`lpm.model.dynamics`.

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

from lpm.model.parameters import (
    BREAKPOINTS,
    DAMPER,
    N_PARAMETERS,
    SPRING,
)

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


def _segment_integrals(u, table):
    """For ``u >= 0``: the integrals from 0 to ``u`` of ``f(w) w`` and of ``f(w)``, ``f`` the
    curve of a segment table (:func:`segment_table`)."""
    first = table[0]
    moment, area = first * u * u / 2, first * u
    for j in range(1, len(table), 4):
        a, b, slope, step = table[j : j + 4]
        inside = ca.fmin(ca.fmax(u, a), b)
        rise, beyond, past = inside - a, ca.fmax(u, b), ca.fmax(u, a)
        length = b - a
        moment = moment + slope * (
            rise * rise * (2 * inside + a) / 6 + length * (beyond * beyond - b * b) / 2
        )
        moment = moment + step * (past * past - a * a) / 2
        area = area + slope * (rise * rise / 2 + length * (beyond - b)) + step * (past - a)
    return moment, area


def averaged_forces(x_start, x_end, constants, tiny_m=1e-12):
    """The spring force k(|x|) x [N] and the damper coefficient c(|x|) [N s/m] averaged over
    the travel from ``x_start`` to ``x_end`` (exact constants): the integrals of the curves
    over the travel divided by its length, continuously differentiable in the travel's ends
    and in the curves' nodes and heights; their point values where the travel is shorter than
    ``tiny_m``."""
    spring_table = [constants[i] for i in range(13)]
    damper_table = [constants[i] for i in range(13, 26)]

    def signed(x):
        crush = ca.fabs(x)
        moment_k, _ = _segment_integrals(crush, spring_table)
        _, area_c = _segment_integrals(crush, damper_table)
        return moment_k, ca.sign(x) * area_c

    travel = x_end - x_start
    moment_end, area_end = signed(x_end)
    moment_start, area_start = signed(x_start)
    spring_point, damper_point = characteristics(ca.fabs(x_start), constants, "exact")
    short = ca.fabs(travel) < tiny_m
    safe = ca.if_else(short, 1.0, travel)
    spring = ca.if_else(short, spring_point * x_start, (moment_end - moment_start) / safe)
    damper = ca.if_else(short, damper_point, (area_end - area_start) / safe)
    return spring, damper


def n_constants(form: Form) -> int:
    """Length of the per-crash constants of a form."""
    return N_SEGMENT_CONSTANTS if form == "exact" else N_COEFFICIENTS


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
