"""Candidate effects the paper's model lacks, each a named extension of the CasADi model.

An effect adds parameters (with bounds and a physical meaning) and, where it needs them, states
to the single-mass model; its step replaces the paper's. The library is a dictionary from name to
:class:`Effect`: adding an effect is writing one step function and registering it.

- ``unloading_hysteresis``: after the maximum crush the structure unloads along a line
  ``factor`` times stiffer than the secant stiffness at the maximum crush, towards a permanent
  crush, and carries no tension, so the car separates from the barrier and flies free.
- ``second_mass``: an engine (a fraction of the mass) on a mount spring and damper inside the
  car, stopped by the barrier once it has travelled a gap (contact without tension); the
  accelerometer and the measured displacement are the body's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from lpm.model.equations import (
    Form,
    characteristics,
    constants_function,
    crush_of,
    model_inputs,
    n_constants,
)
from lpm.model.parameters import N_PARAMETERS

FORCE_SMOOTHING_N_PER_M = 1e6  # smooth no-tension hinge: force width = eps [m] x this
# The running maximum crush is smoothed far less than the curves: a smooth max adds up to half
# its width at every step near the peak, which at the curves' width (up to centimetres) would
# shift the whole unloading path. Its argument is far from 0 except for a few steps.
MEMORY_SMOOTHING_FRACTION = 1e-2


@dataclass(frozen=True)
class EffectParameter:
    """One parameter of an effect."""

    name: str
    unit: str
    lower: float
    upper: float
    start: float
    meaning: str


def _relu(z, form: Form, width):
    return ca.fmax(z, 0) if form == "exact" else 0.5 * (z + ca.sqrt(z * z + width * width))


def _smooth_max(a, b, form: Form, eps):
    return ca.fmax(a, b) if form == "exact" else 0.5 * (a + b + ca.sqrt((a - b) ** 2 + eps * eps))


def _unloading_step(state, q, m, dt, eps, extra, form: Form):
    """State (x, v, x_max); extra = (factor,)."""
    x, v, x_max = state[0], state[1], state[2]
    factor = extra[0]
    spring_at_max, _ = characteristics(crush_of(x_max, form, eps), q, form, eps)
    _, damper = characteristics(crush_of(x, form, eps), q, form, eps)
    # On the loading path x = x_max and this is k(x) x; below the maximum, the steep line.
    spring_force = spring_at_max * (x_max + factor * (x - x_max))
    force = _relu(spring_force + damper * v, form, eps * FORCE_SMOOTHING_N_PER_M)
    a = -force / m
    x_next = x + dt * v
    memory = _smooth_max(x_max, x_next, form, eps * MEMORY_SMOOTHING_FRACTION)
    return ca.vertcat(x_next, v + dt * a, memory), a


def _plain_step(state, q, m, dt, eps, extra, form: Form):
    """The paper's model itself, as an effect without parameters (the control refit)."""
    x, v = state[0], state[1]
    spring, damper = characteristics(crush_of(x, form, eps), q, form, eps)
    a = -(damper * v + spring * x) / m
    return ca.vertcat(x + dt * v, v + dt * a), a


def _second_mass_step(state, q, m, dt, eps, extra, form: Form):
    """State (x1, v1, x2, v2); extra = (fraction, mount k, mount c, gap, contact k)."""
    x1, v1, x2, v2 = state[0], state[1], state[2], state[3]
    fraction, k_mount, c_mount, gap, k_contact = (extra[i] for i in range(5))
    spring, damper = characteristics(crush_of(x1, form, eps), q, form, eps)
    structure = damper * v1 + spring * x1
    mount = k_mount * (x2 - x1) + c_mount * (v2 - v1)
    contact = k_contact * _relu(x2 - gap, form, eps)
    a1 = (-structure + mount) / (m * (1 - fraction))
    a2 = (-mount - contact) / (m * fraction)
    # The body steps as the paper's model does (forward Euler); the engine semi-implicitly
    # (velocity first, then position with the new velocity). Its mount and contact ring at
    # 30-150 rad/s, where forward Euler at a millisecond step gains energy every cycle: on a
    # virtual test with a known engine, the true parameters gave Etot 0.38 with forward Euler
    # for the engine and 0.040 with this step.
    v2_next = v2 + dt * a2
    return ca.vertcat(x1 + dt * v1, v1 + dt * a1, x2 + dt * v2_next, v2_next), a1


