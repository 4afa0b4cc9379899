"""The equations of motion of a model with its effects, and the schemes that step them.

The state is ``(x, v, s_1, ..., s_n)``: the body's displacement and velocity, then every
effect's states in the model's order. One step function, one forward-sensitivity step and one
simulator serve every model, the paper's (no effects) included, for both schemes:

- ``euler``: the paper's forward Euler, ``x+ = x + dt v``, ``v+ = v + dt a``; an effect's
  (position, velocity) pairs declared semi-implicit take the new velocity.
- ``rk4``: classical Runge-Kutta on the integrated states.
- ``averaged``: forward Euler with the paper's spring force k(|x|) x and damper coefficient
  c(|x|) averaged over the step's travel from x to x + dt v (their integrals over it divided
  by its length, in closed form). Euler samples the piecewise-linear curves at one point per
  step, so a simulated sample jumps in slope whenever a breakpoint crosses it and the
  identification objective has a kink there; the averages are continuously differentiable in
  the breakpoints, heights and states, so the objective is too, and the force's work over a
  step is exactly the change of the spring's energy. An effect sees that averaged force as the
  structure's force (:meth:`lpm.model.effects.Effect.structure_force`), adds its own terms at
  the step's start, and its states are stepped as forward Euler steps them.

Memory states (a running maximum) are held during a step and set after it.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from lpm.model.effects import Effect, MotionPoint
from lpm.model.equations import (
    Form,
    averaged_forces,
    characteristics,
    constants_function,
    crash_constants,
    crush_of,
    n_constants,
)
from lpm.model.parameters import N_PARAMETERS

MAX_STEPS = 1_000_000  # a simulation longer than this is refused (memory and time)

Effects = tuple[Effect, ...]
INTEGRATORS = ("euler", "rk4", "averaged")


def check_integrator(effects: Effects, integrator: str) -> None:
    """Refuse a scheme the model or one of its effects does not offer.

    Raises
    ------
    ValueError
        With one line naming the scheme and what refuses it.
    """
    if integrator not in INTEGRATORS:
        raise ValueError(f"unknown integrator {integrator!r} ({', '.join(INTEGRATORS)})")
    for effect in effects:
        if integrator not in effect.integrators:
            raise ValueError(
                f"the effect {effect.name} offers the integrator(s) "
                f"{', '.join(effect.integrators)}, not {integrator}"
            )


def n_states(effects: Effects) -> int:
    """Length of the state vector."""
    return 2 + sum(len(e.states) for e in effects)


def n_effect_parameters(effects: Effects) -> int:
    """Number of the effects' parameters together."""
    return sum(len(e.parameters) for e in effects)


def initial_state(effects: Effects, impact_speed_mps) -> list:
    """The state at impact: x = 0, v = v0, then every effect's."""
    state = [0.0, impact_speed_mps]
    for effect in effects:
        start = effect.initial_state(impact_speed_mps)
        state += [start[name] for name in effect.states]
    return state


def _points(effects: Effects, state, q, mass_kg, eps, p, form: Form) -> list[MotionPoint]:
    """One MotionPoint per effect at a state."""
    x, v = state[0], state[1]

    def curves(u):
        return characteristics(u, q, form, eps)

    points, i_state, i_par = [], 2, 0
    for effect in effects:
        own = {name: state[i_state + k] for k, name in enumerate(effect.states)}
        values = {name: p[i_par + k] for k, name in enumerate(effect.parameter_names)}
        i_state += len(effect.states)
        i_par += len(effect.parameters)
        points.append(MotionPoint(x, v, own, values, mass_kg, form, eps, curves))
    return points


