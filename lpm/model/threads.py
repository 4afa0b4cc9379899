"""How many threads work in this process may use: the cores it may run on, 1 in a pool's
daemonic worker, or the budget its pool gave it (:func:`set_thread_budget`). Here, below the
compiled simulation and the fits, which both ask."""

import multiprocessing
import os

# The thread libraries that size their pools from the environment when they load.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
_thread_budget: int | None = None


def set_thread_budget(threads: int) -> None:
    """Let the work in this process use ``threads`` cores from now on: :func:`usable_cores`
    returns it, and OpenMP and BLAS pools loaded later (the compiled simulation's, Ipopt's)
    start that many threads. A pool gives it to each of its worker processes (its initializer,
    or the task) so that the workers share out the cores instead of each taking all of them.

    Raises
    ------
    ValueError
        When ``threads`` is below 1.
    """
    global _thread_budget
    if threads < 1:
        raise ValueError(f"threads must be at least 1, got {threads}")
    _thread_budget = threads
    for name in THREAD_VARIABLES:
        os.environ[name] = str(threads)


def usable_cores() -> int:
    """How many cores work in this process may spread over: the threads of a local stage and
    of discover's refits, the processes of discover's refits and of a fleet. 1 in a daemonic
    process (a pool's worker, such as a fleet's Dask worker): its pool already shares out the
    cores, and it may not start children. Else the budget given by :func:`set_thread_budget`
    when there is one, or the cores it may run on (its affinity on Linux, else every core)."""
    if multiprocessing.current_process().daemon:
        return 1
    if _thread_budget is not None:
        return _thread_budget
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1
