"""Running many effect refits: over threads in this process (each refit with its own solvers
and compiled buffers, so its answer is the one it gets alone) or over spawned processes, each
with the thread count it may use."""

from __future__ import annotations

import multiprocessing
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from lpm.fit import usable_cores
from lpm.fit.effect_fit import EffectFitResult, fit_effect
from lpm.fit.local_stage import ctrl_c_stops_solves
from lpm.fit.problem import IdentificationProblem
from lpm.model.effects import Effect
from lpm.model.registry import load_effects, user_effect_files
from lpm.model.vehicle import VehicleModel


def _load_user_files(paths: Sequence[str]) -> None:
    """A worker's initializer: load the user effects' files the jobs refer to."""
    for path in paths:
        load_effects(path)


@dataclass(frozen=True)
class RefitJob:
    """One refit job (picklable, run in a worker process)."""

    name: str
    problem: IdentificationProblem
    base: VehicleModel
    effects: tuple[Effect, ...]
    seed: np.random.SeedSequence
    spread_per_parameter: int


def run_refit(job: RefitJob) -> EffectFitResult:
    return fit_effect(
        job.problem,
        job.base,
        job.effects,
        seed=job.seed,
        spread_per_parameter=job.spread_per_parameter,
    )


def refit_all(
    jobs: list[RefitJob], workers: int, progress: Any, ledger: list[EffectFitResult]
) -> dict[str, EffectFitResult]:
    """Run the jobs over ``workers`` processes, or for 1 in this one over
    :func:`lpm.fit.usable_cores` threads; each finished fit is appended to ``ledger`` and
    shown on ``progress`` (:func:`metaheur.progress.progress_bar`). Results by job name."""
    results = {}

    def report(job: RefitJob, fit: EffectFitResult) -> None:
        results[job.name] = fit
        ledger.append(fit)
        progress.set_postfix_str(
            f"{job.name} Etot {fit.objective:.3g} (base {fit.base_objective:.3g})"
        )
        progress.update(1)

    if workers <= 1 or len(jobs) <= 1:
        threads = min(usable_cores(), len(jobs))
        # Ctrl-C stops the solves of every thread; the refits not started are cancelled.
        pool = ThreadPoolExecutor(threads, thread_name_prefix="lpm-refit")
        with ctrl_c_stops_solves(), pool:
            futures = [(job, pool.submit(run_refit, job)) for job in jobs]
            try:
                for job, future in futures:
                    report(job, future.result())
            except BaseException:
                pool.shutdown(cancel_futures=True)
                raise
        return results
    # Spawned workers, not forked: a fork of a process that has run CasADi and the compiled
    # code can deadlock.
    files = user_effect_files(e for job in jobs for e in job.base.effects + job.effects)
    with ProcessPoolExecutor(
        max_workers=min(workers, len(jobs)),
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_load_user_files,
        initargs=(files,),
    ) as pool:
        futures = [(job, pool.submit(run_refit, job)) for job in jobs]
        for job, future in futures:
            report(job, future.result())
    return results