def rates(effects: Effects, state, q, mass_kg, eps, p, form: Form, structure_force_n=None):
    """Time derivative of the state (0 for memory states) and the body's acceleration.

    ``structure_force_n`` is the paper's structure force c v + k x before the effects act on
    it (default: the curves at the state's crush)."""
    x, v = state[0], state[1]
    if structure_force_n is None:
        spring, damper = characteristics(crush_of(x, form, eps), q, form, eps)
        structure_force_n = damper * v + spring * x
    force = structure_force_n
    points = _points(effects, state, q, mass_kg, eps, p, form)
    for effect, point in zip(effects, points, strict=True):
        force = effect.structure_force(point, force)
    extra_force, share, effect_rates = 0.0, 0.0, []
    for effect, point in zip(effects, points, strict=True):
        motion = effect.motion(point)
        extra_force = extra_force + motion.body_force_n
        share = share + motion.mass_share
        effect_rates += [
            0.0 if name in effect.memory_states else motion.rates[name] for name in effect.states
        ]
    acceleration = (-force + extra_force) / (mass_kg * (1 - share))
    return ca.vertcat(v, acceleration, *effect_rates), acceleration


def _with_memory(effects: Effects, state, q, mass_kg, eps, p, form: Form):
    """The state with every memory state set from the point it describes."""
    entries = [state[i] for i in range(state.numel())]
    points = _points(effects, state, q, mass_kg, eps, p, form)
    start = 2
    for effect, point in zip(effects, points, strict=True):
        updated = effect.update_memory(point)
        for k, name in enumerate(effect.states):
            if name in effect.memory_states:
                entries[start + k] = updated[name]
        start += len(effect.states)
    return ca.vertcat(*entries)


def _semi_implicit_pairs(effects: Effects) -> list[tuple[int, int]]:
    pairs, start = [], 2
    for effect in effects:
        index = {name: start + k for k, name in enumerate(effect.states)}
        pairs += [(index[pos], index[vel]) for pos, vel in effect.semi_implicit]
        start += len(effect.states)
    return pairs


@lru_cache(maxsize=64)
def step_function(effects: Effects = (), form: Form = "exact", integrator: str = "euler"):
    """SX function ``step(state, constants, mass_kg, dt, eps, p) -> (next state, a)``, ``p``
    the effects' parameters and ``a`` the body's acceleration at the step's start."""
    check_integrator(effects, integrator)
    state = ca.SX.sym("state", n_states(effects))
    q = ca.SX.sym("constants", n_constants(form))
    p = ca.SX.sym("p", n_effect_parameters(effects))
    m, dt, eps = ca.SX.sym("mass_kg"), ca.SX.sym("dt"), ca.SX.sym("eps")

    def f(s):
        return rates(effects, s, q, m, eps, p, form)

    if integrator == "averaged":
        x, v = state[0], state[1]
        # Averaging makes the curves continuously differentiable: no smoothing, either form.
        table = q if form == "exact" else crash_constants(q, "exact")
        spring, damper = averaged_forces(x, x + dt * v, table)
        r1, acceleration = rates(effects, state, q, m, eps, p, form, spring + damper * v)
    else:
        r1, acceleration = f(state)
    if integrator in ("euler", "averaged"):
        nxt = state + dt * r1
        entries = [nxt[i] for i in range(nxt.numel())]
        for position, velocity in _semi_implicit_pairs(effects):
            entries[position] = state[position] + dt * nxt[velocity]
        nxt = ca.vertcat(*entries)
    else:
        r2 = f(state + 0.5 * dt * r1)[0]
        r3 = f(state + 0.5 * dt * r2)[0]
        r4 = f(state + dt * r3)[0]
        nxt = state + dt / 6 * (r1 + 2 * r2 + 2 * r3 + r4)
    if any(e.memory_states for e in effects):
        nxt = _with_memory(effects, nxt, q, m, eps, p, form)
    label = "_".join([form, integrator, *(e.name for e in effects)])
    return ca.Function(f"step_{label}", [state, q, m, dt, eps, p], [nxt, acceleration])


