"""Stage 1: the paper's global search, hybrid Firefly / Harmony Search on the exact model."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

import metaheur
from lpm.fit.problem import PAPER_CONSTRAINTS, IdentificationProblem

PAPER_EPOCHS = 268


@dataclass
class GlobalResult:
    """Outcome of stage 1.

    Attributes
    ----------
    theta : numpy.ndarray
        Best parameter vector (18).
    objective : float
        Its Etot on the exact model (penalty excluded: the best is feasible for Eq. 10-11).
    population : numpy.ndarray
        Final fireflies (P, 18), best first.
    population_objective : numpy.ndarray
        Their penalised objective.
    evaluations, epochs : int
        Work done.
    seconds : float
        Wall time.
    status : str
        How the search ended.
    """

    theta: np.ndarray
    objective: float
    population: np.ndarray
    population_objective: np.ndarray
    evaluations: int
    epochs: int
    seconds: float
    status: str


def run_global(
    problem: IdentificationProblem,
    *,
    seed: int | None,
    epochs: int = PAPER_EPOCHS,
    progress: bool = False,
    options: metaheur.HybridOptions | None = None,
) -> GlobalResult:
    """Hybrid Firefly / HS with the paper's settings, Table 1 bounds and the paper's penalty for
    p2 >= p1 and p4 >= p3; the population is evaluated with one ``simulate_many`` per test and
    epoch."""
    started = time.perf_counter()
    free = problem.free

    def objective(values: np.ndarray) -> np.ndarray:
        return problem.total_error(problem.full(values))

    def paper_constraints(values: np.ndarray) -> np.ndarray:
        return problem.violations(problem.full(values), PAPER_CONSTRAINTS)

    result = metaheur.minimize(
        objective,
        problem.lower[free],
        problem.upper[free],
        method="hybrid",
        seed=seed,
        max_epochs=epochs,
        constraints=[paper_constraints],
        vectorized=True,
        progress=progress,
        options=options,
    )
    state = result.state
    ranked = np.lexsort((state.fitness[:, 1], state.fitness[:, 0]))
    population = problem.full(
        problem.lower[free] + state.positions[ranked] * (problem.upper[free] - problem.lower[free])
    )
    theta = problem.full(result.x)[0]
    return GlobalResult(
        theta=theta,
        objective=float(problem.total_error(theta)[0]),
        population=population,
        population_objective=state.fitness[ranked, 1],
        evaluations=result.nfev,
        epochs=result.nit,
        seconds=time.perf_counter() - started,
        status=result.message,
    )
