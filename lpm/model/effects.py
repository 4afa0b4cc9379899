"""Effects the paper's model lacks, each an object that extends the equations of motion.

An :class:`Effect` declares its parameters (name, unit, bounds, default, the value at which it
vanishes), its extra states, and its CasADi contribution to the equations of motion; a
:class:`lpm.model.vehicle.VehicleModel` holds a list of them, and every consumer (simulation,
compiled residuals and sensitivities, the local and global stages, the sensitivity analysis,
the reports) goes through the model, never through an effect's name. Adding an effect is
writing one subclass and, for the library that ``lpm discover`` tries, registering it in
:data:`EFFECTS`.

The equations are assembled by :mod:`lpm.model.dynamics`: the structure's force
``F = c(|x|) x' + k(|x|) x`` is passed through every effect's :meth:`Effect.structure_force` in
turn, every effect adds a force on the body and may take a share of the mass
(:meth:`Effect.motion`), and the body moves as ``x'' = (-F + sum f) / (m (1 - sum share))``.
An effect's own states either follow the rates it returns (integrated by the model's scheme)
or are *memory*, set after every step by :meth:`Effect.update_memory` (a running maximum).

Library:

- ``unloading_hysteresis``: after the maximum crush the structure unloads along a line
  ``factor`` times stiffer than the secant stiffness at the maximum crush, towards a permanent
  crush, and carries no tension, so the car separates from the barrier and flies free.
- ``second_mass``: an engine (a fraction of the mass) on a mount spring and damper inside the
  car, stopped by the barrier once it has travelled a gap (contact without tension); the
  accelerometer and the measured displacement are the body's.
- ``rate_sensitive_crush``: the crush force grows with the crush rate (Cowper-Symonds).
- ``maxwell_element``: a spring and damper in series beside the structure (viscoelastic).

Every library effect is *nested*: a parameter value inside its bounds (its ``neutral``) gives
exactly the model it extends, so a refit started there can only improve on its base.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from lpm.model.equations import Form

FORCE_SMOOTHING_N_PER_M = 1e6  # smooth no-tension hinge: force width = eps [m] x this
# The running maximum crush is smoothed far less than the curves: a smooth max adds up to half
# its width at every step near the peak, which at the curves' width (up to centimetres) would
# shift the whole unloading path. Its argument is far from 0 except for a few steps.
MEMORY_SMOOTHING_FRACTION = 1e-2


@dataclass(frozen=True)
class EffectParameter:
    """One parameter of an effect.

    Attributes
    ----------
    name : str
        Unique among the parameters of a model.
    unit : str
        Its unit.
    lower, upper : float
        Physical bounds of an identification.
    default : float
        A start value for refits.
    neutral : float or None
        The value inside the bounds at which the effect vanishes and leaves exactly the model
        it extends (every refit starts there); None for a parameter that then does not act.
    meaning : str
        What it is, in words.
    start_range : (float, float), optional
        Where refits spread their starts (default the bounds): a bound set wide for the limit
        it contains (a gap beyond any crush) would put most starts where the effect does
        nothing.
    """

    name: str
    unit: str
    lower: float
    upper: float
    default: float
    neutral: float | None
    meaning: str
    start_range: tuple[float, float] | None = None


@dataclass
class MotionPoint:
    """What an effect sees of the model at one instant (CasADi expressions).

    Attributes
    ----------
    x, v : casadi.SX
        Body displacement [m] (positive into the barrier) and velocity [m/s].
    states : dict
        The effect's own states by name.
    parameters : dict
        The effect's parameters by name.
    mass_kg : casadi.SX
        Test mass [kg].
    form : {"exact", "smooth"}
        Model form.
    eps : casadi.SX
        Smoothing width [m] of the smooth form.
    characteristics : callable
        ``characteristics(u) -> (k, c)``: the paper's spring [N/m] and damper [N s/m] at the
        crush ``u`` [m], at this crash's speed.
    """

    x: Any
    v: Any
    states: dict[str, Any]
    parameters: dict[str, Any]
    mass_kg: Any
    form: Form
    eps: Any
    characteristics: Callable[[Any], tuple[Any, Any]]

    def relu(self, z, width=None):
        """max(z, 0), or its smooth form with ``width`` (default the smoothing width)."""
        if self.form == "exact":
            return ca.fmax(z, 0)
        w = self.eps if width is None else width
        return 0.5 * (z + ca.sqrt(z * z + w * w))

    def maximum(self, a, b, width=None):
        """max(a, b), or its smooth form with ``width`` (default the smoothing width)."""
        if self.form == "exact":
            return ca.fmax(a, b)
        w = self.eps if width is None else width
        return 0.5 * (a + b + ca.sqrt((a - b) ** 2 + w * w))

    def crush(self, z):
        """|z|, or its smooth form."""
        return ca.fabs(z) if self.form == "exact" else ca.sqrt(z * z + self.eps * self.eps)


@dataclass
class Motion:
    """An effect's contribution to the equations of motion.

    Attributes
    ----------
    body_force_n : casadi.SX or float
        Force on the body, positive into the barrier [N].
    mass_share : casadi.SX or float
        Share of the test mass that is not the body's (it moves with the effect's states).
    rates : dict
        Time derivatives of the effect's integrated (non-memory) states, by name.
    """

    body_force_n: Any = 0.0
    mass_share: Any = 0.0
    rates: dict[str, Any] = field(default_factory=dict)


class Effect:
    """Base class of the effects: subclasses set the class attributes and override the hooks.

    Class attributes
    ----------------
    name : str
        Identifier (a Python identifier), the key of ``model.json``'s ``effects``.
    description : str
        One line for reports.
    parameters : tuple of EffectParameter
        Its parameters.
    states : tuple of str
        Its extra states.
    memory_states : tuple of str
        Those of ``states`` set after every step by :meth:`update_memory` instead of integrated.
    semi_implicit : tuple of (str, str)
        (position, velocity) pairs of ``states`` that forward Euler steps semi-implicitly (the
        position with the new velocity): an internal oscillator stiffer than the step would
        gain energy every cycle with forward Euler.
    integrators : tuple of str
        The schemes it supports (every scheme by default).
    hint_terms : tuple of str
        Terms of the discovery's residual regression (:func:`lpm.analysis.hint.hint_library`)
        its missing force would load, for ranking the candidates (default none).
    basin_parameter : str or None
        The parameter whose value decides which basin a refit ends in (an engine's gap: a
        start past the contact stays out of contact): refits spread their starts over its
        start range in equal strata, one start each (:func:`lpm.fit.effect_fit.fit_effect`;
        default none: the starts are the lowest in Etot wherever they lie).

    Effects hold no data (their values live in the model), so all instances of a class are
    equal.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    parameters: ClassVar[tuple[EffectParameter, ...]] = ()
    states: ClassVar[tuple[str, ...]] = ()
    memory_states: ClassVar[tuple[str, ...]] = ()
    semi_implicit: ClassVar[tuple[tuple[str, str], ...]] = ()
    integrators: ClassVar[tuple[str, ...]] = ("euler", "rk4", "averaged")
    hint_terms: ClassVar[tuple[str, ...]] = ()
    basin_parameter: ClassVar[str | None] = None

    def __eq__(self, other: object) -> bool:
        return type(self) is type(other)

    def __hash__(self) -> int:
        return hash(type(self))

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"

    @property
    def parameter_names(self) -> list[str]:
        """Names of the effect's parameters."""
        return [p.name for p in self.parameters]

    def defaults(self) -> dict[str, float]:
        """Start values of the effect's parameters."""
        return {p.name: p.default for p in self.parameters}

    def start_ranges(self, largest_crush_m: float) -> dict[str, tuple[float, float]]:
        """Where refits spread the starts of each parameter, given the largest measured crush
        of the tests [m] (default: each parameter's ``start_range``, else its bounds)."""
        return {p.name: p.start_range or (p.lower, p.upper) for p in self.parameters}

    def inactive(
        self, parameters: dict[str, float], dt_s: float, crashes: Sequence[tuple[Any, Any]]
    ) -> str | None:
        """Why the effect, at these parameter values, does not act as it describes in these
        crashes of the model (the body's displacement and velocity, numpy arrays every
        ``dt_s``), or None when it does (the default: a mechanism that always acts)."""
        return None

    def neutral(self) -> dict[str, float]:
        """The parameters at the limit that is the model it extends: the neutral value where a
        parameter has one, the default otherwise (it then does not act)."""
        return {p.name: p.default if p.neutral is None else p.neutral for p in self.parameters}

    @property
    def nested(self) -> bool:
        """Whether some parameter has a neutral value (the model it extends is inside the
        bounds)."""
        return any(p.neutral is not None for p in self.parameters)

    def upgrade(self, values: dict[str, float]) -> dict[str, float]:
        """Parameter values of an older model.json brought to the current parameters (default
        unchanged)."""
        return values

    def initial_state(self, impact_speed_mps: float) -> dict[str, float]:
        """The effect's states at impact (default all 0)."""
        return dict.fromkeys(self.states, 0.0)

    def structure_force(self, point: MotionPoint, force_n):
        """The structure's force on the body, resisting (positive against x) [N], given the
        force so far (default: unchanged)."""
        return force_n

    def motion(self, point: MotionPoint) -> Motion:
        """Forces on the body, mass share and state rates (default: none)."""
        return Motion()

    def update_memory(self, point: MotionPoint) -> dict[str, Any]:
        """New values of the memory states at the point after a step."""
        return {}