@dataclass(frozen=True)
class Effect:
    """A named extension of the model."""

    name: str
    description: str
    parameters: tuple[EffectParameter, ...]
    n_states: int
    initial_state: Callable[[float], list[float]]
    step: Callable

    @property
    def parameter_names(self) -> list[str]:
        """Names of the effect's parameters."""
        return [p.name for p in self.parameters]

    def start_values(self) -> np.ndarray:
        """Default start values of the effect's parameters."""
        return np.array([p.start for p in self.parameters])


# The paper's model refitted with the same effort as the candidates: what they must beat.
CONTROL = Effect(
    "control",
    "the paper's model, refitted like a candidate",
    (),
    2,
    lambda v0: [0.0, v0],
    _plain_step,
)

EFFECTS: dict[str, Effect] = {
    "unloading_hysteresis": Effect(
        "unloading_hysteresis",
        "unloading along a steeper line to a permanent crush, no tension (separation)",
        (
            EffectParameter(
                "unloading_factor",
                "-",
                1.0,
                60.0,
                5.0,
                "unloading stiffness over the secant stiffness at maximum crush; the "
                "permanent crush is (1 - 1/factor) of the maximum",
            ),
        ),
        3,
        lambda v0: [0.0, v0, 0.0],
        _unloading_step,
    ),
    "second_mass": Effect(
        "second_mass",
        "an engine mass on a mount, stopped by the barrier after a gap",
        (
            EffectParameter("engine_fraction", "-", 0.03, 0.45, 0.15, "engine mass / test mass"),
            EffectParameter("mount_stiffness_npm", "N/m", 1e4, 5e6, 2e5, "mount spring"),
            EffectParameter("mount_damping_nspm", "N s/m", 0.0, 5e4, 2e3, "mount damper"),
            EffectParameter("gap_m", "m", 0.01, 0.8, 0.15, "engine travel before the barrier"),
            EffectParameter(
                "contact_stiffness_npm", "N/m", 1e5, 3e7, 3e6, "engine-barrier contact stiffness"
            ),
        ),
        4,
        lambda v0: [0.0, v0, 0.0, v0],
        _second_mass_step,
    ),
}


def effect_named(name: str) -> Effect:
    """An effect of the library, or the control (the paper's model refitted like one)."""
    return CONTROL if name == CONTROL.name else EFFECTS[name]


@lru_cache(maxsize=16)
def effect_step_function(name: str, form: Form = "exact") -> ca.Function:
    """SX function ``step(state, constants, mass_kg, dt, eps, extra) -> (next state, x'')``,
    the acceleration being the body's at the step's start."""
    effect = effect_named(name)
    state = ca.SX.sym("state", effect.n_states)
    q = ca.SX.sym("constants", n_constants(form))
    extra = ca.SX.sym("extra", len(effect.parameters))
    m, dt, eps = ca.SX.sym("mass_kg"), ca.SX.sym("dt"), ca.SX.sym("eps")
    nxt, acc = effect.step(state, q, m, dt, eps, extra, form)
    return ca.Function(f"step_{name}_{form}", [state, q, m, dt, eps, extra], [nxt, acc])


