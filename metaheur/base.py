"""What every population algorithm shares: its state, the initial population, the best point."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from metaheur.task import Task, better, order


@dataclass
class State:
    """Everything a run needs to continue: save it, load it, and the run goes on unchanged.

    Attributes
    ----------
    method : str
        The algorithm's name.
    positions : numpy.ndarray
        Population in the unit box, shape (n, D).
    fitness : numpy.ndarray
        Rows (violation, cost) of the population.
    alpha : float
        Current random step of the Firefly move (unused by Harmony Search).
    epoch : int
        Epochs completed after the initial population.
    nfev : int
        Evaluations so far, the initial population included.
    best_position, best_fitness : numpy.ndarray
        The best point ever evaluated (unit box) and its fitness.
    history : list of float
        Best cost after each epoch.
    rng_state : dict
        State of the run's random generator when the state was taken.
    """

    method: str
    positions: np.ndarray
    fitness: np.ndarray
    alpha: float
    epoch: int = 0
    nfev: int = 0
    best_position: np.ndarray = field(default_factory=lambda: np.empty(0))
    best_fitness: np.ndarray = field(default_factory=lambda: np.array([np.inf, np.inf]))
    history: list[float] = field(default_factory=list)
    rng_state: dict[str, Any] = field(default_factory=dict)

    def consider(self, positions: np.ndarray, fitness: np.ndarray) -> None:
        """Remember the best of newly evaluated points."""
        if fitness.shape[0] == 0:
            return
        best = order(fitness)[0]
        if self.best_position.size == 0 or better(fitness[best], self.best_fitness):
            self.best_position = positions[best].copy()
            self.best_fitness = fitness[best].copy()


class Algorithm:
    """Base of the population algorithms: subclasses implement :meth:`epoch`."""

    name = "algorithm"

    def __init__(self, options: Any) -> None:
        self.options = options

    def initial_alpha(self) -> float:
        """Random step at the start (Firefly-type algorithms)."""
        return float(getattr(self.options, "alpha0", 0.0))

    def initial_state(
        self, task: Task, rng: np.random.Generator, initial: np.ndarray | None = None
    ) -> State:
        """Draw the population uniformly in the box and evaluate it (within the budget).

        ``initial`` (points of the user's box, one per row) replace the first random members.
        """
        unit = rng.random((self.options.population_size, task.dimension))
        if initial is not None:
            given = np.clip(task.to_unit(np.atleast_2d(initial)), 0.0, 1.0)[: unit.shape[0]]
            unit[: given.shape[0]] = given
        fitness = task.evaluate(unit)
        unit = unit[: fitness.shape[0]]
        state = State(self.name, unit, fitness, self.initial_alpha(), nfev=task.nfev)
        state.consider(unit, fitness)
        return state

    def epoch(self, state: State, task: Task, rng: np.random.Generator) -> None:
        """Advance the state by one epoch, in place."""
        raise NotImplementedError

    def finish_epoch(self, state: State, task: Task) -> None:
        """Book-keeping at the end of every epoch."""
        state.epoch += 1
        state.nfev = task.nfev
        state.history.append(float(state.best_fitness[1]))


def replace_worst(state: State, positions: np.ndarray, fitness: np.ndarray) -> None:
    """Offer candidates one by one: each replaces the current worst member if it is better."""
    for position, fit in zip(positions, fitness, strict=True):
        worst = order(state.fitness)[-1]
        if better(fit, state.fitness[worst]):
            state.positions[worst] = position
            state.fitness[worst] = fit


def improvise(
    memory: np.ndarray,
    count: int,
    rng: np.random.Generator,
    hmcr: float,
    par: float,
    bw: float,
    exclude: np.ndarray | None = None,
) -> np.ndarray:
    """Harmony Search improvisation (Geem 2001) of ``count`` new points in the unit box.

    Per dimension: with probability HMCR take the value of a random member of the memory, and
    then with probability PAR add bw (2u - 1); otherwise draw uniformly. ``exclude[m]`` names a
    memory row that new point m may not draw from (the firefly being mutated). Every random
    number is drawn whether used or not, so the stream does not depend on the outcomes.
    """
    size, dimension = memory.shape
    use_memory = rng.random((count, dimension)) < hmcr
    if exclude is None:
        rows = rng.integers(0, size, (count, dimension))
    else:
        rows = rng.integers(0, size - 1, (count, dimension))
        rows += rows >= np.asarray(exclude)[:, None]
    values = memory[rows, np.arange(dimension)]
    adjust = use_memory & (rng.random((count, dimension)) < par)
    values = values + adjust * bw * (2.0 * rng.random((count, dimension)) - 1.0)
    values = np.where(use_memory, values, rng.random((count, dimension)))
    return np.clip(values, 0.0, 1.0)
