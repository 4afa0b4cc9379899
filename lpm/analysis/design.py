"""Design by optimisation: the parameters of a variant that minimise the peak deceleration or
the occupant load criterion under a limit on the maximum crush.

Ipopt (through CasADi) on the smooth model with exact derivatives. The decision variables are
the parameters in ``vary``, scaled to [0, 1] by their bounds, and the epigraph variable s [g]:
minimise s subject to the deceleration at every step of every given speed being at most s (the
exact epigraph of the peak, one constraint per step), the displacement at every step being at
most the crush limit (again one constraint per step), the car stopping within the horizon (its
velocity at most 0 at a stop time, a variable), and the physics constraints among the varied
parameters (p1 <= p2, p3 <= p4, a non-decreasing spring). For the OLC, s is the
occupant's deceleration [g] and every step's occupant position is constrained instead, the
free-flight time t1 of each speed being a variable too. A peak cap G adds the deceleration at
every step of every speed at most G. When the base model breaks a limit, a feasibility phase
first minimises the largest relative excess over the limits, and the optimisation starts from
the point it finds; only when it finds none is the design refused. The design is then
simulated exactly, as ``lpm simulate`` runs it, and the report says when the exact model
breaks a limit (crush or peak) the smooth one met.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from lpm.errors import LpmInputError
from lpm.fit.problem import MONOTONE_SPRING, PAPER_CONSTRAINTS
from lpm.model.dynamics import simulator
from lpm.model.parameters import N_PARAMETERS
from lpm.model.simulate import simulate
from lpm.model.variant import Change, model_with_values
from lpm.model.vehicle import VehicleModel
from lpm.signal.metrics import (
    FREE_FLIGHT_M,
    METRIC_LABELS,
    RESTRAINT_M,
    PulseMetrics,
    free_flight_time,
    pulse_metrics,
)
from lpm.signal.pulse import Pulse
from lpm.units import STANDARD_GRAVITY

DESIGN_SMOOTHING_M = 1e-4  # smoothing width of the design model [m]
DURATION_MARGIN = 1.5  # the smooth crash is simulated this many times the base crash's length
CRUSH_TOLERANCE_M = 1e-4  # the exact design may exceed the limit by this before it is reported
PEAK_TOLERANCE_G = 0.05  # likewise for the peak cap and the OLC cap [g]
RESTITUTION_TOLERANCE = 1e-3  # likewise for the restitution cap [-]
# A metric the design does not optimise or bound is reported worse when it rises by more than
# this fraction of its base value: ten times the exact model's disagreement with the smooth
# optimum (docs: decisions), so a warning is a change of the design, not of the model's form.
WORSE_FRACTION = 0.01
OBJECTIVES = ("peak", "olc")
# The feasibility phase stops this far inside the limits (relative): the optimisation's start.
FEASIBILITY_MARGIN = 0.01


@dataclass
class DesignResult:
    """What :func:`design` found."""

    base: VehicleModel
    variant: VehicleModel
    speeds_kmh: list[float]
    max_crush_m: float
    objective: str
    changes: list[Change]
    before: list[PulseMetrics]
    after: list[PulseMetrics]
    pulses_before: list[Pulse]
    pulses_after: list[Pulse]
    smooth_objective_g: float
    status: str
    converged: bool
    iterations: int
    seconds: float
    max_peak_g: float | None = None
    max_restitution: float | None = None
    max_olc_g: float | None = None
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def crush_violated(self) -> list[float]:
        """Speeds at which the exact design exceeds the crush limit, or never stops (its
        maximum crush is not defined)."""
        return [
            speed
            for speed, m in zip(self.speeds_kmh, self.after, strict=True)
            if not m.max_crush_m <= self.max_crush_m + CRUSH_TOLERANCE_M
        ]

    def violated(self, metric: str) -> list[float]:
        """Speeds at which the exact design exceeds the cap on ``metric`` (one of
        ``CAPS``' metrics) by more than its tolerance (none without a cap)."""
        field_name, tolerance = CAPS[metric]
        limit = getattr(self, field_name)
        if limit is None:
            return []
        return [
            speed
            for speed, m in zip(self.speeds_kmh, self.after, strict=True)
            if getattr(m, metric) > limit + tolerance
        ]

    @property
    def peak_violated(self) -> list[float]:
        """Speeds at which the exact design exceeds the peak cap (none without one)."""
        return self.violated("peak_deceleration_g")

    def to_dict(self) -> dict:
        """The content of design.json."""

        def at_speeds(metrics: list[PulseMetrics]) -> list[dict]:
            return [m.to_dict() for m in metrics]

        return {
            "objective": self.objective,
            "speeds_kmh": self.speeds_kmh,
            "max_crush_m": self.max_crush_m,
            "max_peak_g": self.max_peak_g,
            "max_restitution": self.max_restitution,
            "max_olc_g": self.max_olc_g,
            "vary": [c.name for c in self.changes],
            "before": {"metrics": at_speeds(self.before)},
            "after": {
                "metrics": at_speeds(self.after),
                "parameters_changed": [c.to_dict() for c in self.changes],
                f"smooth_{self.objective}_g": self.smooth_objective_g,
            },
            "ipopt_status": self.status,
            "converged": self.converged,
            "iterations": self.iterations,
            "seconds": self.seconds,
            "exact_crush_violated_at_kmh": self.crush_violated,
            "exact_peak_violated_at_kmh": self.peak_violated,
            "exact_restitution_violated_at_kmh": self.violated("restitution"),
            "exact_olc_violated_at_kmh": self.violated("olc_g"),
            "tolerance": {
                "crush_m": CRUSH_TOLERANCE_M,
                "peak_g": PEAK_TOLERANCE_G,
                "olc_g": PEAK_TOLERANCE_G,
                "restitution": RESTITUTION_TOLERANCE,
                "smoothing_m": DESIGN_SMOOTHING_M,
                "worse_fraction": WORSE_FRACTION,
            },
            "notes": self.notes,
            "warnings": self.warnings,
        }


# The metrics a design may cap: the DesignResult field of the cap, the exact model's tolerance.
CAPS = {
    "peak_deceleration_g": ("max_peak_g", PEAK_TOLERANCE_G),
    "restitution": ("max_restitution", RESTITUTION_TOLERANCE),
    "olc_g": ("max_olc_g", PEAK_TOLERANCE_G),
}
# The metrics a design can make worse while it lowers another: the option that bounds each
# and the DesignResult field of its cap (the rebound speed is the restitution times v0).
SIDE_EFFECTS = {
    "peak_deceleration_g": ("--max-peak", "max_peak_g"),
    "olc_g": ("--max-olc", "max_olc_g"),
    "restitution": ("--max-restitution", "max_restitution"),
    "rebound_speed_kmh": ("--max-restitution", "max_restitution"),
}


def worse_metrics(result: DesignResult) -> list[str]:
    """One warning per metric the design neither minimises nor caps that rose at a speed by
    more than ``WORSE_FRACTION`` of its base value, naming the option that bounds it."""
    minimised = "olc_g" if result.objective == "olc" else "peak_deceleration_g"
    found = []
    for metric, (option, cap) in SIDE_EFFECTS.items():
        if metric == minimised or getattr(result, cap) is not None:
            continue
        rises = [
            (speed, getattr(b, metric), getattr(a, metric))
            for speed, b, a in zip(result.speeds_kmh, result.before, result.after, strict=True)
            if getattr(a, metric) > getattr(b, metric) * (1 + WORSE_FRACTION) + 1e-12
        ]
        if rises:
            words, unit = METRIC_LABELS[metric].removesuffix("]").split(" [")
            unit = "" if unit == "-" else f" {unit}"
            found.append(
                f"the design makes the {words} worse, which it does not optimise: "
                + ", ".join(f"{b:.4g} -> {a:.4g}{unit} at {v:g} km/h" for v, b, a in rises)
                + f" (bound it with {option})"
            )
    return found


# Ipopt's verdicts that no point meets the constraints: there is no design to write.
INFEASIBLE_STATUSES = ("Infeasible_Problem_Detected", "Restoration_Failed")


def design(
    model: VehicleModel,
    speeds_kmh: Sequence[float],
    vary: Sequence[str],
    max_crush_m: float,
    objective: str = "peak",
    max_iterations: int = 300,
    free_flight_m: float = FREE_FLIGHT_M,
    restraint_m: float = RESTRAINT_M,
    max_peak_g: float | None = None,
    max_restitution: float | None = None,
    max_olc_g: float | None = None,
) -> DesignResult:
    """Find the values of ``vary`` that minimise the largest peak deceleration (``"peak"``) or
    the largest occupant load criterion (``"olc"``, with its two distances) over
    ``speeds_kmh``, with the crush at every speed at most ``max_crush_m`` and, with
    ``max_peak_g``, the deceleration at every step at most that [g]; with
    ``max_restitution``, the rebound speed at most that fraction of the impact speed (the
    velocity at every step at least -max_restitution v0); with ``max_olc_g`` (for the peak),
    the OLC at most that [g] (the occupant decelerated at that level stays within its
    distances). ``warnings`` name each metric neither minimised nor capped that got worse.

    Raises
    ------
    LpmInputError
        For an unknown or fixed parameter in ``vary``, an objective other than ``peak`` or
        ``olc``, a cap that is not positive, or an OLC cap on the OLC's minimisation; and
        when the feasibility phase finds no values of ``vary`` that meet the limits: there is
        no design to report (the message says how close it came). When Ipopt's optimisation,
        from a start within the limits, ends at a point of local infeasibility, the design is
        that start (noted; not converged).
    """
    if objective not in OBJECTIVES:
        raise LpmInputError("--minimize", f"{objective!r} is not offered (peak or olc)")
    for option, cap in (
        ("--max-peak", max_peak_g),
        ("--max-restitution", max_restitution),
        ("--max-olc", max_olc_g),
    ):
        if cap is not None and not (np.isfinite(cap) and cap > 0):
            raise LpmInputError(option, f"{cap!r} is not a positive limit")
    if max_olc_g is not None and objective == "olc":
        raise LpmInputError("--max-olc", "caps the OLC that --minimize olc minimises: drop one")
    names = model.parameter_names
    for name in vary:
        if name not in names:
            raise LpmInputError(f"--vary {name}", f"no such parameter; the model's are {names}")
    if len(set(vary)) != len(vary):
        raise LpmInputError("--vary", "a parameter is named twice")
    started = time.perf_counter()
    index = [names.index(n) for n in vary]
    lower, upper = model.lower[index], model.upper[index]
    span = upper - lower
    for name, width in zip(vary, span, strict=True):
        if not width > 0:
            raise LpmInputError(f"--vary {name}", "its bounds leave no room to vary it")
    z = ca.MX.sym("z", len(index))
    s = ca.MX.sym("s")
    values = ca.MX(model.values)
    for j, i in enumerate(index):
        values[i] = lower[j] + span[j] * z[j]
    theta, p = values[:N_PARAMETERS], values[N_PARAMETERS:]
    before_pulses = [simulate(model, v) for v in speeds_kmh]
    before = [pulse_metrics(pulse, free_flight_m, restraint_m) for pulse in before_pulses]
    n_speeds = len(speeds_kmh)
    occupant_rows = objective == "olc" or max_olc_g is not None
    t1 = ca.MX.sym("t1", n_speeds if occupant_rows else 0)
    t_stop = ca.MX.sym("t_stop", n_speeds)
    # Rows that must be <= 0: the limits (relative to the limit, for the feasibility phase),
    # the stop conditions, the objective's epigraph rows; and the OLC's equalities.
    excess, stops, epigraph, equalities = [], [], [], []
    horizons_s = []
    for k, (speed, pulse) in enumerate(zip(speeds_kmh, before_pulses, strict=True)):
        n_steps = int(DURATION_MARGIN * pulse.time_s.size) + 2
        sim = simulator(n_steps, model.effects, "smooth", model.integrator)
        x, v, a = sim(theta, p, *model.crash_inputs(speed), DESIGN_SMOOTHING_M)
        x, v, a = x.T, v.T, a.T
        time_s = np.arange(n_steps) * model.dt_s
        horizons_s.append(float(time_s[-1]))
        excess.append((x - max_crush_m) / max_crush_m)
        if max_peak_g is not None:
            excess.append((-a / STANDARD_GRAVITY - max_peak_g) / max_peak_g)
        v0 = speed / 3.6
        if max_restitution is not None:
            excess.append((-v / v0 - max_restitution) / max_restitution)
        # The crush limit holds over the horizon only if the car has stopped within it (a
        # softer design would crush on): its velocity is at most 0 at some time t_stop of the
        # horizon. (Not at the horizon's end: after x returns to 0 the smooth model swings on,
        # unlike the exact crash, which ends there, and its last velocity may be either sign.)
        stops.append(ca.dot(_hats(t_stop[k], time_s, model.dt_s), v))
        if objective == "peak":
            epigraph.append(-a / STANDARD_GRAVITY - s)
        if not occupant_rows:
            continue
        # OLC: the occupant flies freely until it is free_flight_m ahead of the vehicle (t1,
        # on the linear interpolation of the samples), then decelerates at s [g]; s is the OLC
        # when it is the least deceleration that keeps the occupant within a further
        # restraint_m of the vehicle at every step (and the OLC is at most a cap G when the
        # occupant decelerated at G stays within it).
        ahead = v0 * time_s - x
        equalities.append(ca.dot(_hats(t1[k], time_s, model.dt_s), ahead) - free_flight_m)
        late = ca.fmax(time_s - t1[k], 0)
        room = free_flight_m + restraint_m
        if objective == "olc":
            occupant = v0 * time_s - 0.5 * s * STANDARD_GRAVITY * late**2
            epigraph.append(occupant - x - room)
        else:
            occupant = v0 * time_s - 0.5 * max_olc_g * STANDARD_GRAVITY * late**2
            excess.append((occupant - x - room) / room)
    physics = [
        values[names.index(low)] - values[names.index(high)]
        for low, high in PAPER_CONSTRAINTS + MONOTONE_SPRING
        if low in vary or high in vary
    ]
    excess_rows = ca.vertcat(*excess)
    fixed_rows = ca.vertcat(*stops, *physics)
    # The limits' rows depend on the free-flight times t1 too under an OLC cap.
    largest_excess = ca.Function("largest_excess", [z, t1], [ca.mmax(excess_rows)])
    n_t1 = n_speeds if occupant_rows else 0
    longest = max(horizons_s)
    box_z = (np.zeros(len(index)), np.ones(len(index)))
    box_t1 = (np.full(n_t1, model.dt_s), np.full(n_t1, longest))
    box_stop = (np.zeros(n_speeds), np.array(horizons_s))
    start_z = np.clip((model.values[index] - lower) / span, 0.0, 1.0)
    start_pulses = before_pulses
    start_t1 = [free_flight_time(q, free_flight_m) for q in before_pulses][:n_t1]
    feasibility_note = None
    if float(largest_excess(start_z, start_t1)) > 0:
        # Feasibility phase: the start breaks a limit. Minimise the largest relative excess r
        # over the limits (down to FEASIBILITY_MARGIN inside them), then optimise from there.
        r = ca.MX.sym("r")
        rows = ca.vertcat(excess_rows - r, fixed_rows)
        found, stats = _solve(
            {"x": ca.vertcat(z, t1, t_stop, r), "f": r, "g": ca.vertcat(rows, *equalities)},
            np.concatenate(
                [
                    start_z,
                    start_t1,
                    _stop_starts(before, horizons_s, model.dt_s),
                    [float(largest_excess(start_z, start_t1))],  # the start meets every row
                ]
            ),
            (
                np.concatenate([box_z[0], box_t1[0], box_stop[0], [-FEASIBILITY_MARGIN]]),
                np.concatenate([box_z[1], box_t1[1], box_stop[1], [np.inf]]),
            ),
            rows.numel(),
            len(equalities),
            max_iterations,
        )
        status = str(stats["return_status"])
        closest_z = np.clip(found[: len(index)], 0.0, 1.0)
        closest_t1 = found[len(index) : len(index) + n_t1]
        if not float(largest_excess(closest_z, closest_t1)) <= 0:
            caps = {
                "peak_deceleration_g": max_peak_g,
                "restitution": max_restitution,
                "olc_g": max_olc_g,
            }
            reason = _unreachable(
                model, index, vary, closest_z, speeds_kmh, max_crush_m, caps, status,
                free_flight_m, restraint_m,
            )  # fmt: skip
            raise LpmInputError("--vary", reason)
        start_z = closest_z
        start_model = model.with_values(_values_at(model, index, start_z))
        start_pulses = [simulate(start_model, v) for v in speeds_kmh]
        feasibility_note = (
            f"the base model breaks a limit: a feasibility phase (Ipopt: {status}) found "
            f"{_named(vary, lower + span * start_z)} within the limits, where the optimisation "
            "started"
        )
    start_metrics = [pulse_metrics(q, free_flight_m, restraint_m) for q in start_pulses]
    start_s = max(m.olc_g if objective == "olc" else m.peak_deceleration_g for m in start_metrics)
    start_t1 = [free_flight_time(q, free_flight_m) for q in start_pulses][:n_t1]
    inequality = ca.vertcat(excess_rows, fixed_rows, *epigraph)
    found, stats = _solve(
        {"x": ca.vertcat(z, s, t1, t_stop), "f": s, "g": ca.vertcat(inequality, *equalities)},
        np.concatenate(
            [start_z, [start_s], start_t1, _stop_starts(start_metrics, horizons_s, model.dt_s)]
        ),
        (
            np.concatenate([box_z[0], [0.0], box_t1[0], box_stop[0]]),
            np.concatenate([box_z[1], [np.inf], box_t1[1], box_stop[1]]),
        ),
        inequality.numel(),
        len(equalities),
        max_iterations,
    )
    status = str(stats["return_status"])
    if status in INFEASIBLE_STATUSES:
        # From a start within the limits: that start is the design Ipopt could vouch for.
        found[: len(index)] = start_z
        found[len(index)] = start_s
    # Ipopt may end a hair outside a bound (its bound relaxation): back onto the box.
    chosen = _values_at(model, index, np.clip(found[: len(index)], 0.0, 1.0))
    smooth_objective_g = float(found[len(index)])
    variant = model_with_values(model, chosen, "lpm design", f"{model.name} design")
    changes = [
        Change(n, float(model.values[i]), float(chosen[i]), "designed")
        for n, i in zip(vary, index, strict=True)
    ]
    after_pulses = [simulate(variant, v) for v in speeds_kmh]
    result = DesignResult(
        base=model,
        variant=variant,
        speeds_kmh=[float(v) for v in speeds_kmh],
        max_crush_m=float(max_crush_m),
        objective=objective,
        changes=changes,
        before=before,
        after=[pulse_metrics(pulse, free_flight_m, restraint_m) for pulse in after_pulses],
        pulses_before=before_pulses,
        pulses_after=after_pulses,
        smooth_objective_g=smooth_objective_g,
        status=status,
        converged=bool(stats["success"]),
        iterations=int(stats["iter_count"]),
        seconds=time.perf_counter() - started,
        max_peak_g=None if max_peak_g is None else float(max_peak_g),
        max_restitution=None if max_restitution is None else float(max_restitution),
        max_olc_g=None if max_olc_g is None else float(max_olc_g),
    )
    base_crush = max(m.max_crush_m for m in result.before)
    if base_crush > max_crush_m:
        result.notes.append(
            f"the base model already crushes {base_crush:.4g} m, beyond the limit {max_crush_m:g} m"
        )
    base_peak = max(m.peak_deceleration_g for m in result.before)
    if max_peak_g is not None and base_peak > max_peak_g:
        result.notes.append(
            f"the base model's peak deceleration is already {base_peak:.4g} g, beyond the cap "
            f"{max_peak_g:g} g"
        )
    if feasibility_note is not None:
        result.notes.append(feasibility_note)
    if status in INFEASIBLE_STATUSES:
        result.notes.append(
            f"Ipopt ended at a point of local infeasibility ({status}) from a start within the "
            "limits: the design is that start"
        )
    if result.crush_violated:
        result.notes.append(
            "the exact model exceeds the crush limit the smooth one met at "
            + ", ".join(f"{v:g}" for v in result.crush_violated)
            + " km/h"
        )
    for metric, (field_name, _) in CAPS.items():
        if result.violated(metric):
            result.notes.append(
                f"the exact model exceeds the cap {getattr(result, field_name):g} on the "
                f"{METRIC_LABELS[metric]} the smooth one met at "
                + ", ".join(f"{v:g}" for v in result.violated(metric))
                + " km/h"
            )
    result.warnings += worse_metrics(result)
    result.warnings += [
        f"{v:g} km/h, the design: {w}"
        for v, m in zip(result.speeds_kmh, result.after, strict=True)
        for w in m.warnings
    ]
    at_impact = [
        v for v, pulse in zip(speeds_kmh, after_pulses, strict=True) if pulse.peak_index == 0
    ]
    if at_impact and (objective == "peak" or max_peak_g is not None):
        result.notes.append(
            "the designed peak deceleration is at the impact instant at "
            + ", ".join(f"{v:g}" for v in at_impact)
            + " km/h (the damper's force at zero crush): the first step's value, so the peak "
            "optimised there depends on the model's step"
        )
    if not result.converged:
        result.notes.append(f"Ipopt did not converge ({result.status})")
    return result


def _hats(t: ca.MX, time_s: np.ndarray, dt_s: float) -> ca.MX:
    """Weights that interpolate a sampled series linearly at the time ``t`` [s]."""
    return ca.fmax(0, 1 - ca.fabs(t - time_s) / dt_s)


def _stop_starts(
    metrics: Sequence[PulseMetrics], horizons_s: Sequence[float], dt_s: float
) -> np.ndarray:
    """Starts of the stop times [s]: a step after each crash's maximum crush (in its horizon)."""
    return np.array(
        [
            min(m.time_of_max_crush_s + dt_s, h) if np.isfinite(m.time_of_max_crush_s) else h
            for m, h in zip(metrics, horizons_s, strict=True)
        ]
    )


def _values_at(model: VehicleModel, index: Sequence[int], z: np.ndarray) -> np.ndarray:
    """The model's parameter vector with the varied ones at their scaled values ``z``."""
    values = model.values.copy()
    values[index] = model.lower[index] + (model.upper[index] - model.lower[index]) * z
    return values


def _named(names: Sequence[str], values: Sequence[float]) -> str:
    """``name = value`` pairs, comma separated."""
    return ", ".join(f"{n} = {v:.4g}" for n, v in zip(names, values, strict=True))


def _solve(
    nlp: dict,
    start: np.ndarray,
    box: tuple[np.ndarray, np.ndarray],
    n_inequalities: int,
    n_equalities: int,
    max_iterations: int,
) -> tuple[np.ndarray, dict]:
    """Solve ``nlp`` (its first ``n_inequalities`` rows <= 0, the rest = 0) with Ipopt from
    ``start`` within ``box``: the solution and Ipopt's statistics."""
    solver = ca.nlpsol(
        "design",
        "ipopt",
        nlp,
        {
            "print_time": False,
            "ipopt": {
                "print_level": 0,
                "sb": "yes",
                "max_iter": max_iterations,
                "hessian_approximation": "limited-memory",
                "tol": 1e-8,
            },
        },
    )
    solution = solver(
        x0=start,
        lbx=box[0],
        ubx=box[1],
        lbg=np.concatenate([np.full(n_inequalities, -np.inf), np.zeros(n_equalities)]),
        ubg=np.zeros(n_inequalities + n_equalities),
    )
    return np.asarray(solution["x"]).ravel(), solver.stats()


def _unreachable(
    model: VehicleModel,
    index: Sequence[int],
    vary: Sequence[str],
    closest_z: np.ndarray,
    speeds_kmh: Sequence[float],
    max_crush_m: float,
    caps: dict[str, float | None],
    status: str,
    free_flight_m: float,
    restraint_m: float,
) -> str:
    """The one line refusing a design whose feasibility phase found no point within the
    limits: the limits, and how close it came (the exact crash at its closest point)."""
    closest = model.with_values(_values_at(model, index, closest_z))
    metrics = [pulse_metrics(simulate(closest, v), free_flight_m, restraint_m) for v in speeds_kmh]
    limits = [f"--max-crush {max_crush_m:g} m"]
    reached = [f"the largest crush {max(m.max_crush_m for m in metrics):.4g} m"]
    options = {"peak_deceleration_g": "--max-peak", "restitution": "--max-restitution",
               "olc_g": "--max-olc"}  # fmt: skip
    for metric, cap in caps.items():
        if cap is not None:
            limits.append(f"{options[metric]} {cap:g}")
            largest = max(getattr(m, metric) for m in metrics)
            reached.append(f"{METRIC_LABELS[metric]} {largest:.4g}")
    limits, reached = " and ".join(limits), " and ".join(reached)
    return (
        f"no values of {', '.join(vary)} within their bounds meet {limits} at "
        f"{', '.join(f'{v:g}' for v in speeds_kmh)} km/h: the feasibility search (Ipopt: "
        f"{status}) came closest at {_named(vary, closest.values[list(index)])}, {reached}; "
        "vary more parameters or relax a limit"
    )
