"""Design by optimisation: the parameters of a variant that minimise the peak deceleration or
the occupant load criterion under a limit on the maximum crush.

Ipopt (through CasADi) on the smooth model with exact derivatives. The decision variables are
the parameters in ``vary``, scaled to [0, 1] by their bounds, and the epigraph variable s [g]:
minimise s subject to the deceleration at every step of every given speed being at most s (the
exact epigraph of the peak, one constraint per step), the displacement at every step being at
most the crush limit (again one constraint per step), and the physics constraints among the
varied parameters (p1 <= p2, p3 <= p4, a non-decreasing spring). For the OLC, s is the
occupant's deceleration [g] and every step's occupant position is constrained instead, the
free-flight time t1 of each speed being a variable too. A peak cap G adds the deceleration at
every step of every speed at most G (for the OLC; for the peak it bounds s). The design is
then simulated exactly, as ``lpm simulate`` runs it, and the report says when the exact model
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
PEAK_TOLERANCE_G = 0.05  # likewise for the peak cap [g]
OBJECTIVES = ("peak", "olc")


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
    notes: list[str] = field(default_factory=list)

    @property
    def crush_violated(self) -> list[float]:
        """Speeds at which the exact design exceeds the crush limit, or never stops (its
        maximum crush is not defined)."""
        return [
            speed
            for speed, m in zip(self.speeds_kmh, self.after, strict=True)
            if not m.max_crush_m <= self.max_crush_m + CRUSH_TOLERANCE_M
        ]

    @property
    def peak_violated(self) -> list[float]:
        """Speeds at which the exact design exceeds the peak cap (none without one)."""
        if self.max_peak_g is None:
            return []
        return [
            speed
            for speed, m in zip(self.speeds_kmh, self.after, strict=True)
            if m.peak_deceleration_g > self.max_peak_g + PEAK_TOLERANCE_G
        ]

    def to_dict(self) -> dict:
        """The content of design.json."""

        def at_speeds(metrics: list[PulseMetrics]) -> list[dict]:
            return [m.to_dict() for m in metrics]

        return {
            "objective": self.objective,
            "speeds_kmh": self.speeds_kmh,
            "max_crush_m": self.max_crush_m,
            "max_peak_g": self.max_peak_g,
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
            "tolerance": {
                "crush_m": CRUSH_TOLERANCE_M,
                "peak_g": PEAK_TOLERANCE_G,
                "smoothing_m": DESIGN_SMOOTHING_M,
            },
            "notes": self.notes,
        }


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
) -> DesignResult:
    """Find the values of ``vary`` that minimise the largest peak deceleration (``"peak"``) or
    the largest occupant load criterion (``"olc"``, with its two distances) over
    ``speeds_kmh``, with the crush at every speed at most ``max_crush_m`` and, with
    ``max_peak_g``, the deceleration at every step at most that [g].

    Raises
    ------
    LpmInputError
        For an unknown or fixed parameter in ``vary``, an objective other than ``peak`` or
        ``olc``, or a peak cap that is not positive; and when Ipopt finds no values of
        ``vary`` that meet the limits (``Infeasible_Problem_Detected``, ``Restoration_Failed``):
        there is no design to report.
    """
    if objective not in OBJECTIVES:
        raise LpmInputError("--minimize", f"{objective!r} is not offered (peak or olc)")
    if max_peak_g is not None and not max_peak_g > 0:
        raise LpmInputError("--max-peak", f"{max_peak_g!r} is not a positive deceleration [g]")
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
    t1 = ca.MX.sym("t1", len(speeds_kmh) if objective == "olc" else 0)
    inequalities, equalities = [], []
    start_t1 = []
    for k, (speed, pulse) in enumerate(zip(speeds_kmh, before_pulses, strict=True)):
        n_steps = int(DURATION_MARGIN * pulse.time_s.size) + 2
        sim = simulator(n_steps, model.effects, "smooth", model.integrator)
        x, v, a = sim(theta, p, *model.crash_inputs(speed), DESIGN_SMOOTHING_M)
        x, a = x.T, a.T
        inequalities.append(x - max_crush_m)
        # The crush limit holds over the horizon only if the car has stopped within it: at the
        # last step it no longer moves into the barrier (a softer design would crush on).
        inequalities.append(v[-1])
        if max_peak_g is not None and objective == "olc":
            inequalities.append(-a / STANDARD_GRAVITY - max_peak_g)
        if objective == "peak":
            inequalities.append(-a / STANDARD_GRAVITY - s)
            continue
        # OLC: the occupant flies freely until it is free_flight_m ahead of the vehicle (t1,
        # on the linear interpolation of the samples), then decelerates at s [g]; s is the OLC
        # when it is the least deceleration that keeps the occupant within a further
        # restraint_m of the vehicle at every step.
        time_s = np.arange(n_steps) * model.dt_s
        v0 = speed / 3.6
        ahead = v0 * time_s - x
        hats = ca.fmax(0, 1 - ca.fabs(t1[k] - time_s) / model.dt_s)
        equalities.append(ca.dot(hats, ahead) - free_flight_m)
        late = ca.fmax(time_s - t1[k], 0)
        occupant = v0 * time_s - 0.5 * s * STANDARD_GRAVITY * late**2
        inequalities.append(occupant - x - (free_flight_m + restraint_m))
        start_t1.append(free_flight_time(pulse, free_flight_m))
    physics = [
        values[names.index(low)] - values[names.index(high)]
        for low, high in PAPER_CONSTRAINTS + MONOTONE_SPRING
        if low in vary or high in vary
    ]
    inequality = ca.vertcat(*inequalities, *physics)
    g = ca.vertcat(inequality, *equalities)
    nlp = {"x": ca.vertcat(z, s, t1), "f": s, "g": g}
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
    start_z = np.clip((model.values[index] - lower) / span, 0.0, 1.0)
    start_s = max(
        getattr(m, f"{objective}_g" if objective == "olc" else "peak_deceleration_g")
        for m in before
    )
    longest = max(pulse.time_s[-1] for pulse in before_pulses) * DURATION_MARGIN
    n_in, n_eq = inequality.numel(), len(equalities)
    solution = solver(
        x0=np.concatenate([start_z, [start_s], start_t1]),
        lbx=np.concatenate([np.zeros(len(index)), [0.0], np.full(len(start_t1), model.dt_s)]),
        ubx=np.concatenate(
            [
                np.ones(len(index)),
                [np.inf if max_peak_g is None or objective == "olc" else max_peak_g],
                np.full(len(start_t1), longest),
            ]
        ),
        lbg=np.concatenate([np.full(n_in, -np.inf), np.zeros(n_eq)]),
        ubg=np.zeros(n_in + n_eq),
    )
    stats = solver.stats()
    if stats["return_status"] in INFEASIBLE_STATUSES:
        limits = f"--max-crush {max_crush_m:g} m" + (
            f" and --max-peak {max_peak_g:g} g" if max_peak_g is not None else ""
        )
        raise LpmInputError(
            "--vary",
            f"Ipopt found no values of {', '.join(vary)} within their bounds that meet {limits} at "
            f"{', '.join(f'{v:g}' for v in speeds_kmh)} km/h (Ipopt: {stats['return_status']}); "
            "vary more parameters or relax a limit",
        )
    found = np.asarray(solution["x"]).ravel()
    chosen = model.values.copy()
    # Ipopt may end a hair outside a bound (its bound relaxation): back onto the box.
    chosen[index] = lower + span * np.clip(found[: len(index)], 0.0, 1.0)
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
        status=str(stats["return_status"]),
        converged=bool(stats["success"]),
        iterations=int(stats["iter_count"]),
        seconds=time.perf_counter() - started,
        max_peak_g=None if max_peak_g is None else float(max_peak_g),
    )
    base_crush = max(m.max_crush_m for m in result.before)
    if base_crush > max_crush_m:
        result.notes.append(
            f"the base model already crushes {base_crush:.4g} m, beyond the limit {max_crush_m:g} m"
        )
    if result.crush_violated:
        result.notes.append(
            "the exact model exceeds the crush limit the smooth one met at "
            + ", ".join(f"{v:g}" for v in result.crush_violated)
            + " km/h"
        )
    if result.peak_violated:
        result.notes.append(
            f"the exact model exceeds the peak cap {max_peak_g:g} g the smooth one met at "
            + ", ".join(f"{v:g}" for v in result.peak_violated)
            + " km/h"
        )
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
