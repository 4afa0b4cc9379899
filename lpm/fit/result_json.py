"""The stages of an identification as JSON and back, for
:meth:`lpm.fit.identify.IdentificationResult.to_dict` and ``from_dict``."""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np

from lpm.fit.global_stage import GlobalResult
from lpm.fit.local_stage import LocalResult, LocalRun

PRIOR_DEFINITION = {
    "definition": (
        "per curve sqrt(weight) (h4 - h3) / (h4 + h3) share / (1 - p + share) appended to the "
        "residuals (spring p2_s, k3_s, k4_s; damper p4_s, c3_s, c4_s); a last height doubling "
        "at Cest costs the Etot of an rms miss of end_prior_mm over the identification tests; "
        "where Cest is identified, per identified Cest sqrt(cest_weight) (C - low) / (high - low) "
        "(low, high its bounds), Cest at the top of its range costing the Etot of an rms miss "
        "of cest_prior_mm; the runs are ranked by Etot plus the prior, every objective "
        "reported is Etot (Eq. 8)"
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


def _choice(choice: dict[str, Any] | None) -> dict[str, Any]:
    """Whether the stage's best was feasible, used, and why."""
    if choice is None:
        return {"best_feasible": None, "used": False, "why": "no usable point"}
    return {"best_feasible": choice["feasible"], "used": choice["used"], "why": choice["why"]}


def global_stage(g: GlobalResult, choice: dict[str, Any] | None) -> dict[str, Any]:
    """The global stage's entry of result.json's ``stages`` (``choice``: how its best fared
    in the choice of the answer)."""
    return {
        "name": "global",
        "objective": g.objective,
        "evaluations": g.evaluations,
        "epochs": g.epochs,
        "seconds": g.seconds,
        "status": g.status,
        **_choice(choice),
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


def local_stage(local: LocalResult, choice: dict[str, Any] | None) -> dict[str, Any]:
    """The local stage's entry, with every run."""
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
        **_choice(choice),
        **({"end_prior": {**local.prior, **PRIOR_DEFINITION}} if local.prior else {}),
        "runs": [_run(run, local.prior is not None) for run in local.runs],
    }


def global_result(stage: dict[str, Any]) -> GlobalResult:
    """The global stage's result from its entry."""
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


def local_result(stage: dict[str, Any]) -> LocalResult:
    """The local stage's result, every run, from its entry."""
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