class UnloadingHysteresis(Effect):
    """Unloading along a steeper line to a permanent crush, no tension (separation).

    Rebound in rigid-barrier tests is far smaller than an elastic spring returns: the structure
    is crushed plastically and unloads along a steep line (Huang, *Vehicle Crash Mechanics*,
    2002, ch. 2; the loading/unloading spring of Kamal's lumped-mass model). Below the maximum
    crush ``x_max`` the unloading force is ``k(x_max) (x_max + factor (x - x_max))``: the
    loading curve's secant stiffness at ``x_max`` times ``factor``, towards the permanent crush
    ``(1 - 1/factor) x_max``, and the barrier never pulls. The structure's force is the blend
    ``(1 - share) F + share F_unloading`` of the paper's force ``F`` and that one: ``share = 0``
    is the paper's model exactly (the model it extends, inside the bounds), ``share = 1`` the
    plastic unloading alone.
    """

    name = "unloading_hysteresis"
    description = "unloading along a steeper line to a permanent crush, no tension (separation)"
    parameters = (
        EffectParameter(
            "unloading_share",
            "-",
            0.0,
            1.0,
            0.0,
            0.0,
            "share of the structure's force that follows the plastic unloading (0: the paper's "
            "elastic force)",
        ),
        EffectParameter(
            "unloading_factor",
            "-",
            1.0,
            60.0,
            3.0,
            None,
            "unloading stiffness over the secant stiffness at maximum crush; the permanent "
            "crush is (1 - 1/factor) of the maximum",
        ),
    )
    states = ("x_max",)
    memory_states = ("x_max",)
    hint_terms = ("[v < 0]", "x [v < 0]", "v [v < 0]", "x_max - x")
    basin_parameter = "unloading_share"

    def upgrade(self, values: dict[str, float]) -> dict[str, float]:
        """A model.json written before the share existed meant the plastic unloading alone."""
        return {"unloading_share": 1.0, **values}

    def _memory(self, point: MotionPoint, x):
        return point.maximum(point.states["x_max"], x, point.eps * MEMORY_SMOOTHING_FRACTION)

    def structure_force(self, point: MotionPoint, force_n):
        x_max = self._memory(point, point.x)
        spring_at_max, _ = point.characteristics(point.crush(x_max))
        _, damper = point.characteristics(point.crush(point.x))
        factor = point.parameters["unloading_factor"]
        share = point.parameters["unloading_share"]
        # On the loading path x = x_max and this is k(x) x; below the maximum, the steep line.
        spring_force = spring_at_max * (x_max + factor * (point.x - x_max))
        plastic = point.relu(spring_force + damper * point.v, point.eps * FORCE_SMOOTHING_N_PER_M)
        return (1.0 - share) * force_n + share * plastic

    def update_memory(self, point: MotionPoint) -> dict[str, Any]:
        return {"x_max": self._memory(point, point.x)}


