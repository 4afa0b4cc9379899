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
    values : numpy.ndarray
        Best parameter vector (every parameter of the model).
    objective : float
        Its Etot on the exact model (penalty excluded: the best is feasible for Eq. 10-11).
    population : numpy.ndarray
        Final fireflies (P, parameters), best first.
    population_objective : numpy.ndarray
        Their penalised objective.
    evaluations, epochs : int
        Work done.
    seconds : float
        Wall time.
    status : str
        How the search ended.
    """

    values: np.ndarray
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
    constraints: tuple[tuple[str, str], ...] = PAPER_CONSTRAINTS,
    initial: np.ndarray | None = None,
) -> GlobalResult:
    """Hybrid Firefly / HS with the paper's settings over the free parameters within their
    bounds, with the paper's penalty for the ``constraints`` (default the paper's own, p2 >= p1
    and p4 >= p3); the population is evaluated in one batch per test and epoch
    (``simulate_many`` for the paper's model). Cest is held at the template's (refined Cest
    values are the Ipopt stage's: every firefly with its own Cest would be simulated alone);
    the answer and the population are the problem's vectors. ``initial``: the problem's
    vectors (rows) put into the first population."""
    started = time.perf_counter()
    held = problem.fixed_cest()
    names = set(held.names)
    constraints = tuple(pair for pair in constraints if set(pair) <= names)
    free = held.free

    def objective(values: np.ndarray) -> np.ndarray:
        return held.total_error(held.full(values))

    def violations(values: np.ndarray) -> np.ndarray:
        return held.violations(held.full(values), constraints)

    result = metaheur.minimize(
        objective,
        held.lower[free],
        held.upper[free],
        method="hybrid",
        seed=seed,
        max_epochs=epochs,
        constraints=[violations],
        vectorized=True,
        progress=progress,
        options=options,
        initial=None if initial is None else np.atleast_2d(initial)[:, : held.n_model][:, free],
    )
    state = result.state
    ranked = np.lexsort((state.fitness[:, 1], state.fitness[:, 0]))
    population = held.full(
        held.lower[free] + state.positions[ranked] * (held.upper[free] - held.lower[free])
    )
    best = held.full(result.x)[0]
    return GlobalResult(
        values=problem.lift(best)[0],
        objective=float(held.total_error(best)[0]),
        population=problem.lift(population),
        population_objective=state.fitness[ranked, 1],
        evaluations=result.nfev,
        epochs=result.nit,
        seconds=time.perf_counter() - started,
        status=result.message,
    )
