"""SAE J211-1 channel frequency class (CFC) filter, Appendix C.

A second-order Butterworth low-pass with the cut-off pre-warped to 2.0775 CFC, run forward
and backward (zero phase, four poles overall).
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter, lfilter_zi

CFC_CUTOFF_FACTOR = 2.0775
MIN_RATE_FACTOR = 10  # the sampling rate must be at least 10 x CFC
RATE_TOLERANCE = 1e-4  # relative: time stamps rounded in an export do not fail the check
J211_CLASSES = (60, 180, 600, 1000)


def cfc_coefficients(cfc: float, sample_interval_s: float) -> tuple[np.ndarray, np.ndarray]:
    """J211 coefficients as ``(b, a)`` for ``lfilter``: b = (a0, a1, a2), a = (1, -b1, -b2)."""
    wd = 2 * np.pi * cfc * CFC_CUTOFF_FACTOR
    wa = np.sin(wd * sample_interval_s / 2) / np.cos(wd * sample_interval_s / 2)
    denominator = 1 + np.sqrt(2) * wa + wa**2
    a0 = wa**2 / denominator
    b1 = -2 * (wa**2 - 1) / denominator
    b2 = (-1 + np.sqrt(2) * wa - wa**2) / denominator
    return np.array([a0, 2 * a0, a0]), np.array([1.0, -b1, -b2])


def check_rate(cfc: float, sample_interval_s: float) -> str | None:
    """A message when the sampling rate is too slow for the class, else None.

    ``sample_interval_s`` is best the median time step
    (:attr:`lpm.io.crashtest.CrashTest.sample_interval_s`); a rate short of 10 x CFC by less
    than ``RATE_TOLERANCE`` (rounded time stamps) passes.
    """
    rate_hz = 1.0 / sample_interval_s
    if rate_hz * (1 + RATE_TOLERANCE) < MIN_RATE_FACTOR * cfc:
        return (
            f"sampled at {rate_hz:g} Hz, below 10 x CFC{cfc:g} = {MIN_RATE_FACTOR * cfc:g} Hz "
            "needed by the filter"
        )
    return None


def cfc_filter(signal: np.ndarray, sample_interval_s: float, cfc: float = 180) -> np.ndarray:
    """Filter a channel with SAE J211 CFC ``cfc``, zero phase.

    The ends are extended by odd mirroring (2 x[0] - x[k..1], as NHTSA's own code mirrors the
    ends) over as many samples as the filter needs to settle, and each pass starts in the steady
    state of its first sample, so no start-up transient is left.

    Raises
    ------
    ValueError
        When the sampling rate is below 10 x CFC.
    """
    problem = check_rate(cfc, sample_interval_s)
    if problem:
        raise ValueError(problem)
    x = np.asarray(signal, dtype=float)
    b, a = cfc_coefficients(cfc, sample_interval_s)
    # The filter's slowest pole decays by 1e-6 within ~ 3 / (cut-off frequency) seconds.
    settle = int(np.ceil(3.0 / (CFC_CUTOFF_FACTOR * cfc * sample_interval_s)))
    pad = min(x.size - 1, max(settle, 10))
    head = 2 * x[0] - x[pad:0:-1]
    tail = 2 * x[-1] - x[-2 : -pad - 2 : -1]
    extended = np.concatenate([head, x, tail])
    zi = lfilter_zi(b, a)
    forward, _ = lfilter(b, a, extended, zi=zi * extended[0])
    backward, _ = lfilter(b, a, forward[::-1], zi=zi * forward[-1])
    backward = backward[::-1]
    return backward[pad : pad + x.size]