class SecondMass(Effect):
    """An engine mass on a mount, stopped by the barrier after a gap.

    The two-mass frontal model of Kamal (1970) and its descendants (Huang, *Vehicle Crash
    Mechanics*, 2002, ch. 5): the engine, a share of the test mass, rides on a mount spring and
    damper and strikes the barrier once it has travelled ``gap_m`` (contact without tension).
    The accelerometer and the measured displacement are the body's. The mount and the contact
    are written per unit engine mass (natural frequencies and a damping ratio), so that
    ``engine_fraction = 0`` is inside the bounds and leaves the body exactly the paper's model
    (the massless engine moves but pushes nothing); the gap reaches beyond any crush.
    """

    name = "second_mass"
    description = "an engine mass on a mount, stopped by the barrier after a gap"
    parameters = (
        EffectParameter("engine_fraction", "-", 0.0, 0.45, 0.0, 0.0, "engine mass / test mass"),
        EffectParameter(
            "mount_frequency_hz", "Hz", 0.5, 40.0, 8.0, None, "mount natural frequency"
        ),
        EffectParameter("mount_damping_ratio", "-", 0.0, 2.0, 0.3, None, "mount damping ratio"),
        EffectParameter(
            "gap_m", "m", 0.0, 3.0, 0.3, None, "engine travel before it meets the barrier"
        ),
        EffectParameter(
            "contact_frequency_hz",
            "Hz",
            2.0,
            120.0,
            30.0,
            None,
            "engine-barrier contact natural frequency (no tension)",
        ),
    )
    states = ("engine_x", "engine_v")
    # The engine's mount and contact ring at 30-150 rad/s, where forward Euler at a
    # millisecond step gains energy every cycle (docs/decisions/numerics.md).
    semi_implicit = (("engine_x", "engine_v"),)
    basin_parameter = "gap_m"

    def start_ranges(self, largest_crush_m: float) -> dict[str, tuple[float, float]]:
        """The gap's starts from the measured crushes: from 0 to the largest crush (an engine
        that meets the barrier only past it leaves its tests as the model it extends, and a
        refit started there stays out of contact); the others over their bounds."""
        return {**super().start_ranges(largest_crush_m), "gap_m": (0.0, largest_crush_m)}

    def initial_state(self, impact_speed_mps: float) -> dict[str, float]:
        return {"engine_x": 0.0, "engine_v": impact_speed_mps}

    def motion(self, point: MotionPoint) -> Motion:
        p, s = point.parameters, point.states
        fraction = p["engine_fraction"]
        mount_w = 2 * np.pi * p["mount_frequency_hz"]
        contact_w = 2 * np.pi * p["contact_frequency_hz"]
        # Mount and contact accelerations of the engine per unit engine mass [m/s^2].
        mount = mount_w**2 * (s["engine_x"] - point.x) + 2 * p["mount_damping_ratio"] * mount_w * (
            s["engine_v"] - point.v
        )
        contact = contact_w**2 * point.relu(s["engine_x"] - p["gap_m"])
        return Motion(
            body_force_n=point.mass_kg * fraction * mount,
            mass_share=fraction,
            rates={"engine_x": s["engine_v"], "engine_v": -mount - contact},
        )

    def inactive(
        self, parameters: dict[str, float], dt_s: float, crashes: Sequence[tuple[Any, Any]]
    ) -> str | None:
        """The engine must meet the barrier while the car crushes, after a gap, in some crash
        (as Kamal's engine does; the synthesiser's is stopped "once the front end has crushed
        by a gap"): one that meets it within the model's first step is an engine against the
        barrier at impact (no gap the model resolves), one that meets it only after the
        maximum crush, or never, a mass moving inside the car; neither is this effect. Its
        travel is stepped as the model steps it (semi-implicitly), driven by the body's motion
        up to the maximum crush."""
        mount_w = 2 * np.pi * parameters["mount_frequency_hz"]
        contact_w = 2 * np.pi * parameters["contact_frequency_hz"]
        zeta, gap = parameters["mount_damping_ratio"], parameters["gap_m"]
        travel, first_step, at_impact = 0.0, 0.0, False
        for x, v in crashes:
            engine_x, engine_v = 0.0, float(v[0])
            first_step = max(first_step, dt_s * engine_v)
            loading = int(np.argmax(x)) + 1
            for step, (body_x, body_v) in enumerate(zip(x[:loading], v[:loading], strict=True)):
                if engine_x > gap:
                    if step > 1:
                        return None
                    at_impact = True  # in contact from the first step on: no gap here
                    break
                travel = max(travel, engine_x)
                mount = mount_w**2 * (engine_x - body_x) + 2 * zeta * mount_w * (engine_v - body_v)
                engine_v -= dt_s * (mount + contact_w**2 * max(engine_x - gap, 0.0))
                engine_x += dt_s * engine_v
        if at_impact:
            return (
                f"its engine meets the barrier within the model's first step (gap {gap:.3g} m, "
                f"a step's travel {first_step:.3g} m): an engine against the barrier at impact, "
                "not one stopped after a gap"
            )
        return (
            f"its engine does not meet the barrier while the car crushes (gap {gap:.3g} m, its "
            f"largest travel to the maximum crush {travel:.3g} m): a mass moving inside the car, "
            "not an engine stopped by the barrier"
        )


