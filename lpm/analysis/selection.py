"""Choosing among fitted models by their evidence: each compared model's Laplace log evidence
(:mod:`lpm.analysis.evidence`) from its residuals and Gauss-Newton Jacobian at its fit, under
one noise model shared by the models compared, and their posterior probabilities at equal prior
odds."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from lpm.analysis.evidence import (
    LogEvidence,
    effective_samples,
    log_evidence,
    not_separable,
    posterior_probabilities,
    unit_scaled,
)
from lpm.fit.local_stage import default_options
from lpm.fit.problem import IdentificationProblem
from lpm.fit.residuals import Residuals
from lpm.model.vehicle import VehicleModel

# The effective samples are varied by this factor either way for a score's uncertainty.
N_EFFECTIVE_FACTOR = 2.0


@dataclass
class Scored:
    """One compared model: its log evidence and posterior probability among those compared,
    and how much its log posterior odds against the best move when the effective samples
    are halved or doubled (``uncertainty``, nats; 0 for the best)."""

    model: VehicleModel
    evidence: LogEvidence
    probability: float
    uncertainty: float


# Joins a set name to its model's breakpoints when they are absolute (:func:`set_name`).
ABSOLUTE_MARK = "@absolute_breakpoints"


def set_name(model: VehicleModel) -> str:
    """A model's effects as a ``+``-joined set name in the order added (``none`` for none),
    marked with :data:`ABSOLUTE_MARK` when its breakpoints lie at one crush at every speed."""
    effects = "+".join(effect.name for effect in model.effects) or "none"
    return effects + (ABSOLUTE_MARK if model.cest.breakpoints == "absolute" else "")


def effect_set(name: str) -> str:
    """The effects of a set name (:func:`set_name`) whatever its breakpoints."""
    return name.removesuffix(ABSOLUTE_MARK)


def _residuals(problem: IdentificationProblem, model: VehicleModel) -> tuple:
    """The residuals r (N,) and Jacobian of a model at its values, with the smoothing width
    its Ipopt stage ends at."""
    width = default_options(model.integrator).smoothing_steps_m[-1]
    residuals = Residuals(model, problem.measurements, "smooth", problem.cest_speeds_kmh)
    return residuals(problem.vector_of(model), width)


def _per_test(problem: IdentificationProblem, r: np.ndarray) -> list[np.ndarray]:
    lengths = [m.displacement_m.size for m in problem.measurements]
    return np.split(r, np.cumsum(lengths)[:-1])


def score_models(
    problem: IdentificationProblem,
    models: Mapping[str, VehicleModel],
    floor: float,
    ceiling: float = np.inf,
) -> tuple[dict[str, Scored], float]:
    """Score fitted models against each other.

    The noise is Gaussian with one variance for every model compared, the most the floor
    allows (``ceiling`` over the samples: the floor, the SSR correct physics would leave, is
    known only within a margin, and a better fit's Bayes factor falls as the noise assumed
    grows, so an extension is credited only with what it gains at that noise; an SSR below
    ``floor`` counts as it), the samples counting as the effective ones of the residuals of the
    model that fits best (the closest to noise;
    :func:`lpm.analysis.evidence.effective_samples`), the prior uniform over the free
    parameters' bounds. Returns each model's :class:`Scored` and the effective samples.
    """
    residuals = {name: _residuals(problem, model) for name, model in models.items()}
    closest = min(residuals, key=lambda name: float(residuals[name][0] @ residuals[name][0]))
    n_effective = effective_samples(_per_test(problem, residuals[closest][0]))

    # One noise variance for every model compared: the most the floor allows.
    n_samples = residuals[closest][0].size
    shared = ceiling / n_samples if np.isfinite(ceiling) else None
    # Each model's residuals and Jacobian in unit coordinates, scaled once for every n_eff.
    scaled = {}
    for name, model in models.items():
        extended = problem.for_model(model)
        r, jacobian = residuals[name]
        unit, side = unit_scaled(
            jacobian, extended.vector_of(model), extended.lower, extended.upper, extended.free
        )
        scaled[name] = (r, unit, side)

    def evidences(n: float) -> dict[str, LogEvidence]:
        found = {}
        for name, (r, unit, side) in scaled.items():
            found[name] = log_evidence(
                r,
                unit,
                min(n, r.size),
                floor=floor,
                ceiling=ceiling,
                bound_side=side,
                noise_variance=shared,
            )
        return found

    central = evidences(n_effective)
    probabilities = posterior_probabilities({n: e.total for n, e in central.items()})
    best = max(probabilities, key=probabilities.get)
    varied = [evidences(n_effective * f) for f in (1 / N_EFFECTIVE_FACTOR, N_EFFECTIVE_FACTOR)]

    def odds(found: dict[str, LogEvidence], name: str) -> float:
        return found[name].total - found[best].total

    scored = {
        name: Scored(
            models[name],
            central[name],
            probabilities[name],
            max(abs(odds(v, name) - odds(central, name)) for v in varied),
        )
        for name in models
    }
    return scored, n_effective


def select(probabilities: Mapping[str, float], current: str, odds: float) -> tuple[str, list[str]]:
    """The model a step ends with and those the data cannot separate from it.

    An extension is chosen when it is the most probable and at least ``odds`` times as
    probable as the ``current`` model (an effect is claimed at the decision odds against the
    model without it); otherwise ``current`` is kept. Returns the selected name and the names
    within ``odds`` of it either way, it first (:func:`lpm.analysis.evidence.not_separable`).
    """
    best = max(probabilities, key=probabilities.get)
    selected = best if probabilities[best] >= odds * probabilities[current] else current
    return selected, not_separable(probabilities, odds, selected)
