"""The identification problem: a model (its effects, bounds and fixed parameters), the
measurements, the linear inequality constraints A values <= 0, and optionally Cest's values at
the identification speeds as identified quantities.

A problem's vectors are the model's parameter values (the 18, then its effects'), followed,
when Cest is refined, by Cest [m] at each of :attr:`IdentificationProblem.cest_speeds_kmh`:
the crush scale of the breakpoints and the curves' last knot at those speeds (Eq. 4-7), which a
car need not reach exactly. Cest(v0) of the answer is then the curve of Eq. 7 through them."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from lpm.fit.cest import fit_cest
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
    cest_speeds_kmh : tuple of float
        Identification speeds at which Cest is identified (none: Cest is the template's).
    cest_bounds_m : tuple of (float, float)
        Bounds of Cest [m] at each of them.
    """

    template: VehicleModel
    measurements: list[Measurement]
    physics: tuple[tuple[str, str], ...] = PAPER_CONSTRAINTS + MONOTONE_SPRING
    notes: list[str] = field(default_factory=list)
    cest_speeds_kmh: tuple[float, ...] = ()
    cest_bounds_m: tuple[tuple[float, float], ...] = ()

    @property
    def n_model(self) -> int:
        """How many of a vector's entries are the model's parameters."""
        return len(self.template.parameter_names)

    @property
    def cest_names(self) -> list[str]:
        """Names of the refined Cest values."""
        return [cest_name(speed) for speed in self.cest_speeds_kmh]

    @property
    def names(self) -> list[str]:
        """Every entry's name (the 18, then the effects', then the refined Cest values)."""
        return self.template.parameter_names + self.cest_names

    @property
    def lower(self) -> np.ndarray:
        """Lower bounds of every entry."""
        return np.concatenate([self.template.lower, [low for low, _ in self.cest_bounds_m]])

    @property
    def upper(self) -> np.ndarray:
        """Upper bounds of every entry."""
        return np.concatenate([self.template.upper, [high for _, high in self.cest_bounds_m]])

    @property
    def free(self) -> np.ndarray:
        """Which entries are identified."""
        return np.concatenate([self.template.free, np.ones(len(self.cest_speeds_kmh), bool)])

    @property
    def template_vector(self) -> np.ndarray:
        """The template's vector (:meth:`vector_of`)."""
        return self.vector_of(self.template)

    def vector_of(self, model: VehicleModel) -> np.ndarray:
        """A model's vector in this problem: its values, then its Cest at the refined speeds."""
        cest = [float(model.cest(speed)) for speed in self.cest_speeds_kmh]
        return np.concatenate([model.values, cest])

    def lift(self, values: np.ndarray) -> np.ndarray:
        """Vectors (P, n) of :meth:`fixed_cest`'s problem as this one's (the template's Cest)."""
        values = np.atleast_2d(values)
        cest = self.template_vector[self.n_model :]
        return np.hstack([values, np.tile(cest, (values.shape[0], 1))])

    def vectors(self, values: np.ndarray) -> np.ndarray:
        """Vectors (P, n) of this problem from vectors or from the model's values alone (the
        template's Cest)."""
        values = np.atleast_2d(np.asarray(values, dtype=float))
        if values.shape[1] == self.n_model and self.cest_speeds_kmh:
            return self.lift(values)
        return values

    def fixed_cest(self) -> IdentificationProblem:
        """The same problem with Cest held at the template's (vectors: the model's values)."""
        names = set(self.template.parameter_names)
        physics = tuple(pair for pair in self.physics if set(pair) <= names)
        return replace(self, physics=physics, cest_speeds_kmh=(), cest_bounds_m=())

    @property
    def free_names(self) -> list[str]:
        """Names of the identified parameters."""
        return [name for name, free in zip(self.names, self.free, strict=True) if free]

    def full(self, free_values: np.ndarray) -> np.ndarray:
        """Complete parameter vectors (P, n) from values of the free parameters (P, F)."""
        free_values = np.atleast_2d(free_values)
        values = np.tile(self.template_vector, (free_values.shape[0], 1))
        values[:, self.free] = free_values
        return values

    def model_at(self, values: np.ndarray) -> VehicleModel:
        """The template with a vector's parameter values (and Cest through its Cest values; a
        vector of the model's values alone keeps the template's)."""
        values = self.vectors(values)[0]
        model = self.template.with_values(values[: self.n_model])
        return self._with_cest(model, values[self.n_model :])

    def _with_cest(self, model: VehicleModel, cest_m: np.ndarray) -> VehicleModel:
        """``model`` with Cest through the refined values ``cest_m`` (unchanged without)."""
        if not self.cest_speeds_kmh:
            return model
        cest, _ = fit_cest(self.cest_speeds_kmh, cest_m)
        return replace(model, cest=cest)

    def for_model(self, model: VehicleModel) -> IdentificationProblem:
        """The same measurements and constraints for another model (other effects)."""
        return replace(self, template=model)

    def per_test_errors(self, values: np.ndarray) -> np.ndarray:
        """E_n (Eq. 9) of every test for vectors (P, n) (or the model's values alone), exact
        model: (P, tests), simulated by the compiled :func:`lpm.model.fastsim.simulate_many`."""
        values = self.vectors(values)
        errors = np.empty((values.shape[0], len(self.measurements)))
        # Rows of equal Cest values are simulated together, with their model's Cest.
        cests, groups = np.unique(values[:, self.n_model :], axis=0, return_inverse=True)
        for group, cest in enumerate(cests):
            rows = np.nonzero(groups.ravel() == group)[0]
            model = self._with_cest(self.template, cest)
            for column, meas in enumerate(self.measurements):
                n = meas.displacement_m.size
                x = simulate_many(
                    values[rows, : self.n_model], meas.impact_speed_kmh, n, model=model
                )
                errors[rows, column] = displacement_error(x, meas.displacement_m)
        return errors

    def total_error(self, values: np.ndarray) -> np.ndarray:
        """Etot (Eq. 8) for parameter vectors (P, n), exact model."""
        return np.sum(self.per_test_errors(values), axis=1)

    def errors_of(self, model: VehicleModel) -> np.ndarray:
        """E_n of every test for a model (its own effects and values)."""
        problem = self.for_model(model)
        return problem.per_test_errors(problem.vector_of(model))[0]

    def violations(self, values: np.ndarray, pairs: tuple[tuple[str, str], ...]) -> np.ndarray:
        """A values for the constraint pairs (feasible where every entry is <= 0): (P, m)."""
        return self.vectors(values) @ constraint_matrix(pairs, self.names).T


def cest_name(impact_speed_kmh: float) -> str:
    """The name of Cest's value [m] at an identification speed in a problem's vectors."""
    return f"cest_{impact_speed_kmh:g}_kmh"
