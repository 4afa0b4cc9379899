"""Layer 4, fitting: the identification problem, Eq. 8-9, the global and local stages, the
two-stage identification and effect refits."""
