"""Simulating a model: one rigid-barrier crash, with the model's effects, step and scheme."""

from __future__ import annotations

import numpy as np

from lpm.model.dynamics import simulator
from lpm.model.equations import DEFAULT_SMOOTHING_M, Form
from lpm.model.vehicle import VehicleModel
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
