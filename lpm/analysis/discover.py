"""The discrepancy workflow: find where the model and the measurement disagree, name the missing
effects one after another, add them, refit, and say what is left and how sure it is.

1. The baseline is the two-stage identification (:func:`lpm.fit.identify.identify`, exactly its
   answer); the *floor* of its fit (:func:`lpm.analysis.floor.fit_floor`) is what sensor noise
   and the model's scheme would leave had the model the right physics.
2. The model is refitted alike (the *control*: if it beats the identification, the candidates
   extend it), then a *step* refits every remaining candidate effect on the current model
   (:func:`lpm.fit.effect_fit.fit_effect`; every candidate is nested, so none ends worse than
   its base), in the order of the residual hint (:func:`lpm.analysis.hint.residual_hint`),
   and the current model's effects with the other breakpoints (:data:`SWITCH`: at one crush at
   every speed, or scaled with the crush as in the paper), refitted on the identification with
   that ``cest`` rule; once chosen, every later refit keeps them.
3. The current model and its extensions are compared by their evidence
   (:func:`lpm.analysis.selection.score_models`: the Laplace marginal likelihood under one
   noise model, posterior probabilities at equal prior odds). An extension is chosen when it
   is the most probable and at least the rules' ``decision_odds`` times as probable as the
   current model; otherwise the current model is kept. The models within the decision odds of
   the one selected are not separable from it.
4. Steps go on while an extension is chosen and the fit is above its floor (at it no
   extension can fit better, so none can be more probable); a later step also refits the
   current model's effects spread afresh (its control), so that a candidate is credited only
   with what its own effect adds. With two or more effects added, a backward elimination by
   the same evidence ends the search (:func:`_prune`).
5. The verification crashes never choose: after the choice they confirm it (their maximum crush
   within the final model's band, their record within the rules' rms). The verdict is
   ``unexplained`` when the final model is beyond ``floor_margin`` times the floor or
   mispredicts a verification crash (with where the gap lives,
   :func:`lpm.analysis.where.unexplained_block`), ``ambiguous`` when a step's choice was not
   separable (with the next test to run, :func:`lpm.analysis.next_test.next_test`),
   ``explained`` when effects were added, else ``none``; ``confidence`` is the posterior
   probability of the choices made (:attr:`DiscoveryResult.confidence`), and below the
   probability of the decision odds the next test is proposed too.

The hint and the signatures decide nothing: the hint orders the refits, the signatures are
descriptive.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from functools import partial
from typing import Any

import numpy as np

from lpm.analysis import discovery_json
from lpm.analysis.floor import Floor, fit_floor
from lpm.analysis.hint import hint_share, residual_hint
from lpm.analysis.next_test import next_test
from lpm.analysis.refits import RefitJob, refit_all
from lpm.analysis.rules import DEFAULT_RULES, Candidate, DecisionRules, verification_errors
from lpm.analysis.selection import effect_set, score_models, select, set_name
from lpm.analysis.where import locate, signatures, unexplained_block
from lpm.errors import LpmInputError
from lpm.fit import DEFAULT_SCHEME, usable_cores
from lpm.fit.effect_fit import (
    ROUND_OFF,
    SPREAD_STARTS_PER_PARAMETER,
    EffectFitResult,
    candidate_seed,
)
from lpm.fit.identify import Bounds, CestRule, IdentificationResult, identify, simulate_like
from lpm.fit.problem import IdentificationProblem
from lpm.io.reader import ReadOptions
from lpm.model.effects import Effect
from lpm.model.registry import known_effects
from lpm.model.vehicle import VehicleModel
from lpm.signal.metrics import pulse_metrics
from lpm.signal.pulse import Pulse
from metaheur.progress import progress_bar

# A later step spreads the current model's effects afresh with the candidate's, with this many
# times the starts per parameter (an effect fitted without the one still missing may sit in a
# wrong basin).
LATER_STEP_SPREAD = 2
CONTROL = "(control)"  # the refit of a model as it is, without a new effect
PRUNE_SEED_STEP = 1000  # the pruning rounds' seeds: past any step's number
# The candidate that refits the current model's effects with the other breakpoints (the
# identification with that ``cest`` rule as its base), by the rule of the current model.
SWITCH = {
    "measured": "absolute_breakpoints",
    "identified": "absolute_breakpoints",
    "absolute": "scaled_breakpoints",
}
# A verification crash missed by more than this rms displacement, within what the verdict
# allows, is one a user is told of: a miss by a centimetre.
VERIFICATION_MISS_RMS_M = 0.01


@dataclass
class Step:
    """One round: the current model and its candidate extensions compared by their evidence,
    and the one added, if any.

    ``current`` is the set name of the model the step started from (after its control),
    ``current_probability`` its posterior probability among those compared; ``not_separable``
    the set names within the decision odds of the one selected (chosen, or the current model
    kept), that one first; ``chosen_probability`` the selected one's; ``n_effective`` the
    effective samples of the step's noise model; ``compared`` the models by set name (not
    written out).
    """

    added: str | None
    gap_before: float
    gap_after: float
    candidates: list[Candidate]
    hint: dict
    current: str = "none"
    current_log_evidence: float = float("nan")
    current_probability: float = 0.0
    chosen_probability: float = 0.0
    not_separable: list[str] = field(default_factory=list)
    n_effective: float = float("nan")
    # Etot of the step's control (a later step's refit of the current model's effects alone;
    # None in the first step) and whether it became the current model.
    control_objective: float | None = None
    control_adopted: bool = False
    compared: dict[str, VehicleModel] = field(default_factory=dict, repr=False)

    @property
    def ambiguous(self) -> bool:
        """A model was chosen, but the data do not separate its effects from another set's."""
        return self.added is not None and len(self.effect_sets) > 1

    @property
    def effect_sets(self) -> list[str]:
        """The effect sets the data do not separate, the selected model's first: of the models
        within the decision odds of it, whatever their breakpoints, those that do not merely
        extend it (an extension within the odds is an effect not claimed)."""
        selected = _effects_of(self.not_separable[0]) if self.not_separable else set()
        rivals = [n for n in self.not_separable if not _effects_of(n) > selected]
        return list(dict.fromkeys(effect_set(name) for name in rivals))

    def to_dict(self, refits: list[EffectFitResult]) -> dict[str, Any]:
        """The step's entry of discovery.json's ``steps``; each candidate names its fit by its
        index in ``refits`` (every refit run, of which its fit is one)."""
        index = {id(fit): number for number, fit in enumerate(refits)}
        return {
            "added": self.added,
            "gap_before": self.gap_before,
            "gap_after": self.gap_after,
            "control_objective": self.control_objective,
            "control_adopted": self.control_adopted,
            "current": self.current,
            "current_log_evidence": self.current_log_evidence,
            "current_probability": self.current_probability,
            "chosen_probability": self.chosen_probability,
            "not_separable": self.not_separable,
            "n_effective": self.n_effective,
            "hint": self.hint,
            "candidates": [
                discovery_json.candidate_entry(c, index[id(c.fit)]) for c in self.candidates
            ],
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], refits: list[EffectFitResult]) -> Step:
        """A step from its entry, its candidates' fits among ``refits`` (read back); the
        models compared are not written, so ``compared`` is empty."""
        control = data["control_objective"]
        return cls(
            added=data["added"],
            gap_before=float(data["gap_before"]),
            gap_after=float(data["gap_after"]),
            candidates=[discovery_json.candidate_result(c, refits) for c in data["candidates"]],
            hint=dict(data["hint"]),
            current=str(data["current"]),
            current_log_evidence=float(data["current_log_evidence"]),
            current_probability=float(data["current_probability"]),
            chosen_probability=float(data["chosen_probability"]),
            not_separable=list(data["not_separable"]),
            n_effective=float(data["n_effective"]),
            control_objective=None if control is None else float(control),
            control_adopted=bool(data["control_adopted"]),
        )


