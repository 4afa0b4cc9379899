"""Physical sanity of a frontal crash pulse's metrics, measured or simulated.

A pulse can be well formed and still not a car hitting a barrier: an acceleration in m/s^2
labelled as g (every value 9.8 times too large), a wrong impact speed, or a model stepped too
coarsely. Each check compares a metric with what the physics of a vehicle structure allows,
with limits fixed from that physics, not tuned on any data set:

- restitution above 1 (``RESTITUTION_LIMIT``): the car leaves faster than it came, so the
  crash created energy; equivalently the velocity change exceeds twice the impact speed;
- a peak deceleration above ``PEAK_LIMIT_G`` (150 g) on a structural channel: far above any
  vehicle structure's pulse (full-frontal barrier pulses of cars peak at 30-60 g);
- a crush too small for the speed by the energy balance: the mean deceleration over the crush,
  v0^2 / (2 g C) (the equivalent square wave), above ``MEAN_DECELERATION_LIMIT_G`` (60 g), i.e.
  a car stopped from 56 km/h in less than 21 cm.

They warn; they never change a result.
"""

from __future__ import annotations

import math

from lpm.units import STANDARD_GRAVITY

RESTITUTION_LIMIT = 1.0
PEAK_LIMIT_G = 150.0
MEAN_DECELERATION_LIMIT_G = 60.0
_UNITS_HINT = "an acceleration in m/s^2 read as g, or a wrong impact speed?"


def implausible_metrics(
    impact_speed_kmh: float,
    max_crush_m: float,
    peak_deceleration_g: float,
    restitution: float,
) -> tuple[str, ...]:
    """One sentence per implausible metric of a frontal barrier crash (empty when sound).

    NaN metrics (undefined, e.g. a car that never stops) are not judged here.
    """
    found = []
    if math.isfinite(restitution) and restitution > RESTITUTION_LIMIT:
        found.append(
            f"restitution {restitution:.3g} is above {RESTITUTION_LIMIT:g}: the car leaves faster "
            f"than it hit at {impact_speed_kmh:.1f} km/h, its velocity change "
            f"{impact_speed_kmh * (1 + restitution):.1f} km/h more than twice the impact speed, "
            f"which no barrier crash does ({_UNITS_HINT} In a simulation: a step too coarse?)"
        )
    if math.isfinite(peak_deceleration_g) and peak_deceleration_g > PEAK_LIMIT_G:
        found.append(
            f"peak deceleration {peak_deceleration_g:.0f} g is above {PEAK_LIMIT_G:.0f} g, "
            f"implausible for a vehicle structure ({_UNITS_HINT})"
        )
    if math.isfinite(max_crush_m) and max_crush_m > 0 and impact_speed_kmh > 0:
        mean_g = (impact_speed_kmh / 3.6) ** 2 / (2 * STANDARD_GRAVITY * max_crush_m)
        if mean_g > MEAN_DECELERATION_LIMIT_G:
            smallest_m = (impact_speed_kmh / 3.6) ** 2 / (
                2 * STANDARD_GRAVITY * MEAN_DECELERATION_LIMIT_G
            )
            found.append(
                f"maximum crush {1e3 * max_crush_m:.0f} mm is too small for "
                f"{impact_speed_kmh:.1f} km/h by the energy balance: a mean deceleration of "
                f"{mean_g:.0f} g over the crush (at most {MEAN_DECELERATION_LIMIT_G:.0f} g, a "
                f"crush of at least {1e3 * smallest_m:.0f} mm, is plausible) ({_UNITS_HINT})"
            )
    return tuple(found)
