"""Layer 4, fitting: the identification problem, Eq. 8-9, the global and local stages, the
two-stage identification and effect refits."""

from lpm.model.threads import set_thread_budget, usable_cores

__all__ = [
    "CEST_RULES",
    "DEFAULT_SCHEME",
    "SCHEMES",
    "SINGLE_SPEED_SPREAD_STARTS",
    "set_thread_budget",
    "usable_cores",
]

# The schemes an identification offers (lpm.model.dynamics), the default first; here, where
# importing them costs nothing, for the command line.
SCHEMES = ("averaged", "euler")
DEFAULT_SCHEME = SCHEMES[0]
# The rules for Cest an identification offers (lpm.fit.identify.build_problem), the default first.
CEST_RULES = ("measured", "identified", "absolute")
# A single pulse's objective has several basins that the global stage's population, converged
# into one, does not tell apart: the local stage (lpm.fit.identify) also starts from this many
# points spread over the box (each the best by Etot of SCREEN_FACTOR points of a Latin
# hypercube), and the basins its runs end in are reported when they lie more than BASIN_SHARE
# apart.
SINGLE_SPEED_SPREAD_STARTS = 4
