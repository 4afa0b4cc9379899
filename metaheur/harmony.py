"""Harmony Search.

Geem, Z. W., Kim, J. H. and Loganathan, G. V. (2001), "A new heuristic optimization algorithm:
harmony search", *Simulation* 76(2), 60-68.

Per dimension a new harmony takes, with probability HMCR, the value of a random member of the
harmony memory, then with probability PAR is pitch-adjusted by bw (2u - 1); otherwise it is
drawn uniformly. It replaces the worst member if it is better.

Choice made here: an epoch improvises a batch (by default as many as the memory holds) from the
memory at the epoch's start, evaluates it in one call, then offers the new harmonies one by one.
"""

from __future__ import annotations

import numpy as np

from metaheur.base import Algorithm, State, improvise, replace_worst
from metaheur.options import HarmonyOptions
from metaheur.task import Task


class HarmonySearch(Algorithm):
    """Geem's Harmony Search with the paper's settings by default."""

    name = "harmony"

    def __init__(self, options: HarmonyOptions | None = None) -> None:
        super().__init__(options or HarmonyOptions())

    def epoch(self, state: State, task: Task, rng: np.random.Generator) -> None:
        """One epoch: improvise a batch, evaluate it, let each replace the worst if better."""
        opt = self.options
        count = opt.improvisations_per_epoch or opt.population_size
        new = improvise(state.positions, count, rng, opt.hmcr, opt.par, opt.bw)
        fitness = task.evaluate(new)
        new = new[: fitness.shape[0]]
        replace_worst(state, new, fitness)
        state.consider(new, fitness)
        self.finish_epoch(state, task)
