"""Hybrid Firefly / Harmony Search.

Guo, L., Wang, G.-G., Wang, H. and Wang, D. (2013), "An effective hybrid firefly algorithm with
harmony search for global numerical optimization", *The Scientific World Journal* 2013,
article 125625. As the crash paper (Klausen et al. 2015) uses it: when firefly i is not
attracted to j, the superior firefly i is mutated by Harmony Search with the other fireflies as
harmony memory; if the mutant beats the worst firefly, it takes its place.

Choices made here (the sources leave them open):

- Attraction as in :mod:`metaheur.firefly` (moves against the epoch's starting population,
  evaluated in one batch). The brightest firefly, attracted by none, does not walk at random:
  its exploration is the mutation.
- Each firefly that is superior to at least one other gets one mutant per epoch (not one per
  superior pair: the mutants of one firefly would be independent draws from the same
  distribution, so one per epoch keeps the cost at about 2n evaluations per epoch).
- Moves and mutants are evaluated together in one batch; the mutants are then offered one by
  one, each replacing the current worst firefly if better.
"""

from __future__ import annotations

import numpy as np

from metaheur.base import Algorithm, State, improvise, replace_worst
from metaheur.firefly import accept, sort_and_attract
from metaheur.options import HybridOptions
from metaheur.task import Task, better_rows


class HybridFireflyHarmony(Algorithm):
    """Guo et al.'s hybrid of Firefly and Harmony Search, the crash paper's optimiser."""

    name = "hybrid"

    def __init__(self, options: HybridOptions | None = None) -> None:
        super().__init__(options or HybridOptions())

    def epoch(self, state: State, task: Task, rng: np.random.Generator) -> None:
        """One epoch: attraction, HS mutation of superior fireflies, evaluation, selection."""
        opt = self.options
        moved, attracted = sort_and_attract(state, opt, rng)
        # Sorted best first: firefly i is superior to some other exactly when it beats the last.
        mutated = np.nonzero(better_rows(state.fitness, state.fitness[-1]))[0]
        mutants = improvise(
            state.positions, mutated.size, rng, opt.hmcr, opt.par, opt.bw, exclude=mutated
        )
        movers = np.nonzero(attracted)[0]
        batch = np.concatenate([moved[movers], mutants])
        fitness = task.evaluate(batch)
        n_moves = min(movers.size, fitness.shape[0])
        accept(state, movers[:n_moves], moved[movers[:n_moves]], fitness[:n_moves], opt.greedy)
        replace_worst(state, mutants[: fitness.shape[0] - n_moves], fitness[n_moves:])
        state.consider(batch[: fitness.shape[0]], fitness)
        state.alpha *= opt.delta
        self.finish_epoch(state, task)