class RateSensitiveCrush(Effect):
    """A crush force that grows with the crush rate (strain-rate sensitivity of the steel).

    Mild steel's flow stress rises with the strain rate as in Cowper and Symonds (1957):
    ``sigma_d / sigma_s = 1 + (rate / D) ^ (1 / q)`` (Jones, *Structural Impact*, 1989, ch. 8;
    D = 40.4 1/s, q = 5 for mild steel). A crushing front's strain rate is proportional to the
    crush velocity, so while the car crushes (v > 0) the paper's spring force ``k(x) x`` is
    multiplied by ``1 + gain (v / v_ref) ^ (1 / q)`` with ``v_ref`` = 10 m/s; the paper's speed
    scaling only sets a crash's curves from its impact speed, this follows the velocity through
    the crash. ``gain = 0`` is the paper's model exactly.
    """

    name = "rate_sensitive_crush"
    description = "a crush force that grows with the crush rate (Cowper-Symonds)"
    parameters = (
        EffectParameter(
            "rate_gain", "-", 0.0, 2.0, 0.0, 0.0, "extra share of the crush force at v_ref"
        ),
        EffectParameter("rate_exponent_q", "-", 1.0, 10.0, 3.0, None, "Cowper-Symonds q"),
    )
    reference_speed_mps: ClassVar[float] = 10.0
    hint_terms = ("x max(v, 0)^0.2",)

    def structure_force(self, point: MotionPoint, force_n):
        spring, _ = point.characteristics(point.crush(point.x))
        p = point.parameters
        crushing = point.relu(point.v, point.eps)  # the smoothing width taken in m/s
        amplification = (crushing / self.reference_speed_mps) ** (1 / p["rate_exponent_q"])
        if point.form != "exact":
            # The smooth hinge is positive while the car rebounds, where a root of it would
            # still amplify; a smooth step in v (1 while crushing, ~ (eps / 2v)^2 after) ends it.
            amplification = amplification * crushing / ca.sqrt(point.v**2 + point.eps**2)
        return force_n + p["rate_gain"] * amplification * spring * point.x


