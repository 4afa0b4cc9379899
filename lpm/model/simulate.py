"""Simulating a model: one rigid-barrier crash, with the model's effects, step and scheme."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from lpm.model.dynamics import simulator
from lpm.model.equations import DEFAULT_SMOOTHING_M, Form
from lpm.model.vehicle import VehicleModel
from lpm.signal.metrics import pulse_metrics
from lpm.signal.pulse import Pulse, crop_at_return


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
        The model, its effects and its settings (step, integrator).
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
    sim = simulator(n_steps, model.effects, form, model.integrator)
    x, v, a = (
        np.asarray(out).ravel()
        for out in sim(model.theta, model.effect_vector, *model.crash_inputs(impact_speed_kmh), eps)
    )
    note = ""
    if duration_s is None:
        keep, returned = crop_at_return(x)
        if not returned:
            note = f"x did not return to 0 within {max_duration_s} s"
        x, v, a = x[:keep], v[:keep], a[:keep]
    return Pulse(np.arange(x.size) * model.dt_s, a, v, x, note)


STEP_TOLERANCE = 0.01  # the relative change of a metric at half the step that is warned of
# The metrics the half-step check compares: name, label, unit.
STEP_CHECKED = (
    ("max_crush_m", "maximum crush", "m"),
    ("peak_deceleration_g", "peak deceleration", "g"),
    ("rebound_speed_kmh", "rebound speed", "km/h"),
)


def _half_step_changes(
    model: VehicleModel,
    impact_speed_kmh: float,
    pulse: Pulse | None,
    duration_s: float | None,
    max_duration_s: float,
) -> dict[str, tuple[float, float, float]]:
    """Maximum crush, peak deceleration and rebound speed at the model's step (``pulse``,
    simulated when None) and at half of it, with the relative change; only the finite ones."""
    if pulse is None:
        pulse = simulate(
            model, impact_speed_kmh, duration_s=duration_s, max_duration_s=max_duration_s
        )
    fine = simulate(
        replace(model, dt_s=model.dt_s / 2),
        impact_speed_kmh,
        duration_s=duration_s,
        max_duration_s=max_duration_s,
    )
    coarse_metrics, fine_metrics = pulse_metrics(pulse), pulse_metrics(fine)
    changes = {}
    for name, _, _ in STEP_CHECKED:
        at_step, at_half = getattr(coarse_metrics, name), getattr(fine_metrics, name)
        if math.isfinite(at_step) and math.isfinite(at_half) and at_half != 0:
            changes[name] = (at_step, at_half, at_step / at_half - 1)
    return changes


def half_step_warning(
    model: VehicleModel,
    impact_speed_kmh: float,
    pulse: Pulse,
    *,
    duration_s: float | None = None,
    max_duration_s: float = 2.0,
    base: VehicleModel | None = None,
    base_pulse: Pulse | None = None,
) -> str:
    """Simulate again at half the model's step and say when the maximum crush, the peak
    deceleration or the rebound speed of ``pulse`` (the simulation at the model's step) moves
    by more than ``STEP_TOLERANCE`` of its value; ``""`` when none does. The maximum crush and
    the rebound speed are compared only when both simulations have one (the car stops).

    With ``base`` (the model a variant was made from, at the same step) the variant's change
    is compared with the base model's own: the step is part of the identified model, so what
    is warned of is a variant whose step error exceeds the base model's by more than
    ``STEP_TOLERANCE``. ``base_pulse``: the base model's simulation at its step, when the
    caller has it (else it is simulated here).
    """
    changes = _half_step_changes(model, impact_speed_kmh, pulse, duration_s, max_duration_s)
    own = (
        _half_step_changes(base, impact_speed_kmh, base_pulse, duration_s, max_duration_s)
        if base is not None
        else {}
    )
    moved = []
    for name, label, unit in STEP_CHECKED:
        if name not in changes:
            continue
        at_step, at_half, change = changes[name]
        reference = own[name][2] if name in own else 0.0
        if abs(change) > abs(reference) + STEP_TOLERANCE:
            against = f", the base model's {100 * reference:+.1f} %" if base is not None else ""
            moved.append(
                f"{label} {at_step:.4g} {unit} at it, {at_half:.4g} {unit} at "
                f"{model.dt_s / 2:g} s ({100 * change:+.1f} %{against})"
            )
    if not moved:
        return ""
    subject = "the variant's" if base is not None else "a"
    return (
        f"{subject} step of {model.dt_s:g} s is too coarse for {100 * STEP_TOLERANCE:g} % "
        "accuracy: " + "; ".join(moved) + "; give a smaller --dt"
    )
