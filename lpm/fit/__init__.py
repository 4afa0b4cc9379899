"""Layer 4, fitting: the identification problem, Eq. 8-9, the global and local stages, the
two-stage identification and effect refits."""

import multiprocessing
import os

# The schemes an identification offers (lpm.model.dynamics), the default first; here, where
# importing them costs nothing, for the command line.
SCHEMES = ("averaged", "euler")
DEFAULT_SCHEME = SCHEMES[0]


def usable_cores() -> int:
    """How many cores work in this process may spread over: the threads of a local stage and
    of discover's refits, the processes of discover's refits and of a fleet. The cores it may
    run on (its affinity on Linux, else every core), but 1 in a daemonic process (a pool's
    worker, such as a fleet's Dask worker): its pool already shares out the cores, and it may
    not start children."""
    if multiprocessing.current_process().daemon:
        return 1
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1
