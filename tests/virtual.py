"""Identification problems on noise-free virtual crashes of a known truth, shared by tests."""

from __future__ import annotations

import numpy as np

from lpm.fit.identify import IdentificationProblem
from lpm.fit.objective import Measurement
from lpm.model.parameters import PAPER_VALUES
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel

SPEEDS_KMH = (15.5, 32.4, 48.3)


def noise_free_problem(
    truth_theta: np.ndarray, start_around: np.ndarray, seed: int
) -> tuple[IdentificationProblem, VehicleModel, np.ndarray]:
    """Three noise-free crashes (15.5, 32.4 and 48.3 km/h, 0.2 s) of an averaged-scheme truth,
    the problem identifying them from the paper's model, the truth, and a start within 5 % of
    ``start_around`` (its spring heights sorted)."""
    truth = VehicleModel(truth_theta, integrator="averaged")
    measurements = [
        Measurement(f"t{s}", s, simulate(truth, s, duration_s=0.2).displacement_m)
        for s in SPEEDS_KMH
    ]
    problem = IdentificationProblem(VehicleModel(PAPER_VALUES, integrator="averaged"), measurements)
    start = start_around * np.random.default_rng(seed).uniform(0.95, 1.05, 18)
    start[0:4] = np.sort(start[0:4])
    return problem, truth, start
