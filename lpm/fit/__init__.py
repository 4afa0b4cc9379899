"""Layer 4, fitting: the identification problem, Eq. 8-9, the global and local stages, the
two-stage identification and effect refits."""

# The schemes an identification offers (lpm.model.dynamics), the default first; here, where
# importing them costs nothing, for the command line.
SCHEMES = ("averaged", "euler")
DEFAULT_SCHEME = SCHEMES[0]