@dataclass
class DiscoveryResult:
    """What the workflow found.

    ``verdict`` is ``none`` (no extension is more probable and the fit is within the floor's
    margin), ``explained`` (effects were added, the fit is within the margin and the
    verification crashes confirm it), ``ambiguous`` (as explained, but a step's choice was not
    separable from another model: ``ambiguous_between`` names them, ``next_test`` the barrier
    test that would best separate them) or ``unexplained`` (a gap beyond the margin remains,
    or the final model mispredicts a verification crash; ``unexplained`` says where and what it
    looks like). ``gap_before`` is the baseline's Etot, ``verification_before`` and
    ``verification_after`` the baseline's and the final model's E of each verification test
    (``test``, ``impact_speed_kmh``, ``E``). :meth:`to_dict` is discovery.json; a result read
    back from it (:meth:`from_dict`) has a baseline without its tests and problem.
    """

    baseline: IdentificationResult
    model: VehicleModel
    steps: list[Step]
    verdict: str
    floor: Floor
    where: dict
    signatures: dict
    hint: dict
    unexplained: dict | None
    notes: list[str]
    gap_before: float
    verification_before: list[dict]
    verification_after: list[dict]
    # Effects added in a step and removed at the end (:func:`_prune`): each with its name
    # (``effect``), Etot with it (``gap_before``) and refitted without it (``gap_after``), and
    # why (``reasons``).
    removed: list[dict] = field(default_factory=list)
    refits: list[EffectFitResult] = field(default_factory=list)
    rules: DecisionRules = DEFAULT_RULES
    ambiguous_between: list[str] = field(default_factory=list)
    next_test: dict | None = None
    # The identification with the other breakpoints, the base of the refits that switched to
    # them (None when none was run).
    other_breakpoints: VehicleModel | None = None

    @property
    def confidence(self) -> float | None:
        """The posterior probability of the choices made, multiplied over the steps (at equal
        prior odds among the models each step compared): of the model selected (chosen, or the
        current one kept), or for the ambiguous step of the models not separable together.
        None when no step ran."""
        if not self.steps:
            return None
        found = 1.0
        for step in self.steps:
            if step.ambiguous and self.verdict == "ambiguous":
                found *= sum(_probability(step, name) for name in step.not_separable)
            else:
                found *= step.chosen_probability
        return float(found)

    @property
    def refits_converged(self) -> float | None:
        """The share of the refits whose taken answer converged at Ipopt's tolerance
        (:attr:`lpm.fit.effect_fit.EffectFitResult.converged`); None when none ran."""
        if not self.refits:
            return None
        return float(np.mean([fit.converged for fit in self.refits]))

    @property
    def effects(self) -> list[str]:
        """The effects of the final model, in the order added."""
        return [effect.name for effect in self.model.effects]

    @property
    def effect(self) -> str:
        """The first effect of the final model, or ``none``."""
        return self.effects[0] if self.effects else "none"

    @property
    def gap_after(self) -> float:
        """Etot of the final model."""
        if self.removed:
            return self.removed[-1]["gap_after"]
        return self.steps[-1].gap_after if self.steps else self.gap_before

    @property
    def candidates(self) -> list[Candidate]:
        """Every candidate of every step."""
        return [c for step in self.steps for c in step.candidates]

    @property
    def warnings(self) -> list[str]:
        """What a user must know about the verdict: first the identification's own warnings
        (a mis-zeroed sensor, a peak the fit misses...); a verification crash the final model
        misses by more than :data:`VERIFICATION_MISS_RMS_M` rms that the verdict allowed (up
        to the rules' ``verification_refusal_rms_m``); a floor above the baseline's Etot, which
        bounds nothing, so a verdict does not rest on it."""
        found = list(self.baseline.warnings)
        refusal_rms_m = self.rules.verification_refusal_rms_m
        for row in self.verification_after:
            error = row["E"]
            rms_m = (error / 1000.0) ** 0.5
            if VERIFICATION_MISS_RMS_M < rms_m <= refusal_rms_m:
                found.append(
                    f"the final model predicts {row['test']} with E {error:.3g} "
                    f"({1e3 * rms_m:.0f} mm rms): within the {1e3 * refusal_rms_m:.0f} mm the "
                    f"verdict {self.verdict} allows, but a miss by a centimetre"
                )
        if self.floor.total > self.gap_before:
            found.append(
                f"the floor (Etot {self.floor.total:.3g}) exceeds the baseline's Etot "
                f"({self.gap_before:.3g}): its refit ended above the fit it should bound, so "
                f"the verdict {self.verdict} is not supported by a floor"
            )
        return found

    def to_dict(self) -> dict[str, Any]:
        """discovery.json: the verdict, effects, the final model's breakpoints
        (``"scaled"`` or ``"absolute"``), confidence and next test; Etot before and
        after; the verification tests before and after; the floor, rules, steps with their
        candidates, what was removed or is unexplained; hint, where and signatures; the
        parameters; notes (the workflow's, then the baseline's) and :attr:`warnings`; then
        what :meth:`from_dict` reads besides: the final model (as model.json), the baseline
        (:meth:`lpm.fit.identify.IdentificationResult.answer_dict`) and every refit's effects,
        parameters and outcome (:func:`lpm.analysis.discovery_json.refit_entry`; each
        candidate names its own by its index, ``refit``), and the identification with the
        other breakpoints (``other_breakpoints``, as model.json; null when not run)."""
        before, after = self.gap_before, self.gap_after
        return {
            "verdict": self.verdict,
            "effects": self.effects,
            "breakpoints": self.model.cest.breakpoints,
            "confidence": self.confidence,
            "confidence_meaning": discovery_json.CONFIDENCE_MEANING,
            "ambiguous_between": self.ambiguous_between,
            "next_test": self.next_test,
            "effect": self.effect,
            "gap_before": before,
            "gap_after": after,
            "gap_shrink": 1.0 - after / before if before > 0 else 0.0,
            "refits": len(self.refits),
            "refits_converged": self.refits_converged,
            "candidates_at_start": [c.effect for c in self.candidates if c.fit.ended_at_start],
            "verification_before": self.verification_before,
            "verification_after": self.verification_after,
            "floor": {
                "total": self.floor.total,
                "scheme": self.floor.scheme,
                "noise": self.floor.noise,
                "margin": self.rules.floor_margin,
            },
            "rules": asdict(self.rules),
            "steps": [step.to_dict(self.refits) for step in self.steps],
            "removed": self.removed,
            "unexplained": self.unexplained,
            "hint": self.hint,
            "where": self.where,
            "signatures": self.signatures,
            "signatures_note": discovery_json.SIGNATURES_NOTE,
            "baseline_parameters": self.baseline.model.parameters,
            "final_parameters": self.model.parameters,
            "final_effect_parameters": dict(self.model.effect_parameters),
            "notes": self.notes + self.baseline.notes,
            "warnings": self.warnings,
            "model": self.model.to_dict(),
            "baseline": self.baseline.answer_dict(),
            "other_breakpoints": (
                None if self.other_breakpoints is None else self.other_breakpoints.to_dict()
            ),
            "refit_results": [discovery_json.refit_entry(fit) for fit in self.refits],
        }

    @classmethod
    def from_dict(
        cls, data: dict[str, Any], source: str = "discovery.json", effects: tuple[Effect, ...] = ()
    ) -> DiscoveryResult:
        """A result from :meth:`to_dict`'s form (discovery.json): every field, the baseline
        without its tests and problem
        (:meth:`lpm.fit.identify.IdentificationResult.from_dict`), the steps without the
        models they compared; the models' effects as for
        :meth:`lpm.model.vehicle.VehicleModel.from_dict`. Bad content raises LpmInputError
        naming ``source``."""
        try:
            baseline = IdentificationResult.from_dict(data["baseline"], source, effects)
            known = known_effects(effects)
            other = data["other_breakpoints"]
            other = None if other is None else VehicleModel.from_dict(other, source, effects)
            bases = {m.cest.breakpoints: m for m in (baseline.model, other) if m is not None}
            refits = [
                discovery_json.refit_result(entry, bases, known, source)
                for entry in data["refit_results"]
            ]
            notes = list(data["notes"])
            own = len(notes) - len(baseline.notes)
            if own < 0 or notes[own:] != baseline.notes:
                raise ValueError("notes: not the workflow's, then the baseline's")
            floor = data["floor"]
            return cls(
                baseline=baseline,
                model=VehicleModel.from_dict(data["model"], source, effects),
                steps=[Step.from_dict(step, refits) for step in data["steps"]],
                verdict=str(data["verdict"]),
                floor=Floor(noise=floor["noise"], scheme=float(floor["scheme"])),
                where=dict(data["where"]),
                signatures=dict(data["signatures"]),
                hint=dict(data["hint"]),
                unexplained=data["unexplained"],
                notes=notes[:own],
                gap_before=float(data["gap_before"]),
                verification_before=list(data["verification_before"]),
                verification_after=list(data["verification_after"]),
                removed=list(data["removed"]),
                refits=refits,
                rules=DecisionRules(**data["rules"]),
                ambiguous_between=list(data["ambiguous_between"]),
                next_test=data["next_test"],
                other_breakpoints=other,
            )
        except LpmInputError:
            raise
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            raise LpmInputError(
                source, f"not a valid discovery file (missing or bad {exc})"
            ) from None


