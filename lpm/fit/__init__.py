"""Layer 4, fitting: the identification problem, Eq. 8-9, the global and local stages, the
two-stage identification and effect refits."""

import os

# The schemes an identification offers (lpm.model.dynamics), the default first; here, where
# importing them costs nothing, for the command line.
SCHEMES = ("averaged", "euler")
DEFAULT_SCHEME = SCHEMES[0]


def available_cores() -> int:
    """The cores this process may run on (its affinity on Linux, else every core): the
    threads of a local stage, the processes of discover's refits and of a fleet."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1
