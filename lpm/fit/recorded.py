"""A model's continuous crash as a test's recording and preprocessing would give it: what is
compared with a measurement where the model's own grid would not be (its peak, the floor)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel
from lpm.signal.filters import cfc_filter
from lpm.signal.preprocess import DEFAULT_CFC, PreprocessedTest, integrate_trapezoid
from lpm.signal.pulse import Pulse

# A recorded crash is simulated this much longer than the span returned: the filter's edge.
FILTER_TAIL_S = 0.02


def recorded_pulse(model: VehicleModel, done: PreprocessedTest, duration_s: float) -> Pulse:
    """The model's crash at the test's speed over ``duration_s`` [s] from impact, recorded as
    the test was: RK4 at the export's sample interval, quiet before impact as long as the
    record, preprocessing's J211 filter (:data:`lpm.signal.preprocess.DEFAULT_CFC`, CFC 180)
    and its integration; simulated :data:`FILTER_TAIL_S` longer, so that the filter's edge
    lies beyond the span returned."""
    test = done.test
    dt = test.sample_interval_s
    fine = replace(model, dt_s=dt, integrator="rk4")
    crash = simulate(fine, test.impact_speed_kmh, duration_s=duration_s + FILTER_TAIL_S)
    before = int(np.sum(test.time_s < 0))
    acceleration = np.concatenate([np.zeros(before), crash.acceleration_mps2])
    filtered = cfc_filter(acceleration, dt, DEFAULT_CFC)[before:]
    velocity, displacement = integrate_trapezoid(filtered, dt, test.impact_speed_kmh / 3.6)
    keep = min(int(np.ceil(duration_s / dt - 1e-9)) + 1, filtered.size)  # covers duration_s
    return Pulse(np.arange(keep) * dt, filtered[:keep], velocity[:keep], displacement[:keep])