class MaxwellElement(Effect):
    """A viscoelastic Maxwell element (spring and damper in series) beside the structure.

    Pawlus, Nielsen, Karimi and Robbersmyr (2011, *Int. J. Crashworthiness* 16(1)) model a
    frontal crash with Maxwell and Kelvin elements; the Maxwell element's force ``f`` follows
    ``f' = k x' - f / tau`` (its spring stretches with the crush and its damper relaxes it with
    the time constant ``tau``) and pushes the car back. ``maxwell_stiffness_npm = 0`` is the
    paper's model exactly (the force stays 0).
    """

    name = "maxwell_element"
    description = "a viscoelastic Maxwell element beside the structure (Pawlus et al. 2011)"
    parameters = (
        EffectParameter(
            "maxwell_stiffness_npm", "N/m", 0.0, 2e6, 0.0, 0.0, "spring of the Maxwell element"
        ),
        EffectParameter("maxwell_time_s", "s", 1e-3, 0.2, 0.05, None, "relaxation time k / c"),
    )
    states = ("maxwell_force_n",)
    hint_terms = ("x", "v")

    def motion(self, point: MotionPoint) -> Motion:
        force = point.states["maxwell_force_n"]
        p = point.parameters
        return Motion(
            body_force_n=-force,
            rates={
                "maxwell_force_n": p["maxwell_stiffness_npm"] * point.v
                - force / p["maxwell_time_s"]
            },
        )


