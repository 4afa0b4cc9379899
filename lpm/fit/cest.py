"""Cest, the estimated maximum crush, fitted through measured maximum crushes (Eq. 7)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.optimize import least_squares, minimize_scalar

from lpm.model.parameters import PAPER_CEST, Cest

# The exponent's search range [s/m]: e^(0.5 v) at 40 m/s (144 km/h) is 5e8, beyond any
# plausible curvature of crush against speed; the paper's is 0.1288.
RATE_LIMIT_S_PER_M = 0.5
# Below this |b| the exponential is represented by the nearest b of this size: a straight line
# through the crushes to about 1e-8 m at crash speeds (the curvature it adds, against the
# round-off of a = a' / b).
SMALLEST_RATE_S_PER_M = 1e-8
# A fit whose largest miss is below a micrometre is exact.
EXACT_M = 1e-6


def _rise(rate: float, v: np.ndarray) -> np.ndarray:
    """(e^(b v) - 1) / b, which tends to v as b -> 0: the exponential's shape, well scaled at
    any b of either sign."""
    if abs(rate) < SMALLEST_RATE_S_PER_M:
        return v
    return np.expm1(rate * v) / rate


def _linear_fit(rate: float, v: np.ndarray, crush: np.ndarray) -> tuple[np.ndarray, float]:
    """(a', c') of the least-squares fit crush ~ a' (e^(b v) - 1) / b + c', and its sum of
    squared misses."""
    basis = np.column_stack([_rise(rate, v), np.ones_like(v)])
    coefficients = np.linalg.lstsq(basis, crush, rcond=None)[0]
    return coefficients, float(np.sum((basis @ coefficients - crush) ** 2))


def _fit_rate(v: np.ndarray, crush: np.ndarray) -> float:
    """The exponent b minimising the misses (a and c solved linearly at every b): a scan of
    the range, then Brent's method around the best point of the scan."""
    grid = np.linspace(-RATE_LIMIT_S_PER_M, RATE_LIMIT_S_PER_M, 201)
    misses = [_linear_fit(rate, v, crush)[1] for rate in grid]
    best = int(np.argmin(misses))
    low, high = grid[max(best - 1, 0)], grid[min(best + 1, grid.size - 1)]
    found = minimize_scalar(
        lambda rate: _linear_fit(rate, v, crush)[1],
        bounds=(low, high),
        method="bounded",
        options={"xatol": 1e-12},
    )
    rate = float(found.x) if found.fun <= misses[best] else float(grid[best])
    # Brent's method finds the minimum's position to about the square root of the machine
    # precision; a least-squares polish of (a', b, c') from there reaches the round-off.
    (slope, offset), _ = _linear_fit(rate, v, crush)
    polished = least_squares(
        lambda coef: coef[0] * _rise(coef[1], v) + coef[2] - crush,
        [slope, rate, offset],
        bounds=([-np.inf, -RATE_LIMIT_S_PER_M, -np.inf], [np.inf, RATE_LIMIT_S_PER_M, np.inf]),
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
    )
    better = _linear_fit(float(polished.x[1]), v, crush)[1] <= _linear_fit(rate, v, crush)[1]
    return float(polished.x[1]) if better else rate


def _cest(rate: float, v: np.ndarray, crush: np.ndarray) -> Cest:
    """Cest(v0) = a e^(b v0) + c of the least-squares fit at the exponent b, with its R^2."""
    (slope, offset), _ = _linear_fit(rate, v, crush)
    if abs(rate) < SMALLEST_RATE_S_PER_M:
        rate = SMALLEST_RATE_S_PER_M if rate >= 0 else -SMALLEST_RATE_S_PER_M
    a, c = slope / rate, offset - slope / rate
    model = a * np.exp(rate * v) + c
    total = float(np.sum((crush - crush.mean()) ** 2))
    r2 = 1.0 - float(np.sum((model - crush) ** 2)) / total if total > 0 else 1.0
    return Cest(float(a), float(rate), float(c), r2)


def fit_cest(
    impact_speeds_kmh: Sequence[float], max_crushes_m: Sequence[float]
) -> tuple[Cest, str]:
    """Fit Cest(v0) = a exp(b v0) + c (v0 in m/s) through measured maximum crushes.

    By the number of distinct impact speeds: three or more fit a, b and c by least squares
    (b over [-0.5, 0.5] s/m, a and c solved linearly at each b, so that a crush growing less
    than linearly with speed, b < 0, is fitted as well as one growing faster); three tests at
    three speeds are then fitted exactly whenever the crush is monotonic in speed, as in the
    paper. Two speeds fix b at the paper's 0.1288 s/m and fit a and c (exactly with one test at
    each); one speed gives a constant Cest equal to the mean crush.

    Returns
    -------
    cest : Cest
        The coefficients with the R^2 of the fit.
    note : str
        How it was obtained, with the largest miss [mm] when the fit is not exact.
    """
    v = np.asarray(impact_speeds_kmh, dtype=float) / 3.6
    crush = np.asarray(max_crushes_m, dtype=float)
    if v.size == 0 or v.size != crush.size:
        raise ValueError("need as many crushes as speeds, at least one")
    distinct = np.unique(v).size
    tests = f"{v.size} tests" if v.size == distinct else f"{v.size} tests at {distinct} speeds"
    if distinct == 1:
        cest = Cest(0.0, 0.0, float(crush.mean()), None)
        how = "one speed: Cest is the measured crush" + ("" if v.size == 1 else "es' mean")
    elif distinct == 2:
        cest = _cest(PAPER_CEST.b, v, crush)
        how = f"{tests}: b fixed at the paper's 0.1288 s/m, a and c fitted"
    else:
        cest = _cest(_fit_rate(v, crush), v, crush)
        how = f"{tests}: a, b and c fitted"
    miss = float(np.max(np.abs(cest(np.asarray(impact_speeds_kmh)) - crush)))
    if miss < EXACT_M:
        return cest, f"{how}, exactly"
    return cest, f"{how} by least squares (largest miss {1e3 * miss:.3g} mm)"
