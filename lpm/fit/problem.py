"""The identification problem: measurements, model settings, bounds, fixed parameters and the
linear inequality constraints A theta <= 0."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lpm.fit.objective import Measurement
from lpm.model.fastsim import simulate_many
from lpm.model.parameters import LOWER_BOUNDS, PARAMETER_NAMES, UPPER_BOUNDS
from lpm.model.vehicle import VehicleModel

# Eq. 10-11 of the paper: p2_s >= p1_s and p4_s >= p3_s.
PAPER_CONSTRAINTS = (("p1_s", "p2_s"), ("p3_s", "p4_s"))
# A spring that does not soften with crush (the paper's own Table 2 is non-decreasing): without
# it the heights the identification crashes barely reach drift to unphysical values and the
# model fails at the next speed (GUIDE section 7).
MONOTONE_SPRING = (("k1_s", "k2_s"), ("k2_s", "k3_s"), ("k3_s", "k4_s"))


def constraint_matrix(pairs: tuple[tuple[str, str], ...]) -> np.ndarray:
    """Rows of A for constraints ``lower <= upper``: ``theta[lower] - theta[upper] <= 0``."""
    rows = np.zeros((len(pairs), len(PARAMETER_NAMES)))
    for row, (lower, upper) in zip(rows, pairs, strict=True):
        row[PARAMETER_NAMES.index(lower)] = 1.0
        row[PARAMETER_NAMES.index(upper)] = -1.0
    return rows


@dataclass
class IdentificationProblem:
    """What is identified from what.

    Attributes
    ----------
    template : VehicleModel
        Mass, Cest, scaling speeds, step and integrator; the parameters of a start point.
    measurements : list of Measurement
        Identification tests on the model grid.
    lower, upper : numpy.ndarray
        Bounds of the 18 parameters.
    free : numpy.ndarray of bool
        Which parameters are identified (the others keep the template's values).
    physics : tuple of (str, str) pairs
        Constraints ``a <= b`` of the local stage; the global stage uses the paper's only.
    notes : list of str
        What was decided and why (reported).
    """

    template: VehicleModel
    measurements: list[Measurement]
    lower: np.ndarray = field(default_factory=lambda: LOWER_BOUNDS.copy())
    upper: np.ndarray = field(default_factory=lambda: UPPER_BOUNDS.copy())
    free: np.ndarray = field(default_factory=lambda: np.ones(len(PARAMETER_NAMES), dtype=bool))
    physics: tuple[tuple[str, str], ...] = PAPER_CONSTRAINTS + MONOTONE_SPRING
    notes: list[str] = field(default_factory=list)

    @property
    def free_names(self) -> list[str]:
        """Names of the identified parameters."""
        return [name for name, free in zip(PARAMETER_NAMES, self.free, strict=True) if free]

    def full(self, free_values: np.ndarray) -> np.ndarray:
        """Complete parameter vectors (P, 18) from values of the free parameters (P, F)."""
        free_values = np.atleast_2d(free_values)
        theta = np.tile(self.template.theta, (free_values.shape[0], 1))
        theta[:, self.free] = free_values
        return theta

    def per_test_errors(self, theta: np.ndarray) -> np.ndarray:
        """E_n (Eq. 9) of every test for parameter vectors (P, 18), exact model: (P, tests)."""
        theta = np.atleast_2d(theta)
        errors = np.empty((theta.shape[0], len(self.measurements)))
        model = self.template
        for column, meas in enumerate(self.measurements):
            x = simulate_many(
                theta,
                meas.impact_speed_kmh,
                meas.displacement_m.size,
                mass_kg=model.mass_kg,
                dt_s=model.dt_s,
                cest=model.cest,
                scaling_speeds_kmh=model.scaling_speeds_kmh,
            )
            errors[:, column] = np.mean(np.square(x - meas.displacement_m), axis=1) * 1000
        return errors

    def total_error(self, theta: np.ndarray) -> np.ndarray:
        """Etot (Eq. 8) for parameter vectors (P, 18), exact model."""
        return np.sum(self.per_test_errors(theta), axis=1)

    def violations(self, theta: np.ndarray, pairs: tuple[tuple[str, str], ...]) -> np.ndarray:
        """A theta for the constraint pairs (feasible where every entry is <= 0): (P, m)."""
        return np.atleast_2d(theta) @ constraint_matrix(pairs).T
