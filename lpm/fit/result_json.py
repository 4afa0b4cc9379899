"""An identification's result as JSON and back: :meth:`IdentificationResult.to_dict
<lpm.fit.identify.IdentificationResult.to_dict>` (result.json without the report's comparisons
with the measurements) and ``from_dict``."""

from __future__ import annotations

from collections import Counter
from typing import TYPE_CHECKING, Any

import numpy as np

from lpm.errors import LpmInputError
from lpm.fit.global_stage import GlobalResult
from lpm.fit.local_stage import LocalResult, LocalRun
from lpm.model.effects import Effect
from lpm.model.vehicle import VehicleModel

if TYPE_CHECKING:
    from lpm.fit.identify import IdentificationResult

PRIOR_DEFINITION = {
    "definition": (
        "per curve sqrt(weight) (h4 - h3) / (h4 + h3) share / (1 - p + share) appended to the "
        "residuals (spring p2_s, k3_s, k4_s; damper p4_s, c3_s, c4_s); a last height doubling "
        "at Cest costs the Etot of an rms miss of end_prior_mm over the identification tests; "
        "the runs are ranked by Etot plus the prior, every objective reported is Etot (Eq. 8)"
    )
}

OPTIMALITY_DEFINITION = (
    "Ipopt's first-order optimality error at the last iterate of the answer's last smoothing "
    "step (the larger of its dual and primal infeasibility), on the NLP as Ipopt solved it "
    "(its objective Etot plus the end prior, when there is one)"
)


def local_status(local: LocalResult) -> str:
    """The local stage's status in a few words: the best run's last Ipopt status, then how
    many runs ended with each status ("Solve_Succeeded (best); runs: 3 Solve_Succeeded, 1
    Error_In_Step_Computation"), or that every run failed."""
    counts = Counter(run.statuses[-1] for run in local.runs if run.statuses)
    runs = ", ".join(f"{n} {status}" for status, n in sorted(counts.items(), key=lambda i: -i[1]))
    if not runs:
        return "not run"
    best = local.best
    if best is None:
        return f"failed; runs: {runs}"
    return f"{best.statuses[-1]} (best); runs: {runs}"


