"""Firefly algorithm.

Yang, X.-S. (2008), *Nature-Inspired Metaheuristic Algorithms*, Luniver Press, ch. 10; and
Yang, X.-S. (2009), "Firefly algorithms for multimodal optimization", SAGA 2009, LNCS 5792.

Firefly i moves towards every brighter (better) firefly j,
``x_i += beta0 exp(-gamma r_ij^2) (x_j - x_i) + alpha (u - 0.5)``, in the unit box; the
brightest moves at random; alpha decays by delta every epoch.

Choices the sources leave open, made here:

- The moves of an epoch are computed against the population at its start, brightest j first,
  each i moving from where its previous move left it; the moved population is then evaluated
  in one batch (what makes ``vectorized=True`` one call per epoch).
- r is measured in the unit box divided by sqrt(D) (option ``normalise_distance``).
- Moves are not greedy by default (option ``greedy``); the best point ever seen is kept.
"""

from __future__ import annotations

import numpy as np

from metaheur.base import Algorithm, State
from metaheur.options import FireflyOptions
from metaheur.task import Task, better_rows, order


def attract(
    positions: np.ndarray,
    fitness: np.ndarray,
    rng: np.random.Generator,
    *,
    beta0: float,
    gamma: float,
    alpha: float,
    normalise_distance: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """Firefly moves of a population sorted from best to worst.

    Returns
    -------
    moved : numpy.ndarray
        Positions after every attraction (unchanged where nothing attracted).
    attracted : numpy.ndarray of bool
        Which fireflies had a brighter one to move to.
    """
    size, dimension = positions.shape
    scale = 1.0 / dimension if normalise_distance else 1.0
    # pulls[j, i]: firefly j is strictly brighter than i, so i moves towards j.
    pulls = better_rows(fitness[:, None, :], fitness[None, :, :])
    steps = alpha * (rng.random((size, size, dimension)) - 0.5)
    moved = positions.copy()
    for j in np.nonzero(pulls.any(axis=1))[0]:
        pulled = np.nonzero(pulls[j])[0]
        towards = positions[j] - moved[pulled]
        beta = beta0 * np.exp(-gamma * scale * np.einsum("ij,ij->i", towards, towards))
        moved[pulled] = np.clip(moved[pulled] + beta[:, None] * towards + steps[j, pulled], 0, 1)
    attracted = pulls.any(axis=0)
    return moved, attracted


def sort_and_attract(state: State, options, rng: np.random.Generator):
    """Sort the population best first (in place) and compute its Firefly moves.

    ``options`` supplies beta0, gamma and normalise_distance (Firefly or hybrid options).
    """
    ranked = order(state.fitness)
    state.positions, state.fitness = state.positions[ranked], state.fitness[ranked]
    return attract(
        state.positions,
        state.fitness,
        rng,
        beta0=options.beta0,
        gamma=options.gamma,
        alpha=state.alpha,
        normalise_distance=options.normalise_distance,
    )


def accept(
    state: State, index: np.ndarray, positions: np.ndarray, fitness: np.ndarray, greedy: bool
) -> None:
    """Put evaluated moves into the population (only improvements when greedy)."""
    if greedy:
        keep = better_rows(fitness, state.fitness[index])
        index, positions, fitness = index[keep], positions[keep], fitness[keep]
    state.positions[index] = positions
    state.fitness[index] = fitness


class FireflyAlgorithm(Algorithm):
    """Yang's Firefly algorithm with the paper's settings by default."""

    name = "firefly"

    def __init__(self, options: FireflyOptions | None = None) -> None:
        super().__init__(options or FireflyOptions())

    def epoch(self, state: State, task: Task, rng: np.random.Generator) -> None:
        """One epoch: sort, attract, random walk of the unattracted, evaluate, accept."""
        opt = self.options
        moved, attracted = sort_and_attract(state, opt, rng)
        walk = state.alpha * (rng.random(moved.shape) - 0.5)
        moved = np.where(attracted[:, None], moved, np.clip(moved + walk, 0.0, 1.0))
        fitness = task.evaluate(moved)
        done = np.arange(fitness.shape[0])
        accept(state, done, moved[done], fitness, opt.greedy)
        state.consider(moved[done], fitness)
        state.alpha *= opt.delta
        self.finish_epoch(state, task)
