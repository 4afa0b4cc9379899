"""One entry point for the algorithms, in the spirit of ``scipy.optimize.minimize``."""

from __future__ import annotations

import os
import pickle
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from metaheur.base import Algorithm, State
from metaheur.firefly import FireflyAlgorithm
from metaheur.harmony import HarmonySearch
from metaheur.hybrid import HybridFireflyHarmony
from metaheur.options import FireflyOptions, HarmonyOptions, HybridOptions
from metaheur.progress import progress_bar
from metaheur.task import DEFAULT_PENALTY_FACTOR, ConstraintMode, Task

METHODS: dict[str, tuple[type[Algorithm], type]] = {
    "hybrid": (HybridFireflyHarmony, HybridOptions),
    "firefly": (FireflyAlgorithm, FireflyOptions),
    "harmony": (HarmonySearch, HarmonyOptions),
}


@dataclass
class MinimizeResult:
    """Outcome of :func:`minimize`, with the fields of ``scipy.optimize.OptimizeResult``.

    Attributes
    ----------
    x : numpy.ndarray
        Best point found, in the user's box.
    fun : float
        Its cost (penalty included in penalty mode).
    violation : float
        Its sum of squared constraint violations (0 when feasible).
    nfev : int
        Evaluations, the initial population included.
    nit : int
        Epochs completed.
    success : bool
        True when the run ended by a budget or the callback with a finite, feasible best.
    message : str
        Why the run ended.
    history : list of float
        Best cost after each epoch.
    state : State
        The final state (pass it as ``resume`` to continue).
    """

    x: np.ndarray
    fun: float
    violation: float
    nfev: int
    nit: int
    success: bool
    message: str
    history: list[float] = field(default_factory=list)
    state: State | None = None


def save_state(state: State, path: str | Path) -> None:
    """Write a run's state to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "wb") as handle:
        pickle.dump(state, handle)
    os.replace(tmp, path)


def load_state(path: str | Path) -> State:
    """Read a state written by :func:`save_state`."""
    with open(path, "rb") as handle:
        state = pickle.load(handle)
    if not isinstance(state, State):
        raise ValueError(f"{path}: not a metaheur state")
    return state


def _result(task: Task, state: State, message: str) -> MinimizeResult:
    best = state.best_fitness
    finite = bool(np.isfinite(best[1]) and best[0] == 0)
    return MinimizeResult(
        x=task.to_user(state.best_position),
        fun=float(best[1]),
        violation=float(best[0]),
        nfev=task.nfev,
        nit=state.epoch,
        success=finite,
        message=message if finite else f"{message}; no finite feasible point found",
        history=list(state.history),
        state=state,
    )


def minimize(
    fun: Callable,
    lb: Sequence[float] | np.ndarray,
    ub: Sequence[float] | np.ndarray,
    *,
    method: str = "hybrid",
    seed: int | np.random.Generator | None = None,
    max_evals: int | None = None,
    max_epochs: int | None = None,
    max_seconds: float | None = None,
    constraints: Sequence[Callable] = (),
    vectorized: bool = False,
    callback: Callable[[MinimizeResult], bool | None] | None = None,
    progress: bool = False,
    options: Any = None,
    constraint_mode: ConstraintMode = "penalty",
    penalty_factor: float = DEFAULT_PENALTY_FACTOR,
    resume: State | str | Path | None = None,
    checkpoint: str | Path | None = None,
    initial: np.ndarray | None = None,
) -> MinimizeResult:
    """Minimise ``fun`` in the box [lb, ub] with Firefly, Harmony Search or their hybrid.

    Parameters
    ----------
    fun : callable
        ``fun(x) -> float``; with ``vectorized=True`` ``fun(X) -> (P,)`` for X of shape (P, D).
    lb, ub : array_like
        Finite bounds; every point evaluated lies inside them.
    method : {"hybrid", "firefly", "harmony"}
        The algorithm.
    seed : int, Generator or None
        Seed of the run's one ``numpy.random.Generator``: same seed, same result, bit for bit.
    max_evals, max_epochs, max_seconds : optional
        Budgets (at least one is needed). Evaluations count the initial population and are
        never exceeded; the time is checked between epochs.
    constraints : sequence of callables
        ``g(x)`` feasible when ``g(x) <= 0`` (vectorised like ``fun``).
    vectorized : bool
        Pass whole populations to ``fun`` and ``constraints``.
    callback : callable, optional
        Called after every epoch with the result so far; returning True stops the run.
    progress : bool
        Show a progress bar with the current best.
    options : dataclass, optional
        :class:`~metaheur.options.FireflyOptions`, :class:`~metaheur.options.HarmonyOptions`
        or :class:`~metaheur.options.HybridOptions`.
    constraint_mode : {"penalty", "feasibility"}
        The paper's penalty (``penalty_factor`` times the squared violations) or the
        feasibility rule, which needs no factor.
    resume : State or path, optional
        Continue a saved run (budgets count from its start, so an interrupted run resumed with
        the same budgets ends exactly as an uninterrupted one).
    checkpoint : path, optional
        Save the state there after every epoch.
    initial : array_like, optional
        Points (rows, in the user's box) placed in the initial population, e.g. a previous
        answer to start from; the rest is drawn at random.

    Returns
    -------
    MinimizeResult
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if max_evals is None and max_epochs is None and max_seconds is None:
        raise ValueError("give at least one budget: max_evals, max_epochs or max_seconds")
    algorithm_class, options_class = METHODS[method]
    options = options or options_class()
    if not isinstance(options, options_class):
        raise TypeError(f"method {method!r} takes {options_class.__name__}")
    algorithm = algorithm_class(options)
    task = Task(
        fun,
        np.asarray(lb),
        np.asarray(ub),
        constraints,
        vectorized,
        constraint_mode,
        penalty_factor,
        max_evals,
        max_seconds,
    )
    if resume is not None:
        state = load_state(resume) if isinstance(resume, str | Path) else resume
        if state.method != algorithm.name:
            raise ValueError(f"cannot resume a {state.method} run with method {method!r}")
        rng = np.random.default_rng()
        rng.bit_generator.state = state.rng_state
        task.nfev = state.nfev
    else:
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        state = algorithm.initial_state(task, rng, initial)
    bar = None
    if progress:
        bar = progress_bar(max_epochs, method, initial=state.epoch)
    message = "maximum number of epochs reached"
    try:
        while True:
            if max_epochs is not None and state.epoch >= max_epochs:
                message = "maximum number of epochs reached"
                break
            if task.remaining() == 0:
                message = "maximum number of evaluations reached"
                break
            if task.out_of_time():
                message = "time budget reached"
                break
            algorithm.epoch(state, task, rng)
            state.rng_state = rng.bit_generator.state
            if checkpoint is not None:
                save_state(state, checkpoint)
            if bar is not None:
                bar.set_postfix(best=f"{state.best_fitness[1]:.6g}", nfev=task.nfev)
                bar.update(1)
            if callback is not None and callback(_result(task, state, "running")):
                message = "stopped by the callback"
                break
    finally:
        if bar is not None:
            bar.close()
    state.rng_state = rng.bit_generator.state
    return _result(task, state, message)