def _effects_of(name: str) -> set[str]:
    """The effects of a set name (:func:`lpm.analysis.selection.set_name`) as a set."""
    return set(effect_set(name).split("+")) - {"none"}


def _breakpoints_text(model: VehicleModel) -> str:
    """What a model's breakpoints follow, in words."""
    if model.cest.breakpoints == "absolute":
        return (
            "breakpoints at the same crush at every speed (curves ending at "
            f"{1e3 * model.cest.c:.0f} mm)"
        )
    return "breakpoints scaled with the crush at each speed (the paper's)"


def _still_held(step: Step, effects: set[str]) -> bool:
    """Whether what a step added is still in the final model: its effect among ``effects``
    (not removed by the backward elimination), or a change of breakpoints."""
    added = (step.added or "").partition("@")[0]
    return added in SWITCH.values() or added in effects


def _lower_text(before: float, after: float) -> str:
    """How much lower ``after`` is than ``before``, in words."""
    return f"{100 * (1 - after / before):.2g} % lower"


def _probability(step: Step, name: str) -> float:
    """The posterior probability of a compared model of a step, by set name."""
    if name == step.current:
        return step.current_probability
    return next(c.probability for c in step.candidates if set_name(c.fit.model) == name)


def candidate_library(
    names: Sequence[str] | None = None, extra: Sequence[Effect] = ()
) -> dict[str, Effect]:
    """The candidates: the library's effects, the installed ``lpm.effects`` entry points' and
    ``extra`` ones, all of them or those named.

    Raises
    ------
    LpmInputError
        For a name that is none of them (the message lists the known ones), or an entry point
        that cannot be used (:func:`lpm.model.registry.known_effects`).
    """
    known = known_effects(extra)
    if not names:
        return known
    unknown = [name for name in names if name not in known]
    if unknown:
        raise LpmInputError(
            "--effects", f"unknown effect(s) {', '.join(unknown)}; known: {', '.join(known)}"
        )
    return {name: known[name] for name in names}


