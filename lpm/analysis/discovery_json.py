"""The refits and candidates of a discovery as JSON and back, for
:meth:`lpm.analysis.discover.DiscoveryResult.to_dict` and ``from_dict``."""

from __future__ import annotations

from typing import Any

import numpy as np

from lpm.analysis.rules import Candidate
from lpm.errors import LpmInputError
from lpm.fit.effect_fit import EffectFitResult
from lpm.model.effects import Effect
from lpm.model.parameters import PARAMETER_NAMES
from lpm.model.registry import missing_effect_problem
from lpm.model.vehicle import VehicleModel

CONFIDENCE_MEANING = (
    "the posterior probability of the choices made, multiplied over the steps, at equal prior "
    "odds among the models each step compared (Laplace evidence): of the model each step "
    "selected (an effect added, or the current model kept), and for ambiguous of the models "
    "listed together"
)
SIGNATURES_NOTE = "descriptive: measured on the baseline, they decide nothing"


def finite(value: float) -> float | None:
    """A number for JSON: None where not finite."""
    return float(value) if np.isfinite(value) else None


def number(value: float | None) -> float:
    """A number read back: NaN for None."""
    return float("nan") if value is None else float(value)


def refit_entry(fit: EffectFitResult) -> dict[str, Any]:
    """A refit's entry of discovery.json's ``refit_results``: its model's effects and
    parameters, Etot overall and per test, the base's Etot, Ipopt's statuses, convergence and
    time, and its breakpoints. The rest of its model is the base's of those breakpoints (the
    baseline's, or the other breakpoints' identification: :func:`refit_result`)."""
    return {
        "effects": fit.model.effect_names,
        "breakpoints": fit.model.cest.breakpoints,
        "parameters": fit.model.parameters,
        "effect_parameters": dict(fit.model.effect_parameters),
        "objective": fit.objective,
        "per_test": [float(e) for e in fit.per_test],
        "base_objective": fit.base_objective,
        "statuses": fit.statuses,
        "converged": fit.converged,
        "optimality": finite(fit.optimality),
        "ended_at_start": fit.ended_at_start,
        "seconds": fit.seconds,
    }


def refit_result(
    entry: dict[str, Any],
    bases: dict[str, VehicleModel],
    known: dict[str, Effect],
    source: str,
) -> EffectFitResult:
    """A refit from its entry. Every refit of a discovery extends the identification of its
    breakpoints (``bases`` by ``Cest.breakpoints``) or a refit of it, keeping the description
    of its 18 parameters, its mass, Cest, step and tests
    (:meth:`lpm.model.vehicle.VehicleModel.with_effects`): its model is that base's with the
    entry's effects (``known`` by name, :func:`lpm.model.registry.known_effects`) and
    values."""
    unknown = [name for name in entry["effects"] if name not in known]
    if unknown:
        raise LpmInputError(source, f"refit_results: {missing_effect_problem(unknown[0], None)}")
    effects = tuple(known[name] for name in entry["effects"])
    theta = np.array([float(entry["parameters"][name]) for name in PARAMETER_NAMES])
    values = {name: float(value) for name, value in entry["effect_parameters"].items()}
    base = bases[entry["breakpoints"]]
    return EffectFitResult(
        model=base.with_effects(effects, values).with_theta(theta),
        objective=float(entry["objective"]),
        per_test=np.array(entry["per_test"], dtype=float),
        statuses=list(entry["statuses"]),
        seconds=float(entry["seconds"]),
        base_objective=float(entry["base_objective"]),
        converged=bool(entry["converged"]),
        optimality=number(entry["optimality"]),
        ended_at_start=bool(entry["ended_at_start"]),
    )


def candidate_entry(c: Candidate, refit: int) -> dict[str, Any]:
    """A candidate's entry of a step, ``refit`` the index of its fit in ``refit_results``."""
    return {
        "effect": c.effect,
        "objective": c.objective,
        "base_objective": c.base_objective,
        "verification": c.verification,
        "log_evidence": finite(c.log_evidence),
        "evidence_fit": finite(c.evidence_fit),
        "evidence_occam": finite(c.evidence_occam),
        "probability": c.probability,
        "score_uncertainty": finite(c.uncertainty),
        "verdict": c.verdict,
        "reasons": c.reasons,
        "parameters": c.parameters,
        "statuses": c.fit.statuses,
        "converged": c.fit.converged,
        "optimality": c.fit.optimality,
        "ended_at_start": c.fit.ended_at_start,
        "seconds": c.fit.seconds,
        "refit": refit,
    }


def candidate_result(entry: dict[str, Any], refits: list[EffectFitResult]) -> Candidate:
    """A candidate from its entry, its fit one of the refits read back."""
    return Candidate(
        effect=str(entry["effect"]),
        fit=refits[entry["refit"]],
        verification=[float(e) for e in entry["verification"]],
        log_evidence=number(entry["log_evidence"]),
        evidence_fit=number(entry["evidence_fit"]),
        evidence_occam=number(entry["evidence_occam"]),
        probability=float(entry["probability"]),
        uncertainty=number(entry["score_uncertainty"]),
        verdict=str(entry["verdict"]),
        reasons=list(entry["reasons"]),
    )
