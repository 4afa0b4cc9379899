"""The identification problem: a model (its effects, bounds and fixed parameters), the
measurements, and the linear inequality constraints A values <= 0."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from lpm.fit.objective import Measurement, displacement_error
from lpm.model.fastsim import simulate_many
from lpm.model.vehicle import VehicleModel

# Eq. 10-11 of the paper: p2_s >= p1_s and p4_s >= p3_s.
PAPER_CONSTRAINTS = (("p1_s", "p2_s"), ("p3_s", "p4_s"))
# A spring that does not soften with crush (the paper's own Table 2 is non-decreasing): without
# it the heights the identification crashes barely reach drift to unphysical values and the
# model fails at the next speed.
MONOTONE_SPRING = (("k1_s", "k2_s"), ("k2_s", "k3_s"), ("k3_s", "k4_s"))


def constraint_matrix(pairs: tuple[tuple[str, str], ...], names: list[str]) -> np.ndarray:
    """Rows of A for constraints ``lower <= upper``: ``v[lower] - v[upper] <= 0``, over the
    parameters ``names``."""
    rows = np.zeros((len(pairs), len(names)))
    for row, (lower, upper) in zip(rows, pairs, strict=True):
        row[names.index(lower)] = 1.0
        row[names.index(upper)] = -1.0
    return rows


@dataclass
class IdentificationProblem:
    """What is identified from what.

    Attributes
    ----------
    template : VehicleModel
        The model identified: its effects, settings (mass, Cest, scaling speeds, step,
        integrator), parameter description (bounds, which are free) and the values of the
        fixed parameters.
    measurements : list of Measurement
        Identification tests on the model grid.
    physics : tuple of (str, str) pairs
        Constraints ``a <= b`` of the local stage; the global stage uses the paper's only.
    notes : list of str
        What was decided and why (reported).
    """

    template: VehicleModel
    measurements: list[Measurement]
    physics: tuple[tuple[str, str], ...] = PAPER_CONSTRAINTS + MONOTONE_SPRING
    notes: list[str] = field(default_factory=list)

    @property
    def names(self) -> list[str]:
        """Every parameter's name (the 18, then the effects')."""
        return self.template.parameter_names

    @property
    def lower(self) -> np.ndarray:
        """Lower bounds of every parameter."""
        return self.template.lower

    @property
    def upper(self) -> np.ndarray:
        """Upper bounds of every parameter."""
        return self.template.upper

    @property
    def free(self) -> np.ndarray:
        """Which parameters are identified."""
        return self.template.free

    @property
    def free_names(self) -> list[str]:
        """Names of the identified parameters."""
        return [name for name, free in zip(self.names, self.free, strict=True) if free]

    def full(self, free_values: np.ndarray) -> np.ndarray:
        """Complete parameter vectors (P, n) from values of the free parameters (P, F)."""
        free_values = np.atleast_2d(free_values)
        values = np.tile(self.template.values, (free_values.shape[0], 1))
        values[:, self.free] = free_values
        return values

    def model_at(self, values: np.ndarray) -> VehicleModel:
        """The template with these parameter values."""
        return self.template.with_values(values)

    def for_model(self, model: VehicleModel) -> IdentificationProblem:
        """The same measurements and constraints for another model (other effects)."""
        return replace(self, template=model)

    def per_test_errors(self, values: np.ndarray) -> np.ndarray:
        """E_n (Eq. 9) of every test for parameter vectors (P, n), exact model: (P, tests),
        simulated by the compiled :func:`lpm.model.fastsim.simulate_many`."""
        values = np.atleast_2d(values)
        errors = np.empty((values.shape[0], len(self.measurements)))
        for column, meas in enumerate(self.measurements):
            n = meas.displacement_m.size
            x = simulate_many(values, meas.impact_speed_kmh, n, model=self.template)
            errors[:, column] = displacement_error(x, meas.displacement_m)
        return errors

    def total_error(self, values: np.ndarray) -> np.ndarray:
        """Etot (Eq. 8) for parameter vectors (P, n), exact model."""
        return np.sum(self.per_test_errors(values), axis=1)

    def errors_of(self, model: VehicleModel) -> np.ndarray:
        """E_n of every test for a model (its own effects and values)."""
        return self.for_model(model).per_test_errors(model.values)[0]

    def violations(self, values: np.ndarray, pairs: tuple[tuple[str, str], ...]) -> np.ndarray:
        """A values for the constraint pairs (feasible where every entry is <= 0): (P, m)."""
        return np.atleast_2d(values) @ constraint_matrix(pairs, self.names).T