def verification_rows(baseline: IdentificationResult, model: VehicleModel) -> list[dict]:
    """E of a model for each verification test of the baseline (``test``,
    ``impact_speed_kmh``, ``E``)."""
    errors = verification_errors(baseline, model)
    return [
        {"test": d.name, "impact_speed_kmh": d.done.test.impact_speed_kmh, "E": e}
        for d, e in zip(baseline.verification, errors, strict=True)
    ]


def _crashes(model: VehicleModel, baseline: IdentificationResult) -> list[Pulse]:
    """The model's crashes at the identification tests."""
    return [simulate_like(model, data) for data in baseline.identification]


def _inactive(model: VehicleModel, crashes: list[Pulse]) -> list[str]:
    """Why an effect of ``model`` does not act as it describes in its identification crashes
    (:meth:`lpm.model.effects.Effect.inactive`), one reason per such effect: the candidate's and
    those it refitted afresh with it."""
    motion = [(crash.displacement_m, crash.velocity_mps) for crash in crashes]
    found = (
        (effect.name, effect.inactive(model.effect_parameters, model.dt_s, motion))
        for effect in model.effects
    )
    # Each reason names its effect: in a later step's refit it may be one added before.
    return [f"{name}: {reason}" for name, reason in found if reason]


def _run_jobs(
    jobs: list[RefitJob], desc: str, workers: int, progress: bool, ledger: list[EffectFitResult]
) -> dict[str, EffectFitResult]:
    """Run a round's refits with its progress display (one line a refit off a terminal)."""
    bar = progress_bar(len(jobs), desc, "refit", every=1, enabled=progress)
    try:
        return refit_all(jobs, workers, bar, ledger)
    finally:
        bar.close()


