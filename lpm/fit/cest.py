"""Cest, the estimated maximum crush, fitted through measured maximum crushes (Eq. 7)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.optimize import least_squares

from lpm.model.parameters import PAPER_CEST, Cest


def fit_cest(
    impact_speeds_kmh: Sequence[float], max_crushes_m: Sequence[float]
) -> tuple[Cest, str]:
    """Fit Cest(v0) = a exp(b v0) + c (v0 in m/s) through measured maximum crushes.

    Three tests give three equations for three coefficients (exact, R^2 = 1, as in the paper);
    more tests are fitted by least squares; two tests fix b at the paper's 0.1288 s/m and solve
    for a and c; one test gives a constant Cest equal to its crush.

    Returns
    -------
    cest : Cest
        The coefficients with the R^2 of the fit.
    note : str
        How it was obtained.
    """
    v = np.asarray(impact_speeds_kmh, dtype=float) / 3.6
    crush = np.asarray(max_crushes_m, dtype=float)
    if v.size == 0 or v.size != crush.size:
        raise ValueError("need as many crushes as speeds, at least one")
    if v.size == 1:
        return Cest(0.0, 0.0, float(crush[0]), None), "one test: Cest is its measured crush"
    if v.size == 2:
        basis = np.column_stack([np.exp(PAPER_CEST.b * v), np.ones(2)])
        a, c = np.linalg.solve(basis, crush)
        return Cest(float(a), PAPER_CEST.b, float(c), 1.0), (
            "two tests: b fixed at the paper's 0.1288 s/m, a and c solved exactly"
        )

    def residual(coef: np.ndarray) -> np.ndarray:
        return coef[0] * np.exp(coef[1] * v) + coef[2] - crush

    fit = least_squares(
        residual,
        PAPER_CEST.as_array(),
        x_scale=[0.05, 0.1, 0.1],
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
        max_nfev=10_000,
    )
    a, b, c = (float(value) for value in fit.x)
    total = float(np.sum((crush - crush.mean()) ** 2))
    r2 = 1.0 - float(np.sum(residual(fit.x) ** 2)) / total if total > 0 else 1.0
    how = "three tests: exact fit" if v.size == 3 else f"{v.size} tests: least squares"
    return Cest(a, b, c, r2), how
