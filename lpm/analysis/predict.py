"""Predictions of every pulse metric at any impact speed, with 95 % bands.

The prediction is the exact simulation of the model (effects included), its metrics those of
:func:`lpm.signal.metrics.pulse_metrics`. The band is the delta method: the covariance of the
parameters from :func:`lpm.analysis.sensitivity.analyse` (the sandwich estimate for integrated
acceleration noise, its level from the displacement residuals) carried through each metric's
gradient, times Student's t quantile for the level's degrees of freedom. The gradient of a
metric is the derivative of that metric's function of the pulse along the exact sensitivities of
the trajectory (CasADi, smooth form on the exact crash's grid): the pulse is moved by a small
multiple of d(x, v, a)/d parameter, both ways, and the metric's central difference taken. The
metric functions are piecewise linear in the samples, so for a small move this is the derivative
of the metric at the sample where its extremum or crossing lies. Parameters without a standard
error (fixed, on a bound, or not identifiable) are held at their values: the band does not
include their uncertainty, and the notes say which they are.

The band's ends stay within the metrics' physical limits: every metric is non-negative and the
restitution at most 1 (a passive structure); a band cut there says so in the notes.

The band also holds the scheme's discretisation error, estimated by the model itself: each
metric is simulated again at half the model's step, and Richardson's estimate of the continuous
crash's metric, m(dt) + (m(dt/2) - m(dt)) 2^p / (2^p - 1) for a scheme of order p, extends the
band on its side (the band spans the prediction at the step and that estimate, each widened by
the delta method's half width). The fit absorbs the step's error where the objective sees it
(the displacement, so the crush) but not in every metric: the time of maximum crush is read off
the velocity, which forward Euler's step lags by about a step.

The band holds Cest's interpolation error too. The model's curves end at Cest(v0) (their
breakpoints are fractions of it), and Cest is an interpolant of the identification crushes:
between or beyond the identification speeds the crush the car can reach is known only as well
as the interpolant. The nodes are Cest at the distinct speeds of the tests the band is
estimated from; the defensible interpolants through them are the model's own
a exp(b v0) + c, the quadratic in v0 (three or more speeds), the broken line in v0 and the
broken power law (a straight line in log v0, log C) between neighbouring speeds, the last two
extended by their end segments. The crash is simulated again with Cest(v0) moved to each
(its offset c shifted), and the band extends by the largest change of each metric on either
side (``cest_error``). Every interpolant passes through the nodes, so at an identification
speed the term is 0; with one identification speed there is none (the notes say so).

Beyond the tests' speeds the band holds the scaling functions' extrapolation error
(``extrapolation_error``). The model holds Sd and Sk flat beyond their end knots; the tests say
nothing of how the car scales there. The continuations the knots support are those Cest's term
uses for the crushes: flat (the model's), the end segment (between the end knot and its
neighbour) continued straight in v0, and continued straight in (log v0, log S); and both
scalings times the one factor that keeps the crash to Cest(v0), the model's own crush law,
which the identification matches at the tests (:func:`scaled_to_cest`). The crash is
simulated again with both scaling functions continued by each rule (a rule that makes a
scaling negative is left out), and the band extends by the largest change of each metric on
either side. At and between the tests' speeds the term is 0 (no simulation), and with fewer
than two test speeds there is none. Cest's own continuation beyond the tests is Cest's term.

A model identified at one speed has no speed scaling (it is fixed at 1): the tests cannot say
how the car's forces change with speed, and the flat scaling carries the one test's split
between spring and damper to every speed (docs/decisions/single-speed-predictions.md). At
any other speed the prediction follows a convention of crash
reconstruction (:class:`SpeedConvention`): the maximum crush by Campbell's linear relation
between barrier-equivalent speed and crush, v0 = b0 + b1 C, through the model's crush at its
speed with a stated no-damage speed b0 (default 8 km/h), or by the energy of the model's
force-crush curve at its speed (the crush where it has absorbed m v0^2 / 2; beyond its end the
force at the end continues); both scaling functions at that speed times the one factor that
reaches that crush (:func:`scaled_to_crush`). The band holds the spread of the plausible
conventions (Campbell with b0 over 5-11 km/h and the energy's) and of the split one speed
cannot determine (the factor on both, on the spring only, on the damper only): the crash of
each, the band extended by the largest change of each metric on either side
(``convention_error``).

A model identified at two speeds (:func:`identification_speeds`) keeps its interpolation
between them; beyond them its scaling is flat, which the tests no more support than another
continuation. There the maximum crush is by Campbell's line through the model's crushes at the
two speeds, its no-damage speed b0 set by them (:func:`no_damage_speed`; a b0 outside
``PLAUSIBLE_NO_DAMAGE_KMH`` is warned of), or, with the energy convention, by the energy of the
lower test's force-crush curve below the tests; the model is moved to that crush as for one
speed. The convention term then holds Campbell's line, below the tests the energy (each with
the three splits), and the model's own continuations: the flat scaling and those of the
extrapolation term, which it replaces together with Cest's term. Above the tests the energy
would need the higher test's curve beyond its end, where the crash's last force is the
spring's alone (the damper at rest); the model's flat continuation holds the extra energy
there instead (docs/decisions/single-speed-predictions.md). Each prediction says how it was
made (``Prediction.rule``, ``RULES``).

Last, a floor from the fit's own misfit: with the tests' measured metrics given, the band of
each metric reaches on each side at least the largest |measured - model| of that metric over
those tests (``misfit``), the model simulated at each test's speed. Beyond the tests' speeds
the floor is the larger of that and the relative misfit at the nearest test speed,
|measured - model| / |model| there, times the prediction: a pulse shape the model lacks
scales with the crash. The parameter covariance and Cest hold what the model could be; the
misfit holds what it is not (a pulse shape outside the model's family).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import brentq

from lpm.analysis.sensitivity import (
    SensitivityResult,
    Trajectories,
    analyse,
    band_quantile,
    trajectories,
)
from lpm.model.dynamics import SCHEME_ORDER
from lpm.model.parameters import DAMPER_SCALING, SPRING_SCALING
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel
from lpm.signal.metrics import (
    FREE_FLIGHT_M,
    METRIC_NAMES,
    RESTRAINT_M,
    PulseMetrics,
    pulse_metrics,
)
from lpm.signal.pulse import Pulse

WIDE_PEAK_SHARE = 0.25  # a peak band whose half width exceeds this share of the peak gets a note
RELATIVE_MOVE = 1e-6  # the pulse moves by this fraction of its largest crush, speed, deceleration
NODE_TOLERANCE_KMH = 1e-9  # a prediction this close to a test's speed is at that speed
SCALINGS = (DAMPER_SCALING, SPRING_SCALING)
CEST_FACTOR_RANGE = 100.0  # the scaling factor that keeps a crash to Cest is sought within 1/x..x
# Campbell's no-damage speed b0 [km/h]: about 8 km/h, 5-11 km/h across the vehicles crash
# reconstruction's stiffness coefficients are made for (NHTSA's, from barrier tests).
NO_DAMAGE_SPEED_KMH = 8.0
NO_DAMAGE_RANGE_KMH = (5.0, 11.0)
CONVENTIONS = ("campbell", "energy")
SPLITS = {"both": SCALINGS, "spring": (SPRING_SCALING,), "damper": (DAMPER_SCALING,)}
# A no-damage speed outside this range [km/h] is implausible: below 0 the car crushes at rest;
# above 15 km/h lies beyond the 5-11 km/h of crash reconstruction's stiffness coefficients.
PLAUSIBLE_NO_DAMAGE_KMH = (0.0, 15.0)
RULES = {  # how a prediction was made at its speed (Prediction.rule), in words
    "scaling": "the model's speed scaling",
    "identified": "the model at an identification speed",
    "interpolation": "the model's interpolation between its two identification speeds",
    "campbell": "Campbell's crush-speed line",
    "energy": "the energy of the nearer test's force-crush curve",  # of the lower of two
    "flat": "the model's flat scaling (the convention's crush not reached)",
}
UPPER_LIMITS = {"restitution": 1.0}  # every metric is >= 0; these are also bounded above


@dataclass(frozen=True)
class SpeedConvention:
    """How a model identified at one speed predicts at other speeds.

    Attributes
    ----------
    name : {"campbell", "energy"}
        The maximum crush by Campbell's linear crush-speed relation, or by the energy of the
        model's force-crush curve at its speed.
    no_damage_speed_kmh : float
        Campbell's b0 [km/h], the speed below which the car is not damaged.
    """

    name: str = "campbell"
    no_damage_speed_kmh: float = NO_DAMAGE_SPEED_KMH

    def __post_init__(self) -> None:
        if self.name not in CONVENTIONS:
            raise ValueError(f"convention must be one of {', '.join(CONVENTIONS)}")
        if not self.no_damage_speed_kmh >= 0:
            raise ValueError("the no-damage speed must be non-negative")

    def describe(self, speeds_kmh: Sequence[float], no_damage_kmh: float | None = None) -> str:
        """The convention in words, for the report, the figure and the notes, for a model
        identified at ``speeds_kmh`` (one or two speeds; with two, ``no_damage_kmh`` is the
        no-damage speed of Campbell's line through their crushes, None if there is none)."""
        if len(speeds_kmh) == 1:
            return self._describe_one(speeds_kmh[0])
        low, high = speeds_kmh
        if self.name == "energy":
            rule = (
                "the energy of the lower test's force-crush curve (m v0^2 / 2) below them and "
                "the model's flat scaling above them"
            )
        elif no_damage_kmh is None:
            rule = (
                "Campbell's linear crush-speed relation through the two tests' crushes, which "
                "does not exist (the crush does not grow with the speed): the model's flat "
                "scaling"
            )
        else:
            rule = (
                "Campbell's linear crush-speed relation v0 = b0 + b1 C through the two tests' "
                f"crushes, its no-damage speed b0 = {no_damage_kmh:.3g} km/h set by them"
            )
        return (
            f"two identification speeds ({low:g}, {high:g} km/h): between them the model's "
            f"interpolation; beyond them {rule}, the forces scaled to reach that crush; the band "
            "holds Campbell through the two tests, below them the energy of the lower test's "
            "force-crush curve (each with the speed scaling on the spring and the damper, the "
            "spring only, the damper only) and the model's own continuations (flat, straight in "
            "v0 and in log v0, kept to Cest)"
        )

    def _describe_one(self, identified_kmh: float) -> str:
        """The single-speed convention in words."""
        if self.name == "campbell":
            rule = (
                "Campbell's linear crush-speed relation v0 = b0 + b1 C with a no-damage speed "
                f"b0 = {self.no_damage_speed_kmh:g} km/h"
            )
        else:
            rule = "the energy of the model's force-crush curve at its speed (m v0^2 / 2)"
        low, high = self.no_damage_range()
        return (
            f"single identification speed ({identified_kmh:g} km/h): other speeds by {rule}, "
            "the forces scaled to reach that crush; the band holds Campbell with b0 "
            f"{low:g}-{high:g} km/h, the energy convention, and the speed scaling on the spring "
            "and the damper, the spring only, the damper only"
        )

    def no_damage_range(self) -> tuple[float, float]:
        """The no-damage speeds the band holds [km/h]: 5-11 km/h, and the one given."""
        low, high = NO_DAMAGE_RANGE_KMH
        return min(low, self.no_damage_speed_kmh), max(high, self.no_damage_speed_kmh)


@dataclass(frozen=True)
class Prediction:
    """The metrics of one crash and their 95 % band.

    Attributes
    ----------
    impact_speed_kmh : float
        The impact speed [km/h].
    metrics : PulseMetrics
        Of the exact simulation.
    std : dict of str to float
        Delta-method standard deviation of each metric.
    gradients : dict of str to numpy.ndarray
        Each metric's derivative with respect to every parameter of the model.
    pulse : Pulse
        The exact simulation.
    warning : str or None
        The model's extrapolation warning at this speed.
    quantile : float
        The delta method's part of the band is the metric plus or minus ``quantile`` times its
        standard deviation.
    step_error : dict of str to float
        Each metric's discretisation error at the model's step, (continuous crash - at the
        step), Richardson's estimate from the step and its half (0 where a metric is undefined
        at either); the band extends by it on its side.
    cest_error : dict of str to tuple of float
        Each metric's change (below <= 0, above >= 0) with Cest(v0) moved to the defensible
        interpolants of the identification crushes (:func:`cest_errors`); the band extends by
        it on each side.
    extrapolation_error : dict of str to tuple of float
        Each metric's change (below <= 0, above >= 0) with the scaling functions continued
        beyond their end knots by the other defensible rules (:func:`extrapolation_errors`;
        0 at and between the tests' speeds); the band extends by it on each side.
    misfit : dict of str to float
        The band's floor at this speed (:func:`misfit_floor`): each metric's largest
        |measured - model| over the tests the band is estimated from, beyond their speeds at
        least the nearest test's relative misfit times the prediction (0 without their
        metrics); the band reaches at least this far on each side.
    convention_error : dict of str to tuple of float
        Each metric's change (below <= 0, above >= 0) over the other speed conventions and
        spring/damper splits of a one- or two-speed model, and for two speeds the model's own
        continuations (:func:`convention_models`); where it is given, the Cest and
        extrapolation terms (the model's own) are 0. 0 for a model whose scaling passes
        through three speeds, at an identification speed and between two.
    rule : str
        How the prediction was made at this speed, a key of ``RULES``.
    """

    impact_speed_kmh: float
    metrics: PulseMetrics
    std: dict[str, float]
    gradients: dict[str, np.ndarray]
    pulse: Pulse
    warning: str | None
    quantile: float
    step_error: dict[str, float]
    cest_error: dict[str, tuple[float, float]]
    extrapolation_error: dict[str, tuple[float, float]]
    misfit: dict[str, float]
    convention_error: dict[str, tuple[float, float]] = field(default_factory=dict)
    rule: str = "scaling"

    def _errors(self, name: str) -> tuple[float, float]:
        """The sum of the Cest, extrapolation and convention terms (below, above)."""
        convention = self.convention_error.get(name, (0.0, 0.0))
        terms = (self.cest_error[name], self.extrapolation_error[name], convention)
        return float(sum(t[0] for t in terms)), float(sum(t[1] for t in terms))

    def unclipped_low(self, name: str) -> float:
        """Lower end of a metric's band before the physical limit (0)."""
        reach = -min(self.step_error[name], 0.0) - self._errors(name)[0]
        return getattr(self.metrics, name) - self._floored(name, reach, self.std[name])

    def low(self, name: str) -> float:
        """Lower end of the band of a metric, at least 0 (every metric is non-negative)."""
        return max(self.unclipped_low(name), 0.0)

    def unclipped_high(self, name: str) -> float:
        """Upper end of a metric's band before its physical limit."""
        return getattr(self.metrics, name) + self.reach_above(name, self.std[name])

    def high(self, name: str) -> float:
        """Upper end of the band of a metric, at most its physical limit (the restitution's
        1)."""
        return min(self.unclipped_high(name), UPPER_LIMITS.get(name, np.inf))

    def reach_above(self, name: str, std: float) -> float:
        """How far the band of a metric reaches above the prediction for a delta-method
        standard deviation ``std``."""
        reach = max(self.step_error[name], 0.0) + self._errors(name)[1]
        return self._floored(name, reach, std)

    def _floored(self, name: str, reach: float, std: float) -> float:
        """The band's reach on one side: the step's, Cest's and the extrapolation's errors on
        that side (``reach``) plus the delta method's, at least the misfit."""
        return max(reach + self.quantile * std, self.misfit[name])

    def row(self) -> dict[str, float]:
        """One row of predictions.csv: every metric, ``<metric>_low``, ``<metric>_high``."""
        row = {}
        for name in METRIC_NAMES:
            row[name] = getattr(self.metrics, name)
            row[f"{name}_low"] = self.low(name)
            row[f"{name}_high"] = self.high(name)
        return row


@dataclass
class PredictionResult:
    """What :func:`predict` found; ``convention`` says how a single-speed model predicts
    at other speeds (None for a model with a speed scaling), ``measured`` holds the tests'
    measured metrics (name, speed [km/h], metrics) where they were given."""

    model: VehicleModel
    tests: list[tuple[str, float]]
    predictions: list[Prediction]
    sensitivity: SensitivityResult
    notes: list[str] = field(default_factory=list)
    convention: str | None = None
    measured: list[tuple[str, float, PulseMetrics]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def metric_gradients(
    exact: Pulse,
    t: Trajectories,
    n_parameters: int,
    free_flight_m: float = FREE_FLIGHT_M,
    restraint_m: float = RESTRAINT_M,
) -> dict[str, np.ndarray]:
    """Each metric's gradient with respect to the first ``n_parameters`` columns of the
    trajectory sensitivities ``t`` (computed on the grid of ``exact``)."""
    n = exact.time_s.size
    scales = (
        max(float(np.max(np.abs(exact.displacement_m))), 1e-3),
        max(float(np.max(np.abs(exact.velocity_mps))), 1e-3),
        max(float(np.max(np.abs(exact.acceleration_mps2))), 1e-3),
    )
    gradients = {name: np.zeros(n_parameters) for name in METRIC_NAMES}
    for k in range(n_parameters):
        columns = (t.dx[:n, k], t.dv[:n, k], t.da[:n, k])
        size = max(np.max(np.abs(c)) / s for c, s in zip(columns, scales, strict=True))
        if size == 0:
            continue
        h = RELATIVE_MOVE / size

        def moved(sign: float, columns=columns, h=h) -> dict[str, float]:
            dx, dv, da = columns
            pulse = Pulse(
                exact.time_s,
                exact.acceleration_mps2 + sign * h * da,
                exact.velocity_mps + sign * h * dv,
                exact.displacement_m + sign * h * dx,
            )
            return pulse_metrics(pulse, free_flight_m, restraint_m).to_dict()

        up, down = moved(1.0), moved(-1.0)
        for name in METRIC_NAMES:
            if up[name] is not None and down[name] is not None:
                gradients[name][k] = (up[name] - down[name]) / (2 * h)
    return gradients


def step_errors(
    model: VehicleModel,
    impact_speed_kmh: float,
    at_step: PulseMetrics,
    free_flight_m: float = FREE_FLIGHT_M,
    restraint_m: float = RESTRAINT_M,
) -> dict[str, float]:
    """Richardson's estimate of each metric's discretisation error (continuous crash minus
    ``at_step``, the metrics at the model's step): the crash simulated again at half the step,
    (m(dt/2) - m(dt)) 2^p / (2^p - 1) for the model's scheme of order p; 0 for a metric that
    is undefined at either step."""
    half = pulse_metrics(
        simulate(replace(model, dt_s=model.dt_s / 2), impact_speed_kmh), free_flight_m, restraint_m
    )
    gain = 2.0 ** SCHEME_ORDER[model.integrator]
    errors = {}
    for name in METRIC_NAMES:
        change = getattr(half, name) - getattr(at_step, name)
        errors[name] = float(change * gain / (gain - 1)) if np.isfinite(change) else 0.0
    return errors


def cest_interpolants(
    speeds_kmh: Sequence[float], crushes_m: Sequence[float], impact_speed_kmh: float
) -> dict[str, float]:
    """The maximum crush [m] at ``impact_speed_kmh`` by each defensible interpolant through
    the nodes (distinct increasing speeds [km/h], crushes [m]) other than Cest's own form: the
    quadratic in v0 (three or more nodes; least squares beyond three), and between neighbouring
    nodes the straight line in v0 and in (log v0, log crush), each extended by its end segment
    beyond the nodes. Empty for fewer than two nodes."""
    v = np.asarray(speeds_kmh, dtype=float)
    crush = np.asarray(crushes_m, dtype=float)
    if v.size < 2:
        return {}
    i = int(np.clip(np.searchsorted(v, impact_speed_kmh) - 1, 0, v.size - 2))
    slope = (crush[i + 1] - crush[i]) / (v[i + 1] - v[i])
    power = np.log(crush[i + 1] / crush[i]) / np.log(v[i + 1] / v[i])
    values = {
        "linear": float(crush[i] + slope * (impact_speed_kmh - v[i])),
        "power": float(crush[i] * (impact_speed_kmh / v[i]) ** power),
    }
    if v.size >= 3:
        values["quadratic"] = float(np.polyval(np.polyfit(v, crush, 2), impact_speed_kmh))
    return values


def cest_errors(
    model: VehicleModel,
    impact_speed_kmh: float,
    at_step: PulseMetrics,
    node_speeds_kmh: Sequence[float],
    free_flight_m: float = FREE_FLIGHT_M,
    restraint_m: float = RESTRAINT_M,
) -> dict[str, tuple[float, float]]:
    """Each metric's change (below <= 0, above >= 0) when Cest at ``impact_speed_kmh`` is
    moved to each of :func:`cest_interpolants` through the model's Cest at the node speeds:
    the crash simulated again with Cest's offset c shifted by the interpolant minus Cest there;
    (0, 0) for a metric undefined in either crash, and for every metric with fewer than two
    node speeds, and at a node speed (within ``NODE_TOLERANCE_KMH``). An interpolant that is
    not a positive crush there (extended far below the nodes) is left out."""
    nodes = np.unique(np.asarray(node_speeds_kmh, dtype=float))
    if np.any(np.abs(nodes - impact_speed_kmh) <= NODE_TOLERANCE_KMH):
        # at a node every interpolant is Cest: the term is 0 (not a rounding error's change)
        return {name: (0.0, 0.0) for name in METRIC_NAMES}
    cest = model.cest
    here = float(cest(impact_speed_kmh))
    moved = [
        replace(model, cest=replace(cest, c=cest.c + crush - here))
        for crush in cest_interpolants(nodes, cest(nodes), impact_speed_kmh).values()
        if crush > 0  # an interpolant extended to no crush is no crash's (nor NaN)
    ]
    return metric_changes(moved, impact_speed_kmh, at_step, free_flight_m, restraint_m)


def metric_changes(
    models: Sequence[VehicleModel],
    impact_speed_kmh: float,
    at_step: PulseMetrics,
    free_flight_m: float = FREE_FLIGHT_M,
    restraint_m: float = RESTRAINT_M,
) -> dict[str, tuple[float, float]]:
    """Each metric's smallest (<= 0) and largest (>= 0) change from ``at_step`` over the
    crashes of ``models`` at ``impact_speed_kmh`` (a metric undefined in a crash is left out
    of it)."""
    changes: dict[str, list[float]] = {name: [0.0] for name in METRIC_NAMES}
    for model in models:
        metrics = pulse_metrics(simulate(model, impact_speed_kmh), free_flight_m, restraint_m)
        for name in METRIC_NAMES:
            change = getattr(metrics, name) - getattr(at_step, name)
            if np.isfinite(change):
                changes[name].append(float(change))
    return {name: (min(values), max(values)) for name, values in changes.items()}


def scaling_continuations(
    knot_speeds_kmh: Sequence[float], heights: Sequence[float], impact_speed_kmh: float
) -> dict[str, float]:
    """A scaling function's value at ``impact_speed_kmh`` beyond its knots (increasing speeds
    [km/h], heights) by each defensible continuation other than the model's flat one: the end
    segment (between the end knot on that side and its neighbour) continued straight in v0
    (``linear``) and straight in (log v0, log S) (``power``, for positive heights). Empty at
    and between the knots (within ``NODE_TOLERANCE_KMH``) and for fewer than two knots."""
    v = np.asarray(knot_speeds_kmh, dtype=float)
    s = np.asarray(heights, dtype=float)
    if v.size < 2 or v[0] - NODE_TOLERANCE_KMH <= impact_speed_kmh <= v[-1] + NODE_TOLERANCE_KMH:
        return {}
    end, neighbour = (0, 1) if impact_speed_kmh < v[0] else (v.size - 1, v.size - 2)
    slope = (s[neighbour] - s[end]) / (v[neighbour] - v[end])
    values = {"linear": float(s[end] + slope * (impact_speed_kmh - v[end]))}
    if s[end] > 0 and s[neighbour] > 0:
        power = np.log(s[neighbour] / s[end]) / np.log(v[neighbour] / v[end])
        values["power"] = float(s[end] * (impact_speed_kmh / v[end]) ** power)
    return values


def extrapolation_errors(
    model: VehicleModel,
    impact_speed_kmh: float,
    at_step: PulseMetrics,
    node_speeds_kmh: Sequence[float],
    free_flight_m: float = FREE_FLIGHT_M,
    restraint_m: float = RESTRAINT_M,
) -> dict[str, tuple[float, float]]:
    """Each metric's change (below <= 0, above >= 0) when the scaling functions Sd and Sk are
    continued beyond the tests' speeds by the rules of :func:`continued_models` instead of
    flat; (0, 0) at and between the node speeds (the speeds of the tests, within
    ``NODE_TOLERANCE_KMH``) and with fewer than two of them."""
    moved = continued_models(model, impact_speed_kmh, node_speeds_kmh)
    return metric_changes(moved, impact_speed_kmh, at_step, free_flight_m, restraint_m)


def continued_models(
    model: VehicleModel, impact_speed_kmh: float, node_speeds_kmh: Sequence[float]
) -> list[VehicleModel]:
    """The model with its scaling functions Sd and Sk continued beyond the node speeds (the
    tests') by each rule of :func:`scaling_continuations` (their knots taken between the
    lowest and the highest node speed; a rule that makes either negative, or defines only one,
    is left out), and as :func:`scaled_to_cest`. None at and between the node speeds (within
    ``NODE_TOLERANCE_KMH``) and with fewer than two of them."""
    nodes = np.unique(np.asarray(node_speeds_kmh, dtype=float))
    if nodes.size < 2 or (
        nodes[0] - NODE_TOLERANCE_KMH <= impact_speed_kmh <= nodes[-1] + NODE_TOLERANCE_KMH
    ):
        return []
    knots = np.asarray(model.scaling_speeds_kmh)
    kept = (knots >= nodes[0] - NODE_TOLERANCE_KMH) & (knots <= nodes[-1] + NODE_TOLERANCE_KMH)
    groups = SCALINGS
    rules = [
        scaling_continuations(knots[kept], model.theta[group][kept], impact_speed_kmh)
        for group in groups
    ]
    moved = []
    for rule in sorted(set(rules[0]) & set(rules[1])):
        if min(values[rule] for values in rules) < 0:
            continue
        theta = model.theta.copy()
        for group, values in zip(groups, rules, strict=True):
            theta[group] = values[rule]  # the same scaling at every speed: this one at v0
        moved.append(model.with_theta(theta))
    matching = scaled_to_cest(model, impact_speed_kmh)
    if matching is not None:
        moved.append(matching)
    return moved


def scaled_to_cest(model: VehicleModel, impact_speed_kmh: float) -> VehicleModel | None:
    """The model with both scaling functions at ``impact_speed_kmh`` times one factor, the one
    whose crash's maximum crush is Cest(v0) (the model's own law of the crush in speed, which
    the identification matches at the tests): the scaling continued so that the crash keeps
    to Cest (:func:`scaled_to_crush`)."""
    return scaled_to_crush(model, impact_speed_kmh, float(model.cest(impact_speed_kmh)))


def scaled_to_crush(
    model: VehicleModel, impact_speed_kmh: float, crush_m: float, groups=SCALINGS
) -> VehicleModel | None:
    """The model with the scaling functions of ``groups`` (the damper's and the spring's, or
    one of them) at ``impact_speed_kmh`` times one factor, the one whose crash's maximum crush
    is ``crush_m``, at every knot (the model is for this speed). Found by Brent's method on
    the log of the factor within [1/100, 100] (to 1e-6); None when no factor there reaches it.
    """
    knots = np.asarray(model.scaling_speeds_kmh)
    here = [np.interp(impact_speed_kmh, knots, model.theta[g]) for g in groups]

    def scaled(log_factor: float) -> VehicleModel:
        theta = model.theta.copy()
        for group, value in zip(groups, here, strict=True):
            theta[group] = value * np.exp(log_factor)
        return model.with_theta(theta)

    def excess(log_factor: float) -> float:
        crush = pulse_metrics(simulate(scaled(log_factor), impact_speed_kmh)).max_crush_m
        return float(crush - crush_m)

    bound = np.log(CEST_FACTOR_RANGE)
    if not excess(-bound) * excess(bound) < 0:
        return None
    return scaled(brentq(excess, -bound, bound, xtol=1e-6))


def identification_speeds(model: VehicleModel) -> tuple[float, ...]:
    """The speeds [km/h] a model was identified at when they could not determine its speed
    scaling: (v,) for a single-speed identification (the scaling fixed: the middle scaling
    speed), (low, high) for the two-speed rule (the scaling free at its lowest knots only, the
    knots at low, high, high + 1 km/h); () for a model whose scaling passes through three
    speeds."""
    free = model.free[DAMPER_SCALING.start : SPRING_SCALING.stop].reshape(2, 3)
    low, middle, _ = model.scaling_speeds_kmh
    if not free.any():
        return (float(middle),)
    if free[:, 0].all() and not free[:, 1:].any():
        return (float(low), float(middle))
    return ()


def no_damage_speed(speeds_kmh: Sequence[float], crushes_m: Sequence[float]) -> float | None:
    """Campbell's no-damage speed b0 [km/h] of the line v0 = b0 + b1 C through two tests
    (speeds [km/h], maximum crushes [m]): v1 - C1 (v2 - v1) / (C2 - C1); None when the crush
    does not grow with the speed (no line with b1 > 0)."""
    (v1, v2), (c1, c2) = speeds_kmh, crushes_m
    if not (c2 - c1) * (v2 - v1) > 0:
        return None
    return float(v1 - c1 * (v2 - v1) / (c2 - c1))


def campbell_crush(
    identified_kmh: float, crush_m: float, impact_speed_kmh: float, no_damage_kmh: float
) -> float:
    """Campbell's crush at ``impact_speed_kmh`` [m]: the straight line of crush in
    barrier-equivalent speed through (no-damage speed, 0) and (``identified_kmh``,
    ``crush_m``); 0 at or below the no-damage speed."""
    share = (impact_speed_kmh - no_damage_kmh) / (identified_kmh - no_damage_kmh)
    return max(crush_m * share, 0.0)


def energy_crush(at_speed: Pulse, mass_kg: float, identified_kmh: float, impact_speed_kmh: float):
    """The crush [m] at which the force-crush curve of the crash ``at_speed`` (force m times
    the deceleration, to its maximum crush) has absorbed its work there times
    (v0 / identified)^2, the kinetic energy's share; beyond the curve's end its last force
    continues."""
    end = int(np.argmax(at_speed.displacement_m))
    crush = at_speed.displacement_m[: end + 1]
    force = -mass_kg * at_speed.acceleration_mps2[: end + 1]
    work = np.concatenate([[0.0], np.cumsum(0.5 * (force[1:] + force[:-1]) * np.diff(crush))])
    target = work[-1] * (impact_speed_kmh / identified_kmh) ** 2
    if target <= work[-1] or not force[-1] > 0:
        return float(np.interp(target, work, crush))
    return float(crush[-1] + (target - work[-1]) / force[-1])


def to_crush(
    model: VehicleModel, impact_speed_kmh: float, crush_m: float, groups=SCALINGS
) -> VehicleModel | None:
    """The model made to crush ``crush_m`` at ``impact_speed_kmh``: Cest there moved to it
    (its offset c shifted: the curves' breakpoints, fractions of Cest, follow the crush, as
    between the speeds of a three-speed model) and the scaling of ``groups`` times the factor
    that reaches it (:func:`scaled_to_crush`)."""
    cest = model.cest
    moved = replace(model, cest=replace(cest, c=cest.c + crush_m - float(cest(impact_speed_kmh))))
    return scaled_to_crush(moved, impact_speed_kmh, crush_m, groups)


def convention_rule(model: VehicleModel, impact_speed_kmh: float) -> str:
    """How the model predicts at a speed, before any convention (a key of ``RULES``):
    ``scaling`` (its speed scaling passes through three speeds), ``identified`` (at a speed it
    was identified at), ``interpolation`` (between the two speeds of a two-speed model), or
    ``convention`` (anywhere else: by the speed convention)."""
    speeds = identification_speeds(model)
    if not speeds:
        return "scaling"
    if min(abs(impact_speed_kmh - s) for s in speeds) <= NODE_TOLERANCE_KMH:
        return "identified"
    return "interpolation" if speeds[0] < impact_speed_kmh < speeds[-1] else "convention"


def campbell_through_tests(model: VehicleModel) -> tuple[list[float], float | None]:
    """The model's maximum crush [m] at each of its identification speeds and, with two of
    them, the no-damage speed [km/h] of Campbell's line through them (:func:`no_damage_speed`;
    None with one speed, or a crush that does not grow with the speed)."""
    speeds = identification_speeds(model)
    crushes = [pulse_metrics(simulate(model, s)).max_crush_m for s in speeds]
    return crushes, no_damage_speed(speeds, crushes) if len(speeds) == 2 else None


def convention_models(
    model: VehicleModel, impact_speed_kmh: float, convention: SpeedConvention
) -> tuple[VehicleModel | None, list[VehicleModel], list[str]]:
    """The crashes of a one- or two-speed model at a speed where it predicts by a convention
    (:func:`convention_rule`): the model by ``convention`` (Cest moved to the convention's
    crush and both scaling functions times the factor that reaches it; None when that crush is
    none or not reached), the others of the band, and notes of those that could not reach
    their crush. The others: each crush of the conventions with the factor on both, on the
    spring only, on the damper only. One speed: Campbell with the no-damage speeds of
    :meth:`SpeedConvention.no_damage_range` and the one given, and the energy convention. Two
    speeds: Campbell's line through the two tests' crushes, the energy of the nearer test's
    force-crush curve, and the model's own continuations (flat, and those of
    :func:`continued_models`). (None, [], []) where the model predicts by itself."""
    if convention_rule(model, impact_speed_kmh) != "convention":
        return None, [], []
    speeds = identification_speeds(model)
    crushes, b0 = campbell_through_tests(model)
    nearer = int(np.argmin([abs(impact_speed_kmh - s) for s in speeds]))
    at_speed = simulate(model, speeds[nearer])
    # Beyond the higher of two tests the energy needs the force-crush curve past its end,
    # where the crash's last force (the spring's alone, the damper at rest) is no structure's:
    # the model's flat continuation, its own curves, holds the extra energy there instead.
    beyond_curve = len(speeds) == 2 and impact_speed_kmh > speeds[-1]
    energy = (
        None
        if beyond_curve
        else energy_crush(at_speed, model.mass_kg, speeds[nearer], impact_speed_kmh)
    )
    own = []
    if len(speeds) == 1:
        campbell = {
            b: campbell_crush(speeds[0], crushes[0], impact_speed_kmh, b)
            for b in sorted({*convention.no_damage_range(), convention.no_damage_speed_kmh})
        }
        chosen_b0 = convention.no_damage_speed_kmh
    else:
        line = campbell_crush(speeds[0], crushes[0], impact_speed_kmh, b0) if b0 is not None else 0
        campbell = {} if b0 is None else {b0: line}
        chosen_b0 = b0
        own = [model, *continued_models(model, impact_speed_kmh, speeds)]
    targets = {f"Campbell b0 {b:.3g} km/h": crush for b, crush in campbell.items()}
    if energy is not None:
        targets[f"energy of the {speeds[nearer]:g} km/h crash"] = energy
    if convention.name == "campbell":
        chosen = campbell.get(chosen_b0, 0.0)
    else:
        chosen = energy or 0.0
    notes = []
    main = to_crush(model, impact_speed_kmh, chosen) if chosen > 0 else None
    others = list(own)
    for label, target in targets.items():
        for split, groups in SPLITS.items():
            found = to_crush(model, impact_speed_kmh, target, groups) if target > 0 else None
            if found is None:
                where = "spring and the damper" if split == "both" else split
                notes.append(
                    f"{impact_speed_kmh:g} km/h: {label} ({1e3 * target:.0f} mm) is not reached "
                    f"with the speed scaling on the {where} within 1/100 to 100 times: left out "
                    "of the band"
                )
            else:
                others.append(found)
    return main, others, notes


@dataclass(frozen=True)
class TestMisfit:
    """The model against one test: its speed [km/h], and per metric |measured - model| and the
    model's value (NaN where a metric is undefined in either)."""

    impact_speed_kmh: float
    gap: dict[str, float]
    model: dict[str, float]


def misfits(
    model: VehicleModel,
    measured: Sequence[tuple[str, float, np.ndarray]],
    measured_metrics: Sequence[PulseMetrics],
    free_flight_m: float = FREE_FLIGHT_M,
    restraint_m: float = RESTRAINT_M,
) -> list[TestMisfit]:
    """Each test's |measured - model| of every metric, the model simulated at its speed."""
    found = []
    for (_, speed, _), observed in zip(measured, measured_metrics, strict=True):
        model_metrics = pulse_metrics(simulate(model, speed), free_flight_m, restraint_m)
        gap, value = {}, {}
        for name in METRIC_NAMES:
            value[name] = float(getattr(model_metrics, name))
            gap[name] = float(abs(getattr(observed, name) - value[name]))
        found.append(TestMisfit(float(speed), gap, value))
    return found


def misfit_floor(
    tests: Sequence[TestMisfit], impact_speed_kmh: float, predicted: PulseMetrics
) -> dict[str, float]:
    """The band's floor of each metric at a speed: the largest |measured - model| over the
    tests; beyond the tests' speeds (more than ``NODE_TOLERANCE_KMH``) at least the relative
    misfit |measured - model| / |model| at the nearest test speed (the largest of the tests
    there) times |prediction|. 0 for a metric undefined in every test, and without tests."""
    floor = {}
    speeds = np.array([test.impact_speed_kmh for test in tests])
    outside = speeds.size > 0 and not (
        speeds.min() - NODE_TOLERANCE_KMH <= impact_speed_kmh <= speeds.max() + NODE_TOLERANCE_KMH
    )
    end = speeds[np.argmin(np.abs(speeds - impact_speed_kmh))] if outside else None
    nearest = [t for t in tests if t.impact_speed_kmh == end]
    for name in METRIC_NAMES:
        gaps = [t.gap[name] for t in tests if np.isfinite(t.gap[name])]
        reach = max(gaps, default=0.0)
        relative = [
            t.gap[name] / abs(t.model[name])
            for t in nearest
            if np.isfinite(t.gap[name]) and abs(t.model[name]) > 0
        ]
        value = abs(getattr(predicted, name))
        if relative and np.isfinite(value):
            reach = max(reach, max(relative) * value)
        floor[name] = float(reach)
    return floor


def predict(
    model: VehicleModel,
    speeds_kmh: Sequence[float],
    measured: Sequence[tuple[str, float, np.ndarray]] = (),
    free_flight_m: float = FREE_FLIGHT_M,
    restraint_m: float = RESTRAINT_M,
    noise: str = "integrated",
    covariance: np.ndarray | None = None,
    known: Sequence[str] = (),
    level_dof: float = np.inf,
    measured_metrics: Sequence[PulseMetrics] = (),
    convention: SpeedConvention | None = None,
) -> PredictionResult:
    """Predict every metric at each speed, with its 95 % band.

    Parameters
    ----------
    model : VehicleModel
        The identified model (its effects, step and scheme are used).
    speeds_kmh : sequence of float
        Impact speeds [km/h] to predict at.
    measured : sequence of (name, impact speed [km/h], displacement on the model grid)
        The measurements the covariance is estimated from (usually the model's own tests).
        Without them the band has zero width, which the notes say.
    free_flight_m, restraint_m : float
        The OLC's two distances [m].
    noise : {"integrated", "ar1", "white"}
        The covariance estimate (:func:`lpm.analysis.sensitivity.analyse`).
    covariance : numpy.ndarray, optional
        A covariance of every parameter to use instead of estimating one from ``measured``:
        for a design variant, the covariance of the model it was made from (NaN entries are
        taken as 0).
    known : sequence of str
        Parameters whose values are chosen, not estimated (a design's varied parameters):
        their uncertainty is removed from the covariance.
    level_dof : float
        With ``covariance``: the degrees of freedom of its noise level
        (:attr:`lpm.analysis.sensitivity.Statistics.level_dof` of the model it came from);
        the band's quantile is Student's t with them. Estimated from ``measured``, they are
        the estimate's.
    measured_metrics : sequence of PulseMetrics
        The metrics of the ``measured`` tests' pulses (as ``lpm preprocess`` computes them), in
        their order: the band's floor is the model's largest misfit of each (:func:`misfits`).
        Without them there is no floor, which the notes say.
    convention : SpeedConvention, optional
        How a single-speed model predicts at other speeds (default: Campbell, b0 8 km/h).
    """
    convention = convention or SpeedConvention()
    sensitivity = analyse(
        model, () if covariance is not None else measured, speeds_kmh, noise=noise
    )
    names = model.parameter_names
    n_all = len(names)
    stats = sensitivity.statistics
    notes = []
    if covariance is not None:
        covariance = np.nan_to_num(np.asarray(covariance, dtype=float))
        if covariance.shape != (n_all, n_all):
            raise ValueError(f"covariance must be {n_all} x {n_all}, one row per parameter")
        notes.append("the covariance was given (not estimated from the tests)")
    elif stats is None:
        covariance = np.zeros((n_all, n_all))
        notes.append("no measurements: the bands have zero width (no parameter uncertainty)")
    else:
        covariance = np.nan_to_num(stats.covariance)
        level_dof = stats.level_dof
        names, free = model.parameter_names, model.free
        held = [n for n, e, f in zip(names, stats.estimable, free, strict=True) if f and not e]
        if held:
            notes.append("held at their values in the band (no standard error): " + ", ".join(held))
    if known:
        index = [names.index(name) for name in known]
        covariance = covariance.copy()
        covariance[index, :] = 0.0
        covariance[:, index] = 0.0
        notes.append("chosen, without uncertainty: " + ", ".join(known))
    quantile = band_quantile(level_dof)
    node_speeds = sorted({float(speed) for _, speed, _ in measured})
    if len(node_speeds) < 2:
        notes.append(
            "fewer than two test speeds: the bands hold neither Cest's interpolation error nor "
            "the scaling's extrapolation error"
        )
    tested = []
    if measured_metrics:
        tested = misfits(model, measured, measured_metrics, free_flight_m, restraint_m)
    else:
        notes.append("no measured metrics: the bands have no floor from the model's misfit")
    predictions = []
    speeds = identification_speeds(model)
    crushes, b0 = campbell_through_tests(model) if speeds else ([], None)
    described = convention.describe(speeds, b0) if speeds else None
    if described is not None:
        notes.append(described)
    warnings = implausible_line_warnings(speeds, crushes, b0)
    for given, analysis in zip(speeds_kmh, sensitivity.speeds, strict=True):
        speed = float(given)
        by_convention, others, convention_notes = convention_models(model, speed, convention)
        notes += convention_notes
        used = by_convention or model
        rule = convention_rule(model, speed)
        if rule == "convention":
            rule = convention.name if by_convention is not None else "flat"
        if rule == "flat":
            notes.append(
                f"{speed:g} km/h: the convention gives no crush here (not reached, at or below "
                "the no-damage speed, or the energy above two tests' speeds): the model's flat "
                "scaling is used"
            )
        # by a convention, the term of the conventions holds the model's own continuations
        nodes = node_speeds if used is model else ()
        exact = simulate(used, speed)
        t = (
            analysis.trajectories
            if used is model
            else trajectories(used, speed, max(exact.time_s.size, 2))
        )
        gradients = metric_gradients(exact, t, n_all, free_flight_m, restraint_m)
        std = {name: float(np.sqrt(max(g @ covariance @ g, 0.0))) for name, g in gradients.items()}
        metrics = pulse_metrics(exact, free_flight_m, restraint_m)
        predictions.append(
            Prediction(
                speed,
                # the speed as given, not v0 * 3.6 / 3.6 (which may differ in the last digit)
                replace(metrics, impact_speed_kmh=speed),
                std,
                gradients,
                exact,
                model.extrapolation_warning(speed),
                quantile,
                step_errors(used, speed, metrics, free_flight_m, restraint_m),
                cest_errors(used, speed, metrics, nodes, free_flight_m, restraint_m),
                extrapolation_errors(used, speed, metrics, nodes, free_flight_m, restraint_m),
                misfit_floor(tested, speed, metrics),
                metric_changes(others, speed, metrics, free_flight_m, restraint_m),
                rule,
            )
        )
    notes.extend(
        note
        for p in predictions
        if (note := wide_peak_note(p, covariance, model.parameter_names, model.values)) is not None
    )
    notes.extend(below_zero_notes(predictions))
    return PredictionResult(
        model,
        [(name, speed) for name, speed, _ in measured],
        predictions,
        sensitivity,
        notes,
        described,
        [
            (name, float(speed), observed)
            for (name, speed, _), observed in zip(measured, measured_metrics, strict=False)
        ],
        warnings,
    )


def implausible_line_warnings(
    speeds_kmh: Sequence[float], crushes_m: Sequence[float], no_damage_kmh: float | None
) -> list[str]:
    """A warning when Campbell's line through a two-speed model's crushes has no plausible
    no-damage speed (outside ``PLAUSIBLE_NO_DAMAGE_KMH``, or no line: the crush does not grow
    with the speed); none for one or three speeds."""
    if len(speeds_kmh) != 2:
        return []
    tests = " and ".join(
        f"{1e3 * c:.0f} mm at {v:g} km/h" for v, c in zip(speeds_kmh, crushes_m, strict=True)
    )
    if no_damage_kmh is None:
        return [
            f"Campbell's line through the two tests ({tests}) does not exist: the crush does "
            "not grow with the speed; beyond them the model's flat scaling is used"
        ]
    low, high = PLAUSIBLE_NO_DAMAGE_KMH
    if low <= no_damage_kmh <= high:
        return []
    meaning = "the car would crush at rest" if no_damage_kmh < low else "no car's"
    return [
        f"Campbell's line through the two tests ({tests}) has a no-damage speed of "
        f"{no_damage_kmh:.3g} km/h, outside {low:g}-{high:g} km/h ({meaning}): its crushes "
        "beyond the tests are unlikely; the band holds the other conventions"
    ]


def below_zero_notes(predictions: Sequence[Prediction]) -> list[str]:
    """A note for every band that reaches below zero: every metric is non-negative, so the
    band says only that the metric is not determined there; the note says whether the model's
    misfit at the tests (the band's floor) or the linear propagation of the covariance took it
    there."""
    notes = []
    for name in METRIC_NAMES:
        speeds = [p for p in predictions if name in p.std and p.unclipped_low(name) < 0]
        if not speeds:
            continue
        by_misfit = [getattr(p.metrics, name) - p.misfit.get(name, 0.0) < 0 for p in speeds]
        if all(by_misfit):
            cause = "the model's misfit of it at the tests (the band's floor) exceeds it"
        elif any(by_misfit):
            cause = "the model's misfit at the tests or the linear propagation takes it there"
        else:
            cause = "the linear propagation does not hold there"
        notes.append(
            f"the 95 % band of {name} reaches below zero at "
            + ", ".join(
                f"{p.impact_speed_kmh:g} km/h (low {p.unclipped_low(name):.3g})" for p in speeds
            )
            + f": {cause}; the metric is not determined there (the band is cut at 0)"
        )
    return notes


def wide_peak_note(
    prediction: Prediction, covariance: np.ndarray, names: Sequence[str], values: np.ndarray
) -> str | None:
    """Why the peak deceleration's band is wide, when its half width exceeds
    ``WIDE_PEAK_SHARE`` of the peak: where the peak lies, and the parameter whose value, were
    it known, would narrow the band most (the variance given it, g^T C g - (C g)_k^2 / C_kk)."""
    name = "peak_deceleration_g"
    peak = getattr(prediction.metrics, name)
    half = prediction.high(name) - peak
    if not half > WIDE_PEAK_SHARE * abs(peak):
        return None
    g = prediction.gradients[name]
    spread = covariance @ g
    diagonal = np.diag(covariance)
    known_gain = np.where(diagonal > 0, spread**2 / np.where(diagonal > 0, diagonal, 1.0), 0.0)
    top = int(np.argmax(known_gain))
    rest = max(float(g @ spread) - known_gain[top], 0.0)
    narrowed = prediction.reach_above(name, np.sqrt(rest))
    i = prediction.pulse.peak_index
    where = (
        "at the impact instant (the damper's force at zero crush)"
        if i == 0
        else f"at {1e3 * prediction.pulse.time_s[i]:.1f} ms"
    )
    return (
        f"peak deceleration at {prediction.impact_speed_kmh:g} km/h: band +-"
        f"{100 * half / peak:.0f} % of the peak, which lies {where}; with {names[top]} known "
        f"(standard error {100 * np.sqrt(diagonal[top]) / abs(values[top]):.0f} % of its value)"
        f" it would be +-{100 * narrowed / peak:.0f} %"
    )