def _prune(
    problem: IdentificationProblem,
    model: VehicleModel,
    gap: float,
    floor: Floor,
    baseline: IdentificationResult,
    seed: int | None,
    workers: int,
    progress: bool,
    ledger: list[EffectFitResult],
    rules: DecisionRules,
) -> tuple[VehicleModel, float, list[dict]]:
    """Backward elimination of a model with two or more effects added: each effect is removed
    in turn (the others kept at their values) and the rest refitted from there; the model and
    those without one effect are compared by their evidence, and while the model is not the
    decision odds times as probable as the most probable one without an effect, that one
    replaces it: an effect added in a step may owe its gain to the refit of an earlier one
    spread afresh with it."""
    removed: list[dict] = []
    round_number = 0
    while len(model.effects) >= 2:
        round_number += 1
        jobs = []
        for effect in model.effects:
            own = {p.name for p in effect.parameters}
            reduced = model.with_effects(
                tuple(e for e in model.effects if e is not effect),
                {k: v for k, v in model.effect_parameters.items() if k not in own},
            )
            name = f"(without {effect.name})"
            seed_of = candidate_seed(seed, PRUNE_SEED_STEP + round_number, name)
            jobs.append(RefitJob(name, problem, reduced, (), seed_of, 0))
        fits = _run_jobs(jobs, "discover pruning", workers, progress, ledger)
        compared = {set_name(model): model}
        without = {}
        for effect, job in zip(model.effects, jobs, strict=True):
            fit = fits[job.name]
            if not _inactive(fit.model, _crashes(fit.model, baseline)):
                compared[set_name(fit.model)] = fit.model
                without[set_name(fit.model)] = (effect.name, fit)
        scored, _ = score_models(problem, compared, floor.total, rules.floor_margin * floor.total)
        if len(scored) == 1:
            break
        # Each effect is kept only while claimed at the decision odds against the model
        # without it.
        best = max(without, key=lambda name: scored[name].probability)
        if scored[set_name(model)].probability >= rules.decision_odds * scored[best].probability:
            break
        name, fit = without[best]
        odds = np.exp(scored[set_name(model)].evidence.total - scored[best].evidence.total)
        reason = (
            f"the model with it is {odds:.3g} times as probable as without it given the data "
            f"(an effect is kept at {rules.decision_odds:g} times)"
        )
        removed.append(
            {"effect": name, "gap_before": gap, "gap_after": fit.objective, "reasons": [reason]}
        )
        model, gap = fit.model, fit.objective
    return model, gap, removed


