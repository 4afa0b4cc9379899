"""Pulse metrics: the numbers an engineer asks of a crash pulse, measured or simulated.

Every metric is a function of the pulse alone (time, velocity and displacement from impact), so
a measured pulse (``lpm preprocess``) and a simulated one (``lpm simulate``) are described by
the same code. After the end of the record the vehicle is taken to move on at its last velocity
(a barrier crash cropped where the vehicle leaves the barrier has no force after it); the
occupant load criterion may need that extension when the occupant has not caught up with the
vehicle within the record.

A pulse in which the velocity never falls to 0 (the car is still moving into the barrier when it
ends) has no maximum crush: the crush, its time, the ESW, the rebound speed, the restitution and
the delta-v are then undefined (NaN, written as null), and so is an OLC that needs the record's
continuation; :attr:`PulseMetrics.warnings` says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lpm.signal.pulse import Pulse, velocity_crossing
from lpm.signal.sanity import implausible_metrics
from lpm.units import STANDARD_GRAVITY

METRIC_NAMES = (
    "max_crush_m",
    "time_of_max_crush_s",
    "peak_deceleration_g",
    "impact_speed_kmh",
    "rebound_speed_kmh",
    "delta_v_kmh",
    "restitution",
    "esw_g",
    "olc_g",
)
METRIC_LABELS = {
    "max_crush_m": "maximum crush [mm]",
    "time_of_max_crush_s": "time of maximum crush [ms]",
    "peak_deceleration_g": "peak deceleration [g]",
    "impact_speed_kmh": "impact speed [km/h]",
    "rebound_speed_kmh": "rebound speed [km/h]",
    "delta_v_kmh": "delta-v [km/h]",
    "restitution": "coefficient of restitution [-]",
    "esw_g": "equivalent square wave [g]",
    "olc_g": "occupant load criterion [g]",
}
# What a metric (held in SI units) is multiplied by to be shown in its label's unit.
METRIC_SCALES = {"max_crush_m": 1e3, "time_of_max_crush_s": 1e3}
FREE_FLIGHT_M = 0.065  # Kuebler et al.: occupant's free flight relative to the vehicle
RESTRAINT_M = 0.235  # and the further travel in which the restraint brings it to vehicle speed


@dataclass(frozen=True)
class PulseMetrics:
    """The metrics of one pulse (field names as written to ``<test>.json`` and ``FILE.json``).

    Attributes
    ----------
    max_crush_m : float
        Maximum dynamic crush C [m].
    time_of_max_crush_s : float
        Time of the maximum crush [s] (velocity's interpolated zero crossing).
    peak_deceleration_g : float
        Largest deceleration [g].
    impact_speed_kmh : float
        Speed at impact [km/h].
    rebound_speed_kmh : float
        Largest speed away from the barrier [km/h]; 0 if none.
    delta_v_kmh : float
        Change of velocity, impact speed plus rebound speed [km/h].
    restitution : float
        Coefficient of restitution, rebound speed / impact speed.
    esw_g : float
        Equivalent square wave v0^2 / (2 g C) [g] (Huang, Vehicle Crash Mechanics).
    olc_g : float
        Occupant load criterion [g] (Kuebler et al.), see :func:`occupant_load_criterion`.
    warnings : tuple of str
        Why some metrics are undefined, or why the pulse looks wrong (see :func:`pulse_warnings`).
    """

    max_crush_m: float
    time_of_max_crush_s: float
    peak_deceleration_g: float
    impact_speed_kmh: float
    rebound_speed_kmh: float
    delta_v_kmh: float
    restitution: float
    esw_g: float
    olc_g: float
    warnings: tuple[str, ...] = field(default=())

    def to_dict(self) -> dict[str, float | None | list[str]]:
        """The metrics as a JSON-ready mapping, in the order of ``METRIC_NAMES`` (None for a
        metric that is undefined, such as the OLC of a pulse that never slows the vehicle),
        then ``warnings`` (a list, empty for a sound pulse)."""
        document: dict[str, float | None | list[str]] = {
            name: float(value) if math.isfinite(value := getattr(self, name)) else None
            for name in METRIC_NAMES
        }
        document["warnings"] = list(self.warnings)
        return document

    def lines(self) -> list[str]:
        """Human-readable lines, one metric each ("not defined" for an undefined one)."""
        return [
            f"{METRIC_LABELS[name]:<32} "
            f"{format_metric(in_label_unit(name, getattr(self, name)), '.4g')}"
            for name in METRIC_NAMES
        ]


def in_label_unit(name: str, value: float) -> float:
    """A metric's value in the unit of its label (:data:`METRIC_LABELS`): crush in mm, times
    in ms, the others as held."""
    return value * METRIC_SCALES.get(name, 1.0)


def format_metric(value: float, spec: str, width: int = 0) -> str:
    """A metric formatted with ``spec``, or "not defined" for NaN, right-aligned in ``width``."""
    text = format(value, spec) if math.isfinite(value) else "not defined"
    return f"{text:>{width}}"


def pulse_warnings(pulse: Pulse) -> tuple[str, ...]:
    """What is wrong with a pulse as a frontal barrier crash, one sentence each.

    Two findings of form: the velocity never falls to 0 within the pulse (the car has not
    stopped, so it has no maximum crush); the pulse accelerates the car, its velocity rising
    above the impact speed by more than it ever falls below it (a sign flipped or the units
    wrong). The physical plausibility of the metrics is :mod:`lpm.signal.sanity`'s.
    """
    v, t = pulse.velocity_mps, pulse.time_s
    v0 = float(v[0])
    found = []
    if velocity_crossing(v) is None:
        found.append(
            f"the car is still at {float(v[-1]) * 3.6:.1f} km/h when the pulse ends at "
            f"{float(t[-1]):.3f} s: maximum crush, its time, ESW, rebound speed, restitution "
            "and delta-v are not defined (nor an OLC beyond the pulse)"
        )
    rise, fall = float(np.max(v)) - v0, v0 - float(np.min(v))
    if rise > fall:
        found.append(
            f"the pulse accelerates the car from {v0 * 3.6:.1f} to {float(np.max(v)) * 3.6:.1f} "
            f"km/h (it slows it by at most {max(fall, 0.0) * 3.6:.1f} km/h): check the sign of "
            "the acceleration and its units"
        )
    return tuple(found)


def _first_crossing(time_s: np.ndarray, f: np.ndarray, slope_after: float) -> float:
    """First time at which f (sampled, increasing through 0) reaches 0, interpolated linearly
    between samples; beyond the last sample f is continued with ``slope_after`` [1/s]."""
    found = np.nonzero(f >= 0)[0]
    if found.size:
        j = int(found[0])
        if j == 0:
            return float(time_s[0])
        return float(time_s[j - 1] + (time_s[j] - time_s[j - 1]) * f[j - 1] / (f[j - 1] - f[j]))
    if not slope_after > 0:
        return math.nan
    return float(time_s[-1] - f[-1] / slope_after)


def free_flight_time(
    pulse: Pulse, free_flight_m: float = FREE_FLIGHT_M, continued: bool = True
) -> float:
    """The time t1 [s] at which an occupant flying freely at the impact speed is
    ``free_flight_m`` ahead of the vehicle (interpolated linearly; NaN if never, or, without
    ``continued``, if only after the end of the pulse)."""
    t, v, x = pulse.time_s, pulse.velocity_mps, pulse.displacement_m
    relative = float(v[0]) * (t - t[0]) - x  # occupant minus vehicle displacement
    slope_after = float(v[0]) - float(v[-1]) if continued else 0.0
    return _first_crossing(t, relative - free_flight_m, slope_after)


def occupant_load_criterion(
    pulse: Pulse,
    free_flight_m: float = FREE_FLIGHT_M,
    restraint_m: float = RESTRAINT_M,
    continued: bool = True,
) -> float:
    """The occupant load criterion OLC [g] of a vehicle pulse (Kuebler et al.).

    A virtual occupant flies freely at the impact speed until it has moved ``free_flight_m``
    relative to the vehicle (time t1); it is then decelerated at the constant rate that brings
    it to the vehicle's velocity at the time t2 at which it has moved a further
    ``restraint_m`` relative to the vehicle. OLC = (v0 - v(t2)) / (t2 - t1) in g. Both times are
    interpolated linearly between samples; after the record the vehicle moves on at its last
    velocity (without ``continued`` the OLC is NaN when t1 or t2 lies after the end). NaN when
    the occupant never travels ``free_flight_m`` (the vehicle never slows).
    """
    t, v, x = pulse.time_s, pulse.velocity_mps, pulse.displacement_m
    v0 = float(v[0])
    t1 = free_flight_time(pulse, free_flight_m, continued)
    if not math.isfinite(t1):
        return math.nan
    x1 = v0 * (t1 - t[0])  # occupant position at t1

    def vehicle(time: np.ndarray | float):
        """Vehicle velocity and displacement, continued at the last velocity after the end."""
        after = np.maximum(np.asarray(time) - t[-1], 0.0)
        return np.interp(time, t, v), np.interp(time, t, x) + v[-1] * after

    # With a constant occupant deceleration from t1 to t2 that ends at the vehicle's velocity,
    # the occupant's position at t2 is x1 + (v0 + v(t2)) / 2 (t2 - t1).
    grid = np.concatenate([[t1], t[t > t1]])
    v_grid, x_grid = vehicle(grid)
    gap = x1 + 0.5 * (v0 + v_grid) * (grid - t1) - x_grid - (free_flight_m + restraint_m)
    t2 = _first_crossing(grid, gap, 0.5 * (v0 - float(v[-1])) if continued else 0.0)
    if not math.isfinite(t2):
        return math.nan
    v2, _ = vehicle(t2)
    return float((v0 - v2) / (t2 - t1) / STANDARD_GRAVITY)


def pulse_metrics(
    pulse: Pulse, free_flight_m: float = FREE_FLIGHT_M, restraint_m: float = RESTRAINT_M
) -> PulseMetrics:
    """Every metric of a pulse (see :class:`PulseMetrics`); ``free_flight_m`` and
    ``restraint_m`` are the OLC's two distances. When the velocity never falls to 0 within the
    pulse, the metrics that need the car to stop are NaN and the OLC is taken from the pulse
    alone (NaN if it needs the time after its end)."""
    summary = pulse.summary()
    impact_kmh = float(pulse.velocity_mps[0]) * 3.6
    v0 = impact_kmh / 3.6
    stopped = velocity_crossing(pulse.velocity_mps) is not None
    crush = summary.max_crush_m if stopped else math.nan
    rebound_kmh = summary.rebound_speed_kmh if stopped else math.nan
    restitution = rebound_kmh / impact_kmh if impact_kmh > 0 else math.nan
    implausible = implausible_metrics(
        impact_kmh, crush, summary.peak_deceleration_g, restitution
    )
    return PulseMetrics(
        max_crush_m=crush,
        time_of_max_crush_s=summary.time_of_max_crush_s if stopped else math.nan,
        peak_deceleration_g=summary.peak_deceleration_g,
        impact_speed_kmh=impact_kmh,
        rebound_speed_kmh=rebound_kmh,
        delta_v_kmh=impact_kmh + rebound_kmh,
        restitution=restitution,
        esw_g=v0**2 / (2 * STANDARD_GRAVITY * crush) if crush > 0 else math.nan,
        olc_g=occupant_load_criterion(pulse, free_flight_m, restraint_m, continued=stopped),
        warnings=(*pulse_warnings(pulse), *implausible),
    )
