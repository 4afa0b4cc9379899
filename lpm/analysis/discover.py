"""The discrepancy workflow: find where the model and the measurement disagree, name the missing
effects one after another, add them, refit, and say what is left.

1. The baseline is the two-stage identification (:func:`lpm.fit.identify.identify`, exactly its
   answer); the *floor* of its fit (:func:`lpm.analysis.floor.fit_floor`) is what sensor noise
   and the model's scheme would leave had the model the right physics.
2. Within the rules' ``floor_margin`` times its floor there is nothing to explain: ``none``.
3. Otherwise the model is first refitted alike (the *control*: if it beats the identification,
   the candidates extend it), then a *step* refits every remaining candidate effect on the
   current model (:func:`lpm.fit.effect_fit.fit_effect`, among its starts the current model
   itself: every candidate is nested, so none ends worse than its base), in the order of the
   residual hint (:func:`lpm.analysis.hint.residual_hint`), and judges each by the decision
   rules (:class:`lpm.analysis.rules.DecisionRules`); of the accepted ones, one is added.
4. Steps go on while the fit is above its floor and a candidate is accepted; a later step also
   refits the current model's effects spread afresh (its control), so that a candidate is
   credited only with what its own effect adds. With two or more effects added, a backward
   elimination ends the search (:func:`_prune`).
5. The verdict is ``explained`` when what is left is within the margin and the final model
   predicts every verification crash (``none`` alike when nothing was added), else
   ``unexplained``, with where the gap lives and what it looks like
   (:func:`lpm.analysis.where.unexplained_block`).

The hint and the signatures decide nothing: the hint orders the refits, the signatures are
descriptive.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from lpm.analysis.floor import Floor, fit_floor
from lpm.analysis.hint import hint_share, residual_hint
from lpm.analysis.refits import RefitJob, refit_all
from lpm.analysis.rules import DEFAULT_RULES, Candidate, DecisionRules, verification_errors
from lpm.analysis.where import locate, signatures, unexplained_block
from lpm.errors import LpmInputError
from lpm.fit import DEFAULT_SCHEME, usable_cores
from lpm.fit.effect_fit import (
    ROUND_OFF,
    SPREAD_STARTS_PER_PARAMETER,
    EffectFitResult,
    candidate_seed,
)
from lpm.fit.identify import Bounds, IdentificationResult, identify, simulate_like
from lpm.fit.problem import IdentificationProblem
from lpm.io.reader import ReadOptions
from lpm.model.effects import Effect
from lpm.model.registry import known_effects
from lpm.model.vehicle import VehicleModel
from lpm.signal.pulse import Pulse
from metaheur.progress import progress_bar

# A later step spreads the current model's effects afresh with the candidate's, with this many
# times the starts per parameter (an effect fitted without the one still missing may sit in a
# wrong basin).
LATER_STEP_SPREAD = 2
CONTROL = "(control)"  # the refit of a model as it is, without a new effect
PRUNE_SEED_STEP = 1000  # the pruning rounds' seeds: past any step's number


@dataclass
class Step:
    """One round: the candidates refitted on the current model and the one added, if any."""

    added: str | None
    gap_before: float
    gap_after: float
    candidates: list[Candidate]
    hint: dict
    # Candidates that met every rule but were not added (a better or equal fit was): the data
    # do not single out the one added.
    rivals: list[Candidate] = field(default_factory=list)
    # Etot of the step's control (a later step's refit of the current model's effects alone;
    # None in the first step) and whether it became the current model the candidates were
    # judged against (their ``base_objective`` stays the model they extend).
    control_objective: float | None = None
    control_adopted: bool = False


@dataclass
class DiscoveryResult:
    """What the workflow found.

    ``verdict`` is ``none`` (the baseline was at its floor), ``explained`` (effects were added
    and what is left is within the floor's margin) or ``unexplained`` (a gap above the floor
    remains that no candidate explains, or the final model mispredicts a verification crash;
    ``unexplained`` then says where and what it looks like).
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
    # Effects added in a step and removed at the end (:func:`_prune`): each with its name
    # (``effect``), Etot with it (``gap_before``) and refitted without it (``gap_after``), and
    # the rules the model with it failed against the model without it (``reasons``).
    removed: list[dict] = field(default_factory=list)
    refits: list[EffectFitResult] = field(default_factory=list)
    rules: DecisionRules = DEFAULT_RULES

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
        gone = {entry["effect"] for entry in self.removed}
        return [step.added for step in self.steps if step.added and step.added not in gone]

    @property
    def effect(self) -> str:
        """The first effect added, or ``none``."""
        return self.effects[0] if self.effects else "none"

    @property
    def gap_before(self) -> float:
        """Etot of the baseline."""
        return float(np.sum(self.baseline.problem.errors_of(self.baseline.model)))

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
    in turn (the others kept at their values) and the rest refitted from there; the model with
    it is judged as a candidate extending the model without it
    (:meth:`lpm.analysis.rules.DecisionRules.judge`), and the effect whose removal costs least
    among those that fail is removed, until every remaining one passes: an effect added in a
    step may owe its gain to the refit of an earlier one spread afresh with it."""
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
            jobs.append(
                RefitJob(
                    name,
                    problem,
                    reduced,
                    (),
                    candidate_seed(seed, PRUNE_SEED_STEP + round_number, name),
                    0,
                )
            )
        fits = _run_jobs(jobs, "discover pruning", workers, progress, ledger)
        crashes = _crashes(model, baseline)
        per_test, verification = problem.errors_of(model), verification_errors(baseline, model)
        failing = []
        for effect, job in zip(model.effects, jobs, strict=True):
            without = fits[job.name]
            fit = EffectFitResult(model, gap, per_test, [], 0.0, without.objective)
            judged = rules.judge(
                effect.name,
                fit,
                without.objective,
                floor,
                verification,
                verification_errors(baseline, without.model),
                _inactive(model, crashes),
            )
            if judged.reasons and not _inactive(without.model, _crashes(without.model, baseline)):
                failing.append((without, effect.name, judged.reasons))
        if not failing:
            break
        without, name, reasons = min(failing, key=lambda item: item[0].objective)
        removed.append(
            {"effect": name, "gap_before": gap, "gap_after": without.objective, "reasons": reasons}
        )
        model, gap = without.model, without.objective
    return model, gap, removed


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
) -> DiscoveryResult:
    """Run the workflow (see the module docstring).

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
    starts, integrator
        As for :func:`lpm.fit.identify.identify`: the baseline is exactly its answer, and
        every refit keeps its scheme.
    rules : DecisionRules
        The settings the workflow decides by (default :class:`lpm.analysis.rules.DecisionRules`).
    """
    library = candidate_library(effects, extra_effects)
    if workers is None:
        # A daemonic process (a Dask or multiprocessing worker, as in lpm fleet) may not start
        # children: the refits then run in it (usable_cores is 1 there).
        workers = usable_cores()
    baseline = identify(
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
    notes: list[str] = []
    problem = baseline.problem
    floor = fit_floor(baseline)
    model = baseline.model
    gap = float(np.sum(problem.errors_of(model)))
    noise = "no record before impact" if floor.noise is None else f"{floor.noise:.2g}"
    notes.append(
        f"floor of the fit: Etot {floor.total:.3g} (scheme {floor.scheme:.2g}, noise {noise}); "
        f"the baseline's Etot {gap:.3g} is {gap / floor.total:.3g} times it"
    )
    if floor.total > gap:
        notes.append(
            "the floor exceeds the baseline's Etot: its refit ended above the fit it should "
            "bound, so it is no lower reference here and a verdict none rests on it"
        )
    steps: list[Step] = []
    refits: list[EffectFitResult] = []  # every refit run, in the order they ended
    remaining = dict(library)
    limit = len(library) if max_steps is None else max_steps
    hint = residual_hint(baseline, model)
    if gap >= rules.floor_margin * floor.total and remaining and limit:
        # The control, first: the paper's model refitted alike. If it beats the identification
        # it is the baseline, and the candidates extend it.
        control_job = RefitJob(CONTROL, problem, model, (), candidate_seed(seed, 1, ""), 0)
        control = _run_jobs([control_job], "discover control", 1, progress, refits)[CONTROL]
        if control.objective < gap * (1 - ROUND_OFF):
            notes.append(
                f"the control refit of the paper's model improved the baseline ({gap:.4g} -> "
                f"{control.objective:.4g}); candidates extend it and must beat it"
            )
            model, gap = control.model, control.objective
            baseline = replace(baseline, model=model)
            hint = residual_hint(baseline, model)
    added = False
    while rules.search_on(gap, floor, added) and remaining and len(steps) < limit:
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
            and control.objective < gap
            and not _inactive(control.model, _crashes(control.model, baseline))
        )
        if adopted:
            notes.append(
                f"step {number}: the current model's effects refitted alike improved it "
                f"({gap:.4g} -> {control.objective:.4g}); candidates must beat it"
            )
            model, gap = control.model, control.objective
        base_verification = verification_errors(baseline, model)
        candidates = [
            rules.judge(
                name,
                fit,
                gap,
                floor,
                verification_errors(baseline, fit.model),
                base_verification,
                _inactive(fit.model, _crashes(fit.model, baseline)),
            )
            for name, fit in ((name, fits[name]) for name in ranked)
        ]
        accepted = [c for c in candidates if not c.reasons]
        chosen = rules.choose(accepted)
        rivals = [c for c in accepted if c is not chosen]
        if chosen is not None:
            chosen.verdict = "chosen"
            model, gap = chosen.fit.model, chosen.objective
            del remaining[chosen.effect]
            added = True
        added = chosen.effect if chosen else None
        control_objective = None if control is None else control.objective
        steps.append(
            Step(added, gap_before, gap, candidates, hint, rivals, control_objective, adopted)
        )
        hint = residual_hint(baseline, model)
        if chosen is None:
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
    if fitted and not mispredicted:
        verdict = "explained" if any(step.added for step in steps) else "none"
    else:
        verdict = "unexplained"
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
            "no verification test: the verdict rests on the identification tests alone (a "
            "crash the fit has not seen, --verify, would also be judged against the model's "
            "band)"
        )
    return DiscoveryResult(
        baseline,
        model,
        steps,
        verdict,
        floor,
        locate(baseline, baseline.model),
        signatures(baseline),
        hint,
        unexplained,
        notes,
        removed,
        refits,
        rules,
    )