def _compare(
    problem: IdentificationProblem,
    model: VehicleModel,
    candidates: list[Candidate],
    floor: Floor,
    rules: DecisionRules,
) -> tuple[dict, float, str, list[str]]:
    """Score the current model and the candidates that may be compared; fill in each
    candidate's evidence, probability and verdict (:func:`lpm.analysis.selection.select` at
    the decision odds). Returns the scores, the effective samples, the set name selected
    (chosen, or the current model kept) and the set names within the decision odds of it (it
    first)."""
    compared = {set_name(model): model}
    for c in candidates:
        if not c.reasons:
            compared[set_name(c.fit.model)] = c.fit.model
    scored, n_effective = score_models(
        problem, compared, floor.total, rules.floor_margin * floor.total
    )
    probabilities = {name: s.probability for name, s in scored.items()}
    selected, within = select(probabilities, set_name(model), rules.decision_odds)
    for c in candidates:
        if c.reasons:
            continue
        name = set_name(c.fit.model)
        s = scored[name]
        c.log_evidence, c.probability, c.uncertainty = (
            s.evidence.total,
            s.probability,
            s.uncertainty,
        )
        c.evidence_fit, c.evidence_occam = s.evidence.fit, s.evidence.occam
        c.verdict = (
            "chosen" if name == selected else "not separable" if name in within else "less probable"
        )
    return scored, n_effective, selected, within


def _next_test(result_models: dict[str, VehicleModel], baseline: IdentificationResult):
    """The barrier test that best separates the models (:func:`lpm.analysis.next_test.next_test`,
    bands from the identification tests)."""
    metrics = [pulse_metrics(d.done.native) for d in baseline.identification]
    return next_test(result_models, baseline.measured(), measured_metrics=metrics)