class RestrainedOccupant(Effect):
    """Belted occupants, free until the belt's slack is taken up, then held by the belt.

    In a frontal crash the occupant flies free relative to the decelerating car until the
    restraint's slack is taken up, then rides down on the restraint (the occupant-restraint
    models of Huang, *Vehicle Crash Mechanics*, 2002); the restraint's load pulls the car forward,
    so the body's deceleration falls while the occupants are held. The occupants, a share of the
    test mass, move with their own states; the restraint acts per unit occupant mass as a
    contact of Hunt and Crossley (1975, *J. Appl. Mech.* 42): ``w^2 p (1 + alpha p')`` for the
    stretch ``p`` beyond the slack (no compression: nothing while the slack lasts, the damping
    growing with the stretch, so the force starts at zero). ``occupant_fraction = 0`` is the
    paper's model exactly (the massless occupants move but pull nothing).
    """

    name = "restrained_occupant"
    description = "belted occupants, free until the belt's slack is taken up, then held by it"
    parameters = (
        EffectParameter(
            "occupant_fraction", "-", 0.0, 0.3, 0.0, 0.0, "occupants' mass / test mass"
        ),
        EffectParameter(
            "belt_slack_m", "m", 0.0, 0.5, 0.05, None, "occupant travel before the belt holds"
        ),
        EffectParameter(
            "restraint_frequency_hz", "Hz", 1.0, 30.0, 6.0, None, "restraint natural frequency"
        ),
        EffectParameter(
            "restraint_damping_spm", "s/m", 0.0, 2.0, 0.2, None, "Hunt-Crossley damping alpha"
        ),
    )
    states = ("occupant_x", "occupant_v")
    semi_implicit = (("occupant_x", "occupant_v"),)
    basin_parameter = "belt_slack_m"

    def initial_state(self, impact_speed_mps: float) -> dict[str, float]:
        return {"occupant_x": 0.0, "occupant_v": impact_speed_mps}

    def motion(self, point: MotionPoint) -> Motion:
        p, s = point.parameters, point.states
        fraction = p["occupant_fraction"]
        w2 = (2 * np.pi * p["restraint_frequency_hz"]) ** 2
        stretch = point.relu(s["occupant_x"] - point.x - p["belt_slack_m"])
        # The belt's pull per unit occupant mass [m/s^2], never a push.
        pull = point.relu(
            w2 * stretch * (1 + p["restraint_damping_spm"] * (s["occupant_v"] - point.v)),
            w2 * point.eps,
        )
        return Motion(
            body_force_n=point.mass_kg * fraction * pull,
            mass_share=fraction,
            rates={"occupant_x": s["occupant_v"], "occupant_v": -pull},
        )

    def inactive(
        self, parameters: dict[str, float], dt_s: float, crashes: Sequence[tuple[Any, Any]]
    ) -> str | None:
        """The belt must hold the occupants while the car crushes in some crash: until it
        does they fly free at the impact speed, so their travel relative to the car up to the
        maximum crush is ``v0 t - x`` (exactly, for free flight); a slack beyond it in every
        crash is a mass that never loads the car, not this effect."""
        slack, travel = parameters["belt_slack_m"], 0.0
        for x, v in crashes:
            loading = int(np.argmax(x)) + 1
            free = float(v[0]) * dt_s * np.arange(loading) - np.asarray(x[:loading])
            travel = max(travel, float(free.max()))
        if travel > slack:
            return None
        return (
            f"its occupants never take up the belt's slack while the car crushes (slack "
            f"{slack:.3g} m, their largest free travel to the maximum crush {travel:.3g} m)"
        )


EFFECTS: dict[str, Effect] = {
    effect.name: effect
    for effect in (
        UnloadingHysteresis(),
        SecondMass(),
        RateSensitiveCrush(),
        MaxwellElement(),
        RestrainedOccupant(),
    )
}


def effect_named(name: str) -> Effect:
    """An effect of the library by name.

    Raises
    ------
    KeyError
        For a name the library does not hold (the message lists the known ones).
    """
    if name not in EFFECTS:
        raise KeyError(f"unknown effect {name!r}; known: {', '.join(EFFECTS)}")
    return EFFECTS[name]


def parameter_vector(effects: tuple[Effect, ...], values: dict[str, float]) -> np.ndarray:
    """The effects' parameters in their order, from a name-to-value mapping."""
    return np.array([float(values[n]) for e in effects for n in e.parameter_names], dtype=float)