def _finite(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def _number(value: float | None) -> float:
    return float("nan") if value is None else float(value)


def _choice(result: IdentificationResult, stage: str) -> dict[str, Any]:
    """Whether the stage's best was feasible, used, and why."""
    choice = result.stage_choice.get(stage)
    if choice is None:
        return {"best_feasible": None, "used": False, "why": "no usable point"}
    return {"best_feasible": choice["feasible"], "used": choice["used"], "why": choice["why"]}


def _global_stage(result: IdentificationResult, g: GlobalResult) -> dict[str, Any]:
    return {
        "name": "global",
        "objective": g.objective,
        "evaluations": g.evaluations,
        "epochs": g.epochs,
        "seconds": g.seconds,
        "status": g.status,
        **_choice(result, "global"),
        "values": g.values.tolist(),
        "population": g.population.tolist(),
        "population_objective": g.population_objective.tolist(),
    }


def _run(run: LocalRun, with_prior: bool) -> dict[str, Any]:
    return {
        "start_objective": run.start_objective,
        "objective": run.objective,
        "iterations": run.iterations,
        "ipopt_status": run.statuses,
        "succeeded": run.succeeded,
        "usable": run.usable,
        "converged": run.converged,
        "optimality": _finite(run.optimality),
        "kept_start": run.kept_start,
        "start_gain": run.start_gain,
        "seconds": run.seconds,
        **({"prior": run.prior} if with_prior else {}),
        "values": run.values.tolist(),
    }


def _local_stage(result: IdentificationResult, local: LocalResult) -> dict[str, Any]:
    best = local.best
    return {
        "name": "local",
        "objective": best.objective if best is not None else float("nan"),
        "iterations": sum(run.iterations for run in local.runs),
        "seconds": local.seconds,
        "status": local_status(local),
        "converged": bool(best is not None and best.converged),
        "optimality": _finite(best.optimality) if best is not None else None,
        "optimality_definition": OPTIMALITY_DEFINITION,
        "converged_share": sum(run.converged for run in local.runs) / len(local.runs)
        if local.runs
        else 0.0,
        **_choice(result, "local"),
        **({"end_prior": {**local.prior, **PRIOR_DEFINITION}} if local.prior else {}),
        "runs": [_run(run, local.prior is not None) for run in local.runs],
    }


def to_dict(result: IdentificationResult) -> dict[str, Any]:
    """The JSON form of a result computed in this process (its tests and problem at hand):
    the answer's parameters and model, Etot per test, E per verification test, every stage
    with its points, how the answer was chosen, Cest, notes and warnings."""
    per_test = result.per_test_errors()
    total = float(np.sum(per_test))
    cest = result.model.cest
    stages = []
    if result.global_result is not None:
        stages.append(_global_stage(result, result.global_result))
    if result.local_result is not None:
        stages.append(_local_stage(result, result.local_result))
    return {
        "parameters": result.model.parameters,
        "objective": {
            "total": total,
            "per_test": [
                {
                    "test": data.name,
                    "impact_speed_kmh": data.done.test.impact_speed_kmh,
                    "E": float(e),
                    "share": float(e / total) if total > 0 else 0.0,
                    "share_percent": float(100 * e / total) if total > 0 else 0.0,
                }
                for data, e in zip(result.identification, per_test, strict=True)
            ],
        },
        "verification": [
            {"test": data.name, "impact_speed_kmh": data.done.test.impact_speed_kmh, "E": float(e)}
            for data, e in zip(result.verification, result.verification_errors(), strict=True)
        ],
        "stages": stages,
        "chosen_stage": result.chosen_stage,
        "stage_choice": result.stage_choice,
        "cest": {"a": cest.a, "b": cest.b, "c": cest.c, "r2": cest.r2, "note": result.cest_note},
        "mass_kg": result.model.mass_kg,
        "dt_s": result.model.dt_s,
        "integrator": result.model.integrator,
        "seed": result.seed,
        "seconds": result.seconds,
        "tests": [data.path for data in result.identification],
        "verification_tests": [data.path for data in result.verification],
        "free_parameters": result.problem.free_names,
        "constraints": [f"{a} <= {b}" for a, b in result.problem.physics],
        "model": result.model.to_dict(),
        "notes": result.notes,
        "warnings": result.warnings,
    }


def _global_result(stage: dict[str, Any]) -> GlobalResult:
    return GlobalResult(
        values=np.array(stage["values"], dtype=float),
        objective=float(stage["objective"]),
        population=np.array(stage["population"], dtype=float),
        population_objective=np.array(stage["population_objective"], dtype=float),
        evaluations=int(stage["evaluations"]),
        epochs=int(stage["epochs"]),
        seconds=float(stage["seconds"]),
        status=str(stage["status"]),
    )


def _local_result(stage: dict[str, Any]) -> LocalResult:
    runs = [
        LocalRun(
            start_objective=float(run["start_objective"]),
            values=np.array(run["values"], dtype=float),
            objective=float(run["objective"]),
            iterations=int(run["iterations"]),
            statuses=list(run["ipopt_status"]),
            seconds=float(run["seconds"]),
            optimality=_number(run["optimality"]),
            kept_start=bool(run["kept_start"]),
            prior=float(run.get("prior", 0.0)),
            start_gain=float(run["start_gain"]),
        )
        for run in stage["runs"]
    ]
    prior = stage.get("end_prior")
    if prior is not None:
        prior = {key: value for key, value in prior.items() if key not in PRIOR_DEFINITION}
    return LocalResult(runs=runs, seconds=float(stage["seconds"]), prior=prior)


def from_dict(
    cls: type[IdentificationResult],
    data: dict[str, Any],
    source: str = "result.json",
    effects: tuple[Effect, ...] = (),
) -> IdentificationResult:
    """A result from its JSON form: every field but those of the data, which the file does not
    hold (``problem`` None, no ``identification`` and ``verification`` tests; their paths are
    ``data["tests"]`` and ``data["verification_tests"]``). Bad content raises LpmInputError
    naming ``source``."""
    try:
        stages = {stage["name"]: stage for stage in data["stages"]}
        model = VehicleModel.from_dict(data["model"], source, effects)
        return cls(
            model=model,
            problem=None,
            identification=[],
            verification=[],
            global_result=_global_result(stages["global"]) if "global" in stages else None,
            local_result=_local_result(stages["local"]) if "local" in stages else None,
            chosen_stage=str(data["chosen_stage"]),
            seed=data["seed"],
            seconds=float(data["seconds"]),
            cest_note=str(data["cest"]["note"]),
            notes=list(data["notes"]),
            warnings=list(data["warnings"]),
            stage_choice=dict(data["stage_choice"]),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise LpmInputError(source, f"not a valid result file (missing or bad {exc})") from None