@lru_cache(maxsize=64)
def sensitivity_step_function(
    effects: Effects = (), form: Form = "smooth", integrator: str = "euler"
):
    """One step of the state and of its forward sensitivity to (constants, p).

    ``sens(aug, constants, mass_kg, dt, eps, p) -> next aug`` with ``aug = (s, vec(S))``,
    ``S = ds/d(constants, p)`` (column-major), ``S+ = (d step/d s) S + d step/d(constants, p)``:
    exact derivatives of one step by CasADi's algorithmic differentiation.
    """
    n_s = n_states(effects)
    n_w = n_constants(form) + n_effect_parameters(effects)
    aug = ca.SX.sym("aug", n_s + n_s * n_w)
    q = ca.SX.sym("constants", n_constants(form))
    p = ca.SX.sym("p", n_effect_parameters(effects))
    m, dt, eps = ca.SX.sym("mass_kg"), ca.SX.sym("dt"), ca.SX.sym("eps")
    state, sens = aug[:n_s], ca.reshape(aug[n_s:], n_s, n_w)
    nxt = step_function(effects, form, integrator)(state, q, m, dt, eps, p)[0]
    sens_next = ca.mtimes(ca.jacobian(nxt, state), sens) + ca.jacobian(nxt, ca.vertcat(q, p))
    label = "_".join([form, integrator, *(e.name for e in effects)])
    return ca.Function(
        f"sens_{label}", [aug, q, m, dt, eps, p], [ca.vertcat(nxt, ca.vec(sens_next))]
    )


@lru_cache(maxsize=64)
def simulator(
    n_steps: int, effects: Effects = (), form: Form = "exact", integrator: str = "euler"
) -> ca.Function:
    """CasADi function simulating one crash for ``n_steps`` samples.

    ``sim(theta, p, v0_kmh, mass_kg, cest, speeds_kmh, dt, eps) -> (x, v, a)``, each a
    1 x n_steps row starting at impact (x = 0, v = v0); ``p`` the effects' parameters.
    """
    if n_steps < 2:
        raise ValueError("n_steps must be at least 2")
    step = step_function(effects, form, integrator)
    augmented = ca.SX.sym("state", n_states(effects) + 1)  # the states, then the acceleration
    q = ca.SX.sym("constants", n_constants(form))
    p = ca.SX.sym("p", n_effect_parameters(effects))
    m, dt, eps = ca.SX.sym("mass_kg"), ca.SX.sym("dt"), ca.SX.sym("eps")
    nxt, acc = step(augmented[:-1], q, m, dt, eps, p)
    with_acc = ca.Function("step_a", [augmented, q, m, dt, eps, p], [ca.vertcat(nxt, acc)])
    theta = ca.MX.sym("theta", N_PARAMETERS)
    p_mx = ca.MX.sym("p", n_effect_parameters(effects))
    v0 = ca.MX.sym("v0_kmh")
    m_mx, dt_mx, eps_mx = ca.MX.sym("mass_kg"), ca.MX.sym("dt"), ca.MX.sym("eps")
    cest, speeds = ca.MX.sym("cest", 3), ca.MX.sym("speeds_kmh", 3)
    q_mx = constants_function(form)(theta, v0, cest, speeds)
    start = ca.vertcat(*initial_state(effects, v0 / 3.6), 0)
    states = with_acc.mapaccum("run", n_steps)(start, q_mx, m_mx, dt_mx, eps_mx, p_mx)
    # Column i holds the state after step i and the acceleration at step i's start.
    x = ca.horzcat(start[0], states[0, :-1])
    v = ca.horzcat(start[1], states[1, :-1])
    a = states[-1, :]
    label = "_".join([form, integrator, *(e.name for e in effects), str(n_steps)])
    return ca.Function(
        f"sim_{label}",
        [theta, p_mx, v0, m_mx, cest, speeds, dt_mx, eps_mx],
        [x, v, a],
        ["theta", "p", "v0_kmh", "mass_kg", "cest", "speeds_kmh", "dt", "eps"],
        ["x", "v", "a"],
    )