@lru_cache(maxsize=16)
def effect_sensitivity_step(name: str, form: Form = "smooth") -> ca.Function:
    """One step of an effect's states and of their forward sensitivity.

    ``sens(aug, constants, mass_kg, dt, eps, extra) -> next aug`` with ``aug = (s, vec(S))``,
    s the effect's states and S = ds/d(constants, extra) (column-major): exact derivatives of
    one step by CasADi's algorithmic differentiation, as
    :func:`lpm.model.equations.sensitivity_step_function` does for the paper's model.
    """
    effect = effect_named(name)
    n_s, n_p = effect.n_states, n_constants(form) + len(effect.parameters)
    aug = ca.SX.sym("aug", n_s + n_s * n_p)
    q = ca.SX.sym("constants", n_constants(form))
    extra = ca.SX.sym("extra", len(effect.parameters))
    m, dt, eps = ca.SX.sym("mass_kg"), ca.SX.sym("dt"), ca.SX.sym("eps")
    state, sens = aug[:n_s], ca.reshape(aug[n_s:], n_s, n_p)
    nxt = effect_step_function(name, form)(state, q, m, dt, eps, extra)[0]
    wrt = ca.vertcat(q, extra)
    sens_next = ca.mtimes(ca.jacobian(nxt, state), sens) + ca.jacobian(nxt, wrt)
    return ca.Function(
        f"sens_{name}_{form}",
        [aug, q, m, dt, eps, extra],
        [ca.vertcat(nxt, ca.vec(sens_next))],
    )


@lru_cache(maxsize=64)
def effect_simulator(name: str, n_steps: int, form: Form = "exact") -> ca.Function:
    """``sim(theta, extra, v0_kmh, mass, cest, speeds, dt, eps) -> (x, v, a)`` (rows)."""
    effect = effect_named(name)
    augmented = ca.SX.sym("state", effect.n_states + 1)  # the states, then the acceleration
    q = ca.SX.sym("constants", n_constants(form))
    extra = ca.SX.sym("extra", len(effect.parameters))
    m, dt, eps = ca.SX.sym("mass_kg"), ca.SX.sym("dt"), ca.SX.sym("eps")
    nxt, acc = effect_step_function(name, form)(augmented[: effect.n_states], q, m, dt, eps, extra)
    step = ca.Function("step", [augmented, q, m, dt, eps, extra], [ca.vertcat(nxt, acc)])
    theta = ca.MX.sym("theta", N_PARAMETERS)
    extra_mx = ca.MX.sym("extra", len(effect.parameters))
    v0 = ca.MX.sym("v0_kmh")
    m_mx, dt_mx, eps_mx = ca.MX.sym("m"), ca.MX.sym("dt"), ca.MX.sym("eps")
    cest, speeds = ca.MX.sym("cest", 3), ca.MX.sym("speeds", 3)
    q_mx = constants_function(form)(theta, v0, cest, speeds)
    start = ca.vertcat(
        *[
            ca.MX(value) if isinstance(value, float) else value
            for value in effect.initial_state(v0 / 3.6)
        ],
        0,
    )
    run = step.mapaccum("run", n_steps)
    states = run(start, q_mx, m_mx, dt_mx, eps_mx, extra_mx)
    # Column i holds the state after step i and the acceleration at step i's start.
    x = ca.horzcat(start[0], states[0, :-1])
    v = ca.horzcat(start[1], states[1, :-1])
    a = states[-1, :]
    return ca.Function(
        f"sim_{name}_{form}_{n_steps}",
        [theta, extra_mx, v0, m_mx, cest, speeds, dt_mx, eps_mx],
        [x, v, a],
    )


def simulate_effect(
    model, impact_speed_kmh: float, n_steps: int, form: Form = "exact", eps: float = 1e-3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Displacement, velocity and acceleration of a model with an effect (n_steps samples)."""
    sim = effect_simulator(model.effect, n_steps, form)
    v0, mass, cest, speeds, dt = model_inputs(model, impact_speed_kmh)
    extra = np.array([model.effect_parameters[p] for p in EFFECTS[model.effect].parameter_names])
    x, v, a = sim(model.theta, extra, v0, mass, cest, speeds, dt, eps)
    return (np.asarray(x).ravel(), np.asarray(v).ravel(), np.asarray(a).ravel())
