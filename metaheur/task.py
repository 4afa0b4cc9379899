"""The optimisation task: bounds, normalisation, constraint handling and the evaluation budget.

In the spirit of NiaPy's Task: the algorithms work in the unit box and ask the task to
evaluate; the task maps to the user's box, counts every evaluation and never exceeds the budget.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

ConstraintMode = Literal["penalty", "feasibility"]
DEFAULT_PENALTY_FACTOR = 1e15


@dataclass
class Task:
    """Objective, box, constraints and budgets of one run.

    Parameters
    ----------
    fun : callable
        ``fun(x) -> float`` for x of shape (D,), or with ``vectorized`` ``fun(X) -> (P,)`` for
        X of shape (P, D).
    lb, ub : array_like
        Finite bounds with lb < ub.
    constraints : sequence of callables
        Each ``g(x)`` returns a number or an array; the point is feasible when all are <= 0
        (with ``vectorized`` they take X and return (P,) or (P, m)).
    constraint_mode : {"penalty", "feasibility"}
        The paper's penalty (cost + factor * sum of squared violations) or the feasibility rule
        (feasible beats infeasible, then less violation, then lower cost).
    penalty_factor : float
        Factor of the penalty (1e15 as in the paper).
    max_evals, max_seconds : optional
        Budgets; evaluations include the initial population.
    """

    fun: Callable
    lb: np.ndarray
    ub: np.ndarray
    constraints: Sequence[Callable] = ()
    vectorized: bool = False
    constraint_mode: ConstraintMode = "penalty"
    penalty_factor: float = DEFAULT_PENALTY_FACTOR
    max_evals: int | None = None
    max_seconds: float | None = None
    nfev: int = 0
    started: float = field(default_factory=time.perf_counter)

    def __post_init__(self) -> None:
        self.lb = np.asarray(self.lb, dtype=float).ravel()
        self.ub = np.asarray(self.ub, dtype=float).ravel()
        if self.lb.shape != self.ub.shape or self.lb.size == 0:
            raise ValueError("lb and ub must be non-empty and of the same length")
        if not (np.all(np.isfinite(self.lb)) and np.all(np.isfinite(self.ub))):
            raise ValueError("bounds must be finite")
        if np.any(self.ub <= self.lb):
            raise ValueError("every upper bound must exceed its lower bound")
        if self.constraint_mode not in ("penalty", "feasibility"):
            raise ValueError("constraint_mode must be 'penalty' or 'feasibility'")
        if self.max_evals is not None and self.max_evals < 1:
            raise ValueError("max_evals must be at least 1")

    @property
    def dimension(self) -> int:
        """Number of variables D."""
        return self.lb.size

    def to_user(self, unit: np.ndarray) -> np.ndarray:
        """Map points of the unit box to the user's box."""
        return self.lb + unit * (self.ub - self.lb)

    def to_unit(self, x: np.ndarray) -> np.ndarray:
        """Map points of the user's box to the unit box."""
        return (np.asarray(x, dtype=float) - self.lb) / (self.ub - self.lb)

    def remaining(self) -> int | None:
        """Evaluations left, or None without an evaluation budget."""
        return None if self.max_evals is None else max(0, self.max_evals - self.nfev)

    def out_of_time(self) -> bool:
        """True once the time budget is spent."""
        return (
            self.max_seconds is not None and time.perf_counter() - self.started >= self.max_seconds
        )

    def _call(self, functions: Sequence[Callable], x: np.ndarray, columns: bool) -> np.ndarray:
        if self.vectorized:
            values = [np.asarray(g(x), dtype=float).reshape(x.shape[0], -1) for g in functions]
        else:
            values = [
                np.array([np.atleast_1d(np.asarray(g(row), dtype=float)).ravel() for row in x])
                for g in functions
            ]
        if not values:
            return np.zeros((x.shape[0], 1 if columns else 0))
        return np.concatenate(values, axis=1)

    def evaluate(self, unit: np.ndarray) -> np.ndarray:
        """Fitness of points of the unit box, as rows (violation, cost).

        Only as many points as the budget allows are evaluated: the result may have fewer rows
        than ``unit``. Non-finite costs become +inf (worst); the penalty mode folds the squared
        violations into the cost and leaves the violation column 0.
        """
        unit = np.clip(np.atleast_2d(unit), 0.0, 1.0)
        remaining = self.remaining()
        if remaining is not None:
            unit = unit[:remaining]
        if unit.shape[0] == 0:
            return np.empty((0, 2))
        x = self.to_user(unit)
        cost = self._call([self.fun], x, columns=True)[:, 0]
        self.nfev += unit.shape[0]
        cost = np.where(np.isfinite(cost), cost, np.inf)
        violation = np.zeros(unit.shape[0])
        if self.constraints:
            g = self._call(self.constraints, x, columns=False)
            g = np.where(np.isnan(g), np.inf, g)
            violation = np.sum(np.square(np.maximum(g, 0.0)), axis=1)
        if self.constraint_mode == "penalty":
            with np.errstate(over="ignore", invalid="ignore"):
                cost = cost + self.penalty_factor * violation
            cost = np.where(np.isnan(cost), np.inf, cost)
            violation = np.zeros_like(violation)
        return np.column_stack([violation, cost])


def order(fitness: np.ndarray) -> np.ndarray:
    """Indices from best to worst: less violation first, then lower cost (stable)."""
    return np.lexsort((fitness[:, 1], fitness[:, 0]))


def better(a: np.ndarray, b: np.ndarray) -> bool:
    """True when fitness row ``a`` is strictly better than ``b``."""
    return bool(a[0] < b[0] or (a[0] == b[0] and a[1] < b[1]))


def better_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Element-wise (broadcasting) :func:`better` for arrays of fitness rows."""
    return (a[..., 0] < b[..., 0]) | ((a[..., 0] == b[..., 0]) & (a[..., 1] < b[..., 1]))
