"""Layer 4, fitting: the identification problem, Eq. 8-9, the global and local stages, the
two-stage identification and effect refits."""

from lpm.model.threads import set_thread_budget, usable_cores

__all__ = ["CEST_RULES", "DEFAULT_SCHEME", "SCHEMES", "set_thread_budget", "usable_cores"]

# The schemes an identification offers (lpm.model.dynamics), the default first; here, where
# importing them costs nothing, for the command line.
SCHEMES = ("averaged", "euler")
DEFAULT_SCHEME = SCHEMES[0]
# The rules for Cest an identification offers (lpm.fit.identify.build_problem), the default first.
CEST_RULES = ("measured", "identified", "absolute")