def discover(
    identification_paths: Sequence[str],
    verification_paths: Sequence[str] = (),
    *,
    seed: int | None = 0,
    effects: Sequence[str] | None = None,
    extra_effects: Sequence[Effect] = (),
    epochs: int = 268,
    spread_per_parameter: int = SPREAD_STARTS_PER_PARAMETER,
    max_steps: int | None = None,
    workers: int | None = None,
    progress: bool = False,
    read_options: ReadOptions | None = None,
    bounds: Bounds = "auto",
    starts: int = 2,
    integrator: str = DEFAULT_SCHEME,
    rules: DecisionRules = DEFAULT_RULES,
    cest: CestRule = "measured",
) -> DiscoveryResult:
    """Run the workflow (see the module docstring). The result's ``baseline`` is the
    identification's answer as it is, also when its control refit improved it.

    Parameters
    ----------
    identification_paths, verification_paths : sequences of str
        Tests, as for :func:`lpm.fit.identify.identify` (``read_options`` too).
    seed : int or None
        The run's seed: the identification's, and each refit's own derived from it
        (:func:`lpm.fit.effect_fit.candidate_seed`), so the answer does not depend on how the
        refits are scheduled.
    effects : sequence of str, optional
        The candidates by name (default: the library's and ``extra_effects``).
    extra_effects : sequence of Effect
        Candidates besides the library's and the entry points' (e.g. from
        :func:`lpm.model.registry.load_effects`).
    epochs : int
        Epochs of the identification's global stage.
    spread_per_parameter : int
        Spread starts per refit and parameter of the effects (the candidate's and, once the
        model holds effects, theirs, :data:`LATER_STEP_SPREAD` times as many), besides the
        neutral start.
    max_steps : int, optional
        At most this many effects added (default: as many as there are candidates).
    workers : int, optional
        Processes for the refits (default: the cores, or 1 inside a daemonic process such as a
        Dask worker, which may not start children; 1 runs them in this process).
    progress : bool
        Progress of the identification and the refits on stderr.
    bounds : {"auto", "data", "paper"}
        The identification's search box (:func:`lpm.fit.identify.identify`), which every
        refit keeps.
    starts, integrator, cest
        As for :func:`lpm.fit.identify.identify`: the baseline is exactly its answer, and
        every refit keeps its scheme and identifies Cest as it does.
    rules : DecisionRules
        The settings the workflow decides by (default :class:`lpm.analysis.rules.DecisionRules`).
    """
    library = candidate_library(effects, extra_effects)
    if workers is None:
        # A daemonic process (a Dask or multiprocessing worker, as in lpm fleet) may not start
        # children: the refits then run in it (usable_cores is 1 there).
        workers = usable_cores()
    identified = partial(
        identify,
        identification_paths,
        verification_paths,
        seed=seed,
        epochs=epochs,
        read_options=read_options,
        progress=progress,
        integrator=integrator,
        bounds=bounds,
        starts=starts,
    )
    baseline = identified(cest=cest)
    notes: list[str] = []
    problem = baseline.problem
    floor = fit_floor(baseline)
    model = baseline.model
    gap = baseline_gap = float(np.sum(problem.errors_of(model)))
    noise = "no record before impact" if floor.noise is None else f"{floor.noise:.2g}"
    notes.append(
        f"floor of the fit: Etot {floor.total:.3g} (scheme {floor.scheme:.2g}, noise {noise}); "
        f"the baseline's Etot {gap:.5g} is {gap / floor.total:.3g} times it"
    )
    if floor.total > gap:
        notes.append(
            "the floor exceeds the baseline's Etot: its refit ended above the fit it should "
            "bound, so it is no lower reference here and a verdict none does not rest on it"
        )
    steps: list[Step] = []
    refits: list[EffectFitResult] = []  # every refit run, in the order they ended
    remaining = dict(library)
    limit = len(library) if max_steps is None else max_steps
    hint = residual_hint(baseline, model)
    # The other breakpoints' identification, the base of every switch to them.
    # Breakpoints at one crush pair with the run's scaled rule (Cest measured or identified).
    scaled = "identified" if cest == "identified" else "measured"
    rule_after = {scaled: "absolute", "absolute": scaled}
    rule: str | None = cest
    if len({m.impact_speed_kmh for m in problem.measurements}) < 2:
        rule = None  # one speed: both rules are the same model
    bases: dict[str, tuple[IdentificationProblem, VehicleModel]] = {rule: (problem, model)}
    if rule is not None and remaining and limit:
        other = identified(cest=rule_after[rule])
        bases[rule_after[rule]] = (other.problem, other.model)
    tried = {(rule, ())}
    if remaining and limit:
        # The control, first: the paper's model refitted alike. If it beats the identification
        # it is the baseline, and the candidates extend it.
        control_job = RefitJob(CONTROL, problem, model, (), candidate_seed(seed, 1, ""), 0)
        control = _run_jobs([control_job], "discover control", 1, progress, refits)[CONTROL]
        if control.objective < gap * (1 - ROUND_OFF):
            notes.append(
                f"the control refit of the paper's model improved the baseline ({gap:.6g} -> "
                f"{control.objective:.6g}, {_lower_text(gap, control.objective)}); candidates "
                "extend it"
            )
            model, gap = control.model, control.objective
            hint = residual_hint(baseline, model)
    while remaining and len(model.effects) < limit:
        number = len(steps) + 1
        gap_before = gap
        ranked = sorted(remaining, key=lambda name: -hint_share(hint, remaining[name]))
        spread = spread_per_parameter * (LATER_STEP_SPREAD if model.effects else 1)
        jobs = [
            RefitJob(
                name, problem, model, (remaining[name],), candidate_seed(seed, number, name), spread
            )
            for name in ranked
        ]
        held_names = tuple(effect.name for effect in model.effects)
        switch = None
        if rule is not None and (rule_after[rule], held_names) not in tried:
            # The current effects refitted on the other breakpoints' identification.
            switch = SWITCH[rule]
            other_problem, other_base = bases[rule_after[rule]]
            jobs.append(
                RefitJob(
                    switch,
                    other_problem,
                    other_base,
                    model.effects,
                    candidate_seed(seed, number, switch),
                    spread if model.effects else 0,
                )
            )
            tried.add((rule_after[rule], held_names))
        crossed = []
        if switch and not model.effects:
            # The first step tries every candidate with the other breakpoints too: a car of
            # either rule may need its effect before its breakpoints fit.
            for name in ranked:
                crossed.append(f"{name}@{switch}")
                seed_of = candidate_seed(seed, number, crossed[-1])
                jobs.append(
                    RefitJob(
                        crossed[-1], other_problem, other_base, (remaining[name],), seed_of, spread
                    )
                )
                tried.add((rule_after[rule], (name,)))
        if model.effects:
            # The step's control: the current model's effects spread afresh, no new one, with
            # at least as many starts as the candidate with the most parameters.
            held = sum(len(effect.parameters) for effect in model.effects)
            most = max(len(effect.parameters) for effect in remaining.values())
            control_spread = -(-spread * (held + most) // held)
            control_seed = candidate_seed(seed, number, CONTROL)
            jobs.insert(0, RefitJob(CONTROL, problem, model, (), control_seed, control_spread))
        fits = _run_jobs(jobs, f"discover step {number}", workers, progress, refits)
        control = fits.pop(CONTROL, None)
        adopted = (
            control is not None
            and control.objective < gap * (1 - ROUND_OFF)
            and not _inactive(control.model, _crashes(control.model, baseline))
        )
        if adopted:
            notes.append(
                f"step {number}: the current model's effects refitted alike improved it "
                f"({gap:.6g} -> {control.objective:.6g}, {_lower_text(gap, control.objective)}); "
                "the step's candidates are compared with it"
            )
            model, gap = control.model, control.objective
        candidates = [
            Candidate(
                name,
                fit,
                verification_errors(baseline, fit.model),
                reasons=rules.excluded(fit, _inactive(fit.model, _crashes(fit.model, baseline))),
            )
            for name, fit in ((name, fits[name]) for name in [*ranked, *crossed, switch] if name)
        ]
        scored, n_effective, selected, within = _compare(problem, model, candidates, floor, rules)
        current = set_name(model)
        chosen = next((c for c in candidates if c.verdict == "chosen"), None)
        step = Step(
            chosen.effect if chosen else None,
            gap_before,
            gap,
            candidates,
            hint,
            current,
            scored[current].evidence.total,
            scored[current].probability,
            scored[selected].probability,
            within,
            n_effective,
            None if control is None else control.objective,
            adopted,
            {name: s.model for name, s in scored.items()},
        )
        steps.append(step)
        if chosen is None:
            break
        left, model, gap = model, chosen.fit.model, chosen.objective
        added, _, other_rule = chosen.effect.partition("@")
        if chosen.effect == switch or other_rule:
            rule = rule_after[rule]
            problem = bases[rule][0]
            notes.append(
                f"step {number}: {_breakpoints_text(model)} are more probable given the tests "
                f"than {_breakpoints_text(left)}; every later refit keeps them"
            )
        if chosen.effect != switch:
            del remaining[added]
        step.gap_after = gap
        hint = residual_hint(baseline, model)
        if gap <= floor.total:
            # At the floor no extension can fit better (an Etot below it counts as it), and
            # its parameters' Occam factor is at most 1: none can be more probable.
            notes.append(
                f"step {number}: the fit is at its floor (Etot {gap:.3g}, floor "
                f"{floor.total:.3g}): no further extension can be more probable, none refitted"
            )
            break
    model, gap, removed = _prune(
        problem, model, gap, floor, baseline, seed, workers, progress, refits, rules
    )
    if removed:
        hint = residual_hint(baseline, model)
    for entry in removed:
        notes.append(
            f"{entry['effect']} removed at the end: the rest refitted without it leaves Etot "
            f"{entry['gap_after']:.3g} (with it {entry['gap_before']:.3g}); "
            + "; ".join(entry["reasons"])
        )
    mispredicted = rules.mispredicted(baseline, model)
    fitted = gap < rules.floor_margin * floor.total
    # A step's ambiguity concerns the final model only while the effect it added is in it.
    held = {effect.name for effect in model.effects}
    ambiguous = next(
        (step for step in reversed(steps) if step.ambiguous and _still_held(step, held)), None
    )
    if not fitted or mispredicted:
        verdict = "unexplained"
    elif ambiguous is not None:
        verdict = "ambiguous"
    else:
        verdict = "explained" if model.effects else "none"
    for entry in mispredicted:
        notes.append(
            f"{rules.mispredicted_text(entry)}: the model does not explain a crash it has not seen"
        )
    unexplained = None
    if verdict == "unexplained":
        unexplained = unexplained_block(baseline, model, gap, floor, hint, mispredicted, fitted)
        notes.append(
            f"a gap {unexplained['times_floor']:.3g} times the floor remains that no candidate "
            f"explains, largest in {unexplained['test']}, {unexplained['phase']}"
            if not fitted
            else f"unexplained: the identification tests are fitted to "
            f"{unexplained['times_floor']:.3g} times the floor, but the final model mispredicts "
            f"a verification crash, largest in {unexplained['test']}, {unexplained['phase']} "
            f"(among the identification tests largest in "
            f"{unexplained['largest_in_identification']})"
        )
    if not baseline.verification:
        notes.append(
            "no verification test: nothing confirms the choice (a crash the fit has not seen, "
            "--verify, would be predicted by the final model and judged against its band)"
        )
    result = DiscoveryResult(
        baseline=baseline,
        model=model,
        steps=steps,
        verdict=verdict,
        floor=floor,
        where=locate(baseline, baseline.model),
        signatures=signatures(baseline),
        hint=hint,
        unexplained=unexplained,
        notes=notes,
        gap_before=baseline_gap,
        verification_before=verification_rows(baseline, baseline.model),
        verification_after=verification_rows(baseline, model),
        removed=removed,
        refits=refits,
        rules=rules,
        ambiguous_between=ambiguous.effect_sets if verdict == "ambiguous" else [],
        other_breakpoints=bases[rule_after[cest]][1] if len(bases) > 1 else None,
    )
    unsure, names = None, []
    if verdict == "ambiguous":
        unsure, names = ambiguous, list(ambiguous.not_separable)
    confidence = result.confidence
    low = confidence is not None and confidence < rules.decision_probability
    if verdict != "unexplained" and low and not names:
        # The least sure step: its selected model and its most probable rival.
        unsure = min(steps, key=lambda step: step.chosen_probability)
        rivals = [name for name in unsure.compared if name != unsure.not_separable[0]]
        if rivals:
            best = max(rivals, key=lambda name: _probability(unsure, name))
            names = [unsure.not_separable[0], best]
    if names:
        models = {name: unsure.compared[name] for name in names}
        result.next_test = _next_test(models, baseline)
    return result
