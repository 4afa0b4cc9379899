"""Leave-one-crash-out prediction of the identification crashes: how well a model fitted at
some impact speeds predicts a crash at another, which is what the breakpoints' rule decides.

Each identification crash whose speed lies between the others' (:func:`interior`: the others
interpolate to it) is left out in turn: the model is refitted on the others, from its own
values, with Cest as the others' measured crushes give it (:func:`training_cest`); its scaling
knots at the left-out speed, which no other crash informs, are held, and then fitted alone to
the left-out crash (a global search over their bounds, then Ipopt: the crash's own force
scale; its shape, breakpoints and effects are the others'). The left-out crashes' E (Eq. 9)
score the model. Two models are compared by their pseudo-Bayes factor (the product of their
left-out crashes' predictive densities, Geisser and Eddy 1979) under the noise model of the
evidence (:func:`lpm.analysis.selection.score_models`: one variance, the ceiling over the
samples, and the effective samples)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from lpm.analysis.refits import RefitJob
from lpm.fit.cest import fit_cest
from lpm.fit.effect_fit import EffectFitResult, candidate_seed
from lpm.fit.problem import IdentificationProblem
from lpm.model.parameters import DAMPER_SCALING, SPRING_SCALING, Cest
from lpm.model.vehicle import VehicleModel

# The seeds' step number of the leave-one-out refits: past any step's and pruning round's.
HELD_OUT_SEED_STEP = 2000
# Epochs of the global search over the left-out crash's own knots before Ipopt: refitted on
# the others, the heights whose products with those knots make the crash's forces change, so
# the knots' start (the full fit's) may lie far from the left-out crash's optimum.
PREDICTION_EPOCHS = 40

Runner = Callable[[list[RefitJob], str], dict[str, EffectFitResult]]


@dataclass(frozen=True)
class HeldOutScore:
    """The left-out identification crashes' E of each model compared and their pseudo-Bayes
    factor.

    Attributes
    ----------
    errors : dict of str to list of float
        E (Eq. 9) of each left-out crash, by model set name, in the tests' order.
    tests : list of str
        The crashes left out (:func:`interior`), in that order.
    log_odds : float
        ln of the pseudo-Bayes factor of ``preferred`` against ``other``
        (``n_effective / ceiling`` times half the difference of their summed E).
    preferred, other : str
        The set names compared, the one predicting better first.
    """

    errors: dict[str, list[float]]
    tests: list[str]
    log_odds: float
    preferred: str
    other: str

    def to_dict(self) -> dict:
        """The JSON form (a step's ``held_out`` entry)."""
        return {
            "tests": self.tests,
            "errors": self.errors,
            "log_odds": self.log_odds,
            "preferred": self.preferred,
            "other": self.other,
        }

    @classmethod
    def from_dict(cls, data: dict) -> HeldOutScore:
        """Read back :meth:`to_dict`."""
        return cls(
            {name: [float(e) for e in errors] for name, errors in data["errors"].items()},
            list(data["tests"]),
            float(data["log_odds"]),
            str(data["preferred"]),
            str(data["other"]),
        )


def training_cest(cest: Cest, speeds_kmh: Sequence[float], crushes_m: Sequence[float]) -> Cest:
    """Cest as the training crashes give it under ``cest``'s rule: at their deepest crush
    (breakpoints at one crush), or the curve through their crushes (:func:`fit_cest`)."""
    if cest.breakpoints == "absolute":
        return Cest.deepest(max(crushes_m))
    return fit_cest(speeds_kmh, crushes_m)[0]


def interior(problem: IdentificationProblem) -> list[int]:
    """The crashes whose impact speed lies strictly between the other crashes' speeds: those
    the others predict by interpolation, the use the model claims (beyond its identification
    speeds it warns of extrapolation). None with fewer than three speeds."""
    speeds = [m.impact_speed_kmh for m in problem.measurements]
    inside = []
    for i, speed in enumerate(speeds):
        others = speeds[:i] + speeds[i + 1 :]
        if others and min(others) < speed < max(others):
            inside.append(i)
    return inside


def _knots_at(model: VehicleModel, speed_kmh: float, others_kmh: Sequence[float]) -> list[int]:
    """The scaling knots (damper and spring) at ``speed_kmh`` that no other crash's speed
    shares: only the left-out crash informs them."""
    if any(np.isclose(speed_kmh, other) for other in others_kmh):
        return []
    return [
        block.start + j
        for j, knot in enumerate(model.scaling_speeds_kmh)
        if np.isclose(knot, speed_kmh)
        for block in (DAMPER_SCALING, SPRING_SCALING)
    ]


def _with_free(model: VehicleModel, free: Mapping[int, bool]) -> VehicleModel:
    """``model`` with the parameters of ``free``'s indices made free or held."""
    info = list(model.parameter_info)
    for index, is_free in free.items():
        info[index] = replace(info[index], free=is_free)
    return replace(model, parameter_info=tuple(info))


def _held_out_errors(
    problem: IdentificationProblem,
    models: Mapping[str, VehicleModel],
    crushes_m: Sequence[float],
    tests: Sequence[str],
    seed: int | None,
    run: Runner,
) -> dict[str, list[float]]:
    """E of each :func:`interior` crash left out, by model, in their order."""
    measurements = problem.measurements
    speeds = [m.impact_speed_kmh for m in measurements]
    planned: list[tuple[str, int, list[int], RefitJob]] = []
    left_out = interior(problem)
    for name, model in models.items():
        for i in left_out:
            others = [k for k in range(len(measurements)) if k != i]
            held = _knots_at(model, speeds[i], [speeds[k] for k in others])
            cest = training_cest(
                model.cest, [speeds[k] for k in others], [crushes_m[k] for k in others]
            )
            template = _with_free(replace(model, cest=cest), dict.fromkeys(held, False))
            subset = replace(
                problem, template=template, measurements=[measurements[k] for k in others]
            )
            job = f"{name} without {tests[i]}"
            seed_of = candidate_seed(seed, HELD_OUT_SEED_STEP, job)
            planned.append((name, i, held, RefitJob(job, subset, template, (), seed_of, 0)))
    trained = run([job for *_, job in planned], "discover held-out crashes")
    found: dict[tuple[str, int], float] = {}
    predictions: dict[tuple[str, int], RefitJob] = {}
    for name, i, held, job in planned:
        model = trained[job.name].model
        # Only the left-out crash's own knots are fitted to it.
        free = {k: k in held for k in range(len(model.parameter_info))}
        alone = replace(problem, template=_with_free(model, free), measurements=[measurements[i]])
        if held:
            label = f"{job.name}: predicted"
            seed_of = candidate_seed(seed, HELD_OUT_SEED_STEP, label)
            predictions[name, i] = RefitJob(
                label, alone, alone.template, (), seed_of, 0, PREDICTION_EPOCHS
            )
        else:
            found[name, i] = float(np.sum(alone.errors_of(model)))
    if predictions:
        predicted = run(list(predictions.values()), "discover held-out predictions")
        found.update({key: predicted[job.name].objective for key, job in predictions.items()})
    return {name: [found[name, i] for i in interior(problem)] for name in models}


def held_out_score(
    problem: IdentificationProblem,
    models: Mapping[str, VehicleModel],
    crushes_m: Sequence[float],
    tests: Sequence[str],
    *,
    n_effective: float,
    ceiling: float,
    seed: int | None,
    run: Runner,
) -> HeldOutScore:
    """Two models' :func:`interior` crashes left out and predicted (see the module
    docstring), and their pseudo-Bayes factor: each crash's predictive density Gaussian with
    the evidence's shared noise variance (``ceiling`` over the samples), its samples weighted
    by ``n_effective`` over them, so that its ln is ``n_effective / ceiling`` times half the
    difference of the models' summed E.

    ``crushes_m`` and ``tests`` are the measured maximum crushes and names of the problem's
    crashes; ``run`` runs a round of refits (results by job name).
    """
    if len(models) != 2:
        raise ValueError(f"held_out_score compares two models, not {len(models)}")
    errors = _held_out_errors(problem, models, crushes_m, tests, seed, run)
    (a, errors_a), (b, errors_b) = errors.items()
    log_odds = 0.5 * n_effective / ceiling * (float(np.sum(errors_b)) - float(np.sum(errors_a)))
    preferred, other = (a, b) if log_odds >= 0 else (b, a)
    return HeldOutScore(
        {name: errors[name] for name in (preferred, other)},
        [tests[i] for i in interior(problem)],
        abs(log_odds),
        preferred,
        other,
    )