def fastest_rate(spring_npm: float, damper_nspm: float, mass_kg: float) -> float:
    """Largest |s| of m s^2 + c s + k = 0 [1/s]: the fastest time scale of the linearised
    model at a spring and damper value."""
    a, b = damper_nspm / mass_kg, spring_npm / mass_kg
    discriminant = a * a - 4 * b
    return float((a + discriminant**0.5) / 2 if discriminant >= 0 else b**0.5)


def averaged_rate(spring_npm: float, damper_nspm: float, mass_kg: float) -> float:
    """The rate [1/s] whose product with the step must stay below 2 for the averaged scheme
    on the linearised model: the larger of c / m and sqrt(k / m).

    On m x'' + c x' + k x = 0 the averaged step is x+ = x + dt v,
    v+ = v - dt (k (x + dt v / 2) + c v) / m; its amplification matrix has the eigenvalue -1
    exactly where dt c / m = 2, whatever k (forward Euler: where dt |s| = 2 for the faster
    real root s), and dt sqrt(k / m) < 2 keeps its oscillatory eigenvalues from turning real
    below -1. Neither bound stops a lightly damped oscillation from growing a little every
    step (the determinant is 1 - dt c / m + dt^2 k / (2 m); forward Euler's
    1 - dt c / m + dt^2 k / m), at any step: what that does to a crash is measured by
    simulating at half the step (``lpm simulate``'s check), not by this limit.
    """
    return max(damper_nspm / mass_kg, (spring_npm / mass_kg) ** 0.5)


# The order of each scheme's global error in the step (forward Euler and the averaged Euler: 1).
SCHEME_ORDER = {"euler": 1, "averaged": 1, "rk4": 4}

# Where the stability region of each scheme ends on the negative real axis (rate x dt).
STABILITY_BOUNDARY = {"euler": 2.0, "rk4": 2.785, "averaged": 2.0}


def step_limit_s(
    theta,
    impact_speed_kmh: float,
    cest_abc,
    scaling_speeds_kmh,
    mass_kg: float,
    integrator: str = "euler",
) -> float:
    """The stability limit of the step at the model's stiffest point for one impact speed [s]:
    the scheme's boundary (2 for forward Euler, 2.785 for RK4, 2 for the averaged scheme) over
    the rate of :func:`fastest_rate` (:func:`averaged_rate` for the averaged scheme) with the
    largest speed-scaled damper height and the spring force's largest tangent stiffness
    (:func:`largest_stiffness`; the effects' own springs are not counted)."""
    q = np.asarray(
        constants_function("smooth")(theta, impact_speed_kmh, cest_abc, scaling_speeds_kmh)
    ).ravel()
    stiffness, damper = largest_stiffness(q), float(q[4:8].max())
    if integrator == "averaged":
        rate = averaged_rate(stiffness, damper, mass_kg)
    else:
        # The fastest root is not monotonic in k (from c / m at k = 0 down to c / 2m at
        # critical damping, then sqrt(k / m)): the crash passes every stiffness from 0 to
        # the largest, so the larger of the two ends.
        rate = max(damper / mass_kg, fastest_rate(stiffness, damper, mass_kg))
    return float("inf") if rate == 0 else STABILITY_BOUNDARY[integrator] / rate


def largest_stiffness(constants: np.ndarray) -> float:
    """The largest tangent stiffness [N/m] of the spring force k(x) x: k(x) + x k'(x),
    largest at a segment's end b (k_b + b (k_b - k_a) / (b - a)): the node heights alone
    understate it between two close nodes."""
    springs = constants[0:4]
    nodes = (0.0, constants[8], constants[9], constants[12])
    tangent = float(springs.max())
    for i in range(1, 4):
        length = nodes[i] - nodes[i - 1]
        if length > 0:
            tangent = max(tangent, springs[i] + nodes[i] * (springs[i] - springs[i - 1]) / length)
    return float(tangent)
