"""Running many effect refits: their Ipopt runs over threads in this process (each thread with
solvers and compiled buffers of its own, so every answer is the one its refit gets alone) or the
refits over spawned processes, each with the thread count it may use."""

from __future__ import annotations

import multiprocessing
import threading
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any

import numpy as np

from lpm.fit import set_thread_budget, usable_cores
from lpm.fit.effect_fit import (
    EffectFitResult,
    RefitPlan,
    RefitSolvers,
    finish_refit,
    plan_refit,
)
from lpm.fit.local_stage import ctrl_c_stops_solves
from lpm.fit.problem import IdentificationProblem
from lpm.model.effects import Effect
from lpm.model.registry import load_effects, user_effect_files
from lpm.model.vehicle import VehicleModel


def _start_worker(paths: Sequence[str], threads: int) -> None:
    """A worker's initializer: its thread budget (a pool's worker is not daemonic, so it would
    otherwise take every core), then the user effects' files the jobs refer to."""
    set_thread_budget(threads)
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
    """A job's refit, its runs made in turn (:func:`lpm.fit.effect_fit.fit_effect`)."""
    return plan_of(job).fitted()


def refit_all(
    jobs: list[RefitJob], workers: int, progress: Any, ledger: list[EffectFitResult]
) -> dict[str, EffectFitResult]:
    """Run the jobs over ``workers`` processes (each given its share of
    :func:`lpm.fit.usable_cores` as its thread budget), or for 1 in this one, every Ipopt run
    of every job over :func:`lpm.fit.usable_cores` threads (:func:`_runs_in_threads`); each
    finished fit is appended to ``ledger`` and shown on ``progress``
    (:func:`metaheur.progress.progress_bar`). Results by job name."""
    results = {}

    def report(job: RefitJob, fit: EffectFitResult) -> None:
        results[job.name] = fit
        ledger.append(fit)
        progress.set_postfix_str(
            f"{job.name} Etot {fit.objective:.3g} (base {fit.base_objective:.3g})"
        )
        progress.update(1)

    if workers <= 1 or len(jobs) <= 1:
        _runs_in_threads(jobs, report)
        return results
    # Spawned workers, not forked: a fork of a process that has run CasADi and the compiled
    # code can deadlock.
    files = user_effect_files(e for job in jobs for e in job.base.effects + job.effects)
    processes = min(workers, len(jobs))
    with ProcessPoolExecutor(
        max_workers=processes,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_start_worker,
        initargs=(files, max(1, usable_cores() // processes)),
    ) as pool:
        futures = [(job, pool.submit(run_refit, job)) for job in jobs]
        for job, future in futures:
            report(job, future.result())
    return results


def plan_of(job: RefitJob) -> RefitPlan:
    """A job's refit prepared (:func:`lpm.fit.effect_fit.plan_refit`)."""
    return plan_refit(
        job.problem,
        job.base,
        job.effects,
        seed=job.seed,
        spread_per_parameter=job.spread_per_parameter,
    )


class _SolversPerThread:
    """Each thread's solvers of each plan: the first built afresh, the others its twins."""

    def __init__(self, plans: list[RefitPlan]) -> None:
        self.plans = plans
        self.first: dict[int, RefitSolvers] = {}
        self.lock = threading.Lock()
        self.local = threading.local()

    def of(self, index: int) -> RefitSolvers:
        """This thread's solvers of plan ``index``."""
        own = self.local.__dict__.setdefault("solvers", {})
        if index not in own:
            with self.lock:
                first = self.first.get(index)
                if first is None:
                    own[index] = self.first[index] = self.plans[index].solvers()
            if index not in own:
                own[index] = first.twin()
        return own[index]


def _runs_in_threads(jobs: list[RefitJob], report) -> None:
    """Every Ipopt run of every job over :func:`lpm.fit.usable_cores` threads, the runs of the
    jobs with the most free parameters first (the longest, so that the threads end together);
    a job is judged as soon as its runs are made. Each run is made by solvers of
    its thread's own, so every answer is the one the job gets alone (:func:`run_refit`), and
    the jobs are reported in their order.
    Ctrl-C stops the solves of every thread; the runs not started are cancelled."""
    plans = [plan_of(job) for job in jobs]
    tasks = sorted(
        ((index, run) for index, plan in enumerate(plans) for run in range(len(plan.runs))),
        key=lambda task: -int(np.count_nonzero(plans[task[0]].problem.free)),
    )
    solvers = _SolversPerThread(plans)
    waiting = [len(plan.runs) for plan in plans]
    made: list[dict] = [{} for _ in plans]
    judged: dict[int, EffectFitResult] = {}
    threads = min(usable_cores(), len(tasks))
    reported = 0
    pool = ThreadPoolExecutor(threads, thread_name_prefix="lpm-refit")
    with ctrl_c_stops_solves(), pool:
        futures = {
            pool.submit(lambda i, r: solvers.of(i).solve(plans[i].runs[r]), *task): task
            for task in tasks
        }
        try:
            for future in as_completed(futures):
                index, run = futures[future]
                made[index][run] = future.result()
                waiting[index] -= 1
                if not waiting[index]:
                    runs = [made[index][r] for r in range(len(plans[index].runs))]
                    judged[index] = finish_refit(plans[index], runs)
                # Reported in the jobs' order, whichever thread ended first.
                while reported in judged:
                    report(jobs[reported], judged.pop(reported))
                    reported += 1
        except BaseException:
            pool.shutdown(cancel_futures=True)
            raise
