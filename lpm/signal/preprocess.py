"""Preprocessing as in the paper: CFC filter, crop from impact, integration, resampling onto the
model step. The integration is the trapezoidal rule, not the paper's forward Euler: forward
Euler at the export's sample interval h applies each acceleration sample one interval late to
the velocity and again to the displacement, which leaves x about h (v0 - v(t)) too large (a
one-sample lag of the pulse, far more than the J211 filter leaves; the measurement:
docs/decisions/numerics.md)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from lpm.errors import LpmInputError
from lpm.io.crashtest import CrashTest
from lpm.io.reader import ReadOptions
from lpm.signal.filters import cfc_filter, check_rate
from lpm.signal.pulse import Pulse, crop_at_return, velocity_crossing
from lpm.units import STANDARD_GRAVITY

DEFAULT_CFC = 180
DEFAULT_DT_S = 1.25e-3
OFFSET_SIGNIFICANCE = 3.0  # standard errors of the pre-impact mean
OFFSET_WARNING_G = 0.2
MIN_PRE_IMPACT_SAMPLES = 10


@dataclass(frozen=True)
class PreprocessOptions:
    """Settings of :func:`preprocess`.

    Attributes
    ----------
    cfc : float
        SAE J211 filter class (60, 180, 600, 1000); default 180 as in the paper.
    dt_s : float
        Model step to resample onto [s]; default 1.25 ms as in the paper.
    detect_onset : bool
        Find the impact from the signal instead of trusting t = 0 of the export.
    onset_threshold_g : float
        Deceleration [g] whose first crossing marks the pulse in onset detection.
    remove_offset : bool
        Remove the acceleration's pre-impact zero level when it is significant
        (:func:`zero_offset`).
    """

    cfc: float = DEFAULT_CFC
    dt_s: float = DEFAULT_DT_S
    detect_onset: bool = False
    onset_threshold_g: float = 2.0
    remove_offset: bool = True

    def __post_init__(self) -> None:
        if not self.cfc > 0:
            raise ValueError("cfc must be positive")
        if not self.dt_s > 0:
            raise ValueError("dt_s must be positive")
        if not self.onset_threshold_g > 0:
            raise ValueError("onset_threshold_g must be positive")

    @classmethod
    def reading(cls, dt_s: float, read_options: ReadOptions) -> PreprocessOptions:
        """The settings for tests read with ``read_options`` (their zero offset and impact
        instant options) on a model step ``dt_s`` [s]; the filter class the default."""
        return cls(dt_s=dt_s, **read_options.preprocessing())


@dataclass(frozen=True)
class ZeroOffset:
    """The pre-impact zero level of an acceleration channel.

    Attributes
    ----------
    n_samples : int
        Pre-impact samples (before t = 0, or the onset found) it was estimated from.
    offset_g : float or None
        Mean of the pre-impact samples [g]; None with too few of them.
    standard_error_g : float or None
        Standard error of that mean [g], from the effective sample size.
    removed : bool
        Whether it was subtracted from the whole record.
    """

    n_samples: int
    offset_g: float | None = None
    standard_error_g: float | None = None
    removed: bool = False

    @property
    def standard_errors(self) -> float:
        """|offset| in standard errors: 0 for a zero offset, inf for a non-zero offset of a
        noise-free pre-impact record."""
        if not self.offset_g:
            return 0.0
        return abs(self.offset_g) / self.standard_error_g if self.standard_error_g else np.inf

    @property
    def significant(self) -> bool:
        """Beyond ``OFFSET_SIGNIFICANCE`` standard errors from zero."""
        if self.offset_g is None or self.standard_error_g is None:
            return False
        return abs(self.offset_g) > OFFSET_SIGNIFICANCE * self.standard_error_g

    @property
    def warning(self) -> str:
        """A warning, else ``""``: when the offset is significant and exceeds
        ``OFFSET_WARNING_G`` (the sensor looks mis-zeroed), or when the pre-impact noise is too
        large for the test to find an offset of ``OFFSET_WARNING_G`` (the zero is unchecked)."""
        if self.offset_g is None or self.standard_error_g is None:
            return ""
        if self.significant and abs(self.offset_g) > OFFSET_WARNING_G:
            return (
                f"the acceleration reads {self.offset_g:+.3g} g before impact "
                f"({self._spread()}): the sensor looks mis-zeroed; check the channel"
            )
        detectable_g = OFFSET_SIGNIFICANCE * self.standard_error_g
        if not self.significant and detectable_g > OFFSET_WARNING_G:
            return (
                f"the acceleration before impact is too noisy to check its zero: its mean "
                f"{self.offset_g:+.3g} g has a standard error of {self.standard_error_g:.3g} g, "
                f"so an offset up to {detectable_g:.3g} g would pass unnoticed; check the channel"
            )
        return ""

    def _spread(self) -> str:
        if not self.standard_error_g:
            return "the record before impact is noise-free"
        return (
            f"standard error {self.standard_error_g:.3g} g, {self.standard_errors:.1f} "
            "standard errors"
        )

    def describe(self) -> str:
        """One line: the zero level and what was done with it."""
        if self.offset_g is None:
            return (
                f"zero offset: not checked, {self.n_samples} pre-impact samples "
                f"(at least {MIN_PRE_IMPACT_SAMPLES} needed)"
            )
        level = (
            f"zero offset {self.offset_g:+.3g} g before impact ({self._spread()}, "
            f"{self.n_samples} samples)"
        )
        if self.removed:
            return f"{level}: removed"
        if self.significant:
            return f"{level}: kept (--keep-offset)"
        return f"{level}: not distinguishable from 0, left as it is"


def zero_offset(time_s: np.ndarray, acceleration_mps2: np.ndarray) -> ZeroOffset:
    """Estimate the pre-impact zero level (samples with t < 0) of a raw acceleration.

    The standard error of the mean accounts for correlated noise: the sample size is replaced
    by the effective size n (1 - r1) / (1 + r1) of an AR(1) process with the pre-impact lag-1
    autocorrelation r1 (never more than n).
    """
    before = acceleration_mps2[time_s < 0] / STANDARD_GRAVITY
    n = int(before.size)
    if n < MIN_PRE_IMPACT_SAMPLES:
        return ZeroOffset(n)
    mean = float(np.mean(before))
    deviation = before - mean
    power = float(np.sum(deviation**2))
    if power == 0.0:
        return ZeroOffset(n, mean, 0.0)
    r1 = max(0.0, float(np.sum(deviation[1:] * deviation[:-1]) / power))
    n_effective = max(1.0, n * (1 - r1) / (1 + r1))
    standard_error = float(np.std(before, ddof=1) / np.sqrt(n_effective))
    return ZeroOffset(n, mean, standard_error)


def detect_onset(time_s: np.ndarray, acceleration_g: np.ndarray, threshold_g: float) -> float:
    """Time of impact: the last time before the first crossing of ``-threshold_g`` at which the
    filtered deceleration was still below a tenth of the threshold."""
    crossing = np.nonzero(acceleration_g <= -threshold_g)[0]
    if crossing.size == 0:
        return 0.0
    quiet = np.nonzero(acceleration_g[: crossing[0]] > -0.1 * threshold_g)[0]
    return float(time_s[quiet[-1]]) if quiet.size else float(time_s[0])


def integrate_trapezoid(acceleration_mps2: np.ndarray, dt_s: float, impact_speed_mps: float):
    """Velocity and displacement from x = 0, v = v0 by the trapezoidal rule.

    v[i+1] = v[i] + dt (a[i] + a[i+1]) / 2, x[i+1] = x[i] + dt (v[i] + v[i+1]) / 2: exact for a
    constant deceleration, second order in dt otherwise (forward Euler is first order, a
    one-sample lag; module docstring).
    """
    a = np.asarray(acceleration_mps2, dtype=float)
    velocity = impact_speed_mps + np.concatenate([[0.0], np.cumsum(0.5 * dt_s * (a[1:] + a[:-1]))])
    displacement = np.concatenate([[0.0], np.cumsum(0.5 * dt_s * (velocity[1:] + velocity[:-1]))])
    return velocity, displacement


@dataclass(frozen=True)
class PreprocessedTest:
    """A preprocessed crash test.

    Attributes
    ----------
    test : CrashTest
        What was read.
    native : Pulse
        Filtered, cropped and integrated at the export's sampling rate (its summary is the one
        reported: resampling would clip the peak).
    pulse : Pulse
        The same resampled onto the model step: what identification compares with.
    offset : ZeroOffset
        The acceleration's pre-impact zero level and whether it was removed.
    onset_s : float
        The time of the export taken as the impact [s]: 0, or the detected onset.
    """

    test: CrashTest
    native: Pulse
    pulse: Pulse
    offset: ZeroOffset
    onset_s: float = 0.0


def require_stop(done: PreprocessedTest) -> None:
    """Refuse a test to fit a model to when the car never stops within its record.

    Raises
    ------
    LpmInputError
        Naming the test's file, when the velocity never falls to 0 (a barrier test in which
        the car never stops has no crush to fit; the sign or units of the acceleration may be
        wrong, or the record too short).
    """
    pulse = done.native
    if velocity_crossing(pulse.velocity_mps) is None:
        raise LpmInputError(
            done.test.source,
            f"the car is still at {float(pulse.velocity_mps[-1]) * 3.6:.1f} km/h when the record "
            f"ends at {float(pulse.time_s[-1]):.3f} s: a barrier test in which the car never "
            "stops cannot be fitted (check the sign and units of the acceleration)",
        )


def preprocess(test: CrashTest, options: PreprocessOptions | None = None) -> PreprocessedTest:
    """Filter, crop, integrate and resample a crash test's acceleration.

    Returns
    -------
    PreprocessedTest
        From impact to the first return of x to 0 after the maximum crush, or to the end of the
        record (said in the pulses' ``note``), at the native rate and on the model grid. A
        significant pre-impact zero level is removed first (unless ``remove_offset`` is off).

    Raises
    ------
    LpmInputError
        When the sampling rate is too slow for the filter class or the record has no impact.
    """
    options = options or PreprocessOptions()
    dt = test.sample_interval_s
    problem = check_rate(options.cfc, dt)
    if problem:
        raise LpmInputError(test.source, problem)
    # The record before impact is what the zero level is read from: before t = 0, or with
    # onset detection before the onset found on the record as it is (a record whose clock is
    # off may have no sample before t = 0).
    time_s = test.time_s
    filtered = cfc_filter(test.acceleration_mps2, dt, options.cfc)
    t0 = 0.0
    if options.detect_onset:
        t0 = detect_onset(time_s, filtered / STANDARD_GRAVITY, options.onset_threshold_g)
    offset = zero_offset(time_s - t0, test.acceleration_mps2)
    if options.remove_offset and offset.significant:
        acceleration = test.acceleration_mps2 - offset.offset_g * STANDARD_GRAVITY
        offset = replace(offset, removed=True)
        filtered = cfc_filter(acceleration, dt, options.cfc)
        if options.detect_onset:  # found again on the corrected record
            t0 = detect_onset(time_s, filtered / STANDARD_GRAVITY, options.onset_threshold_g)
    start = int(np.argmin(np.abs(time_s - t0)))
    if abs(time_s[start] - t0) > 0.5 * dt or start >= time_s.size - 2:
        raise LpmInputError(test.source, "the record holds no impact at t = 0")
    acc = filtered[start:]
    velocity, displacement = integrate_trapezoid(acc, dt, test.impact_speed_kmh / 3.6)
    keep, returned = crop_at_return(displacement)
    note = (
        "" if returned else "record ended before the displacement returned to 0; cropped at its end"
    )
    native = Pulse(np.arange(keep) * dt, acc[:keep], velocity[:keep], displacement[:keep], note)
    onset_s = float(time_s[start])
    return PreprocessedTest(test, native, resample(native, options.dt_s), offset, onset_s)


def resample(pulse: Pulse, dt_s: float) -> Pulse:
    """Linear interpolation of every signal onto ``0, dt, 2 dt, ...`` within the pulse."""
    grid = np.arange(0.0, pulse.time_s[-1] + 1e-12, dt_s)
    return Pulse(
        time_s=grid,
        acceleration_mps2=np.interp(grid, pulse.time_s, pulse.acceleration_mps2),
        velocity_mps=np.interp(grid, pulse.time_s, pulse.velocity_mps),
        displacement_m=np.interp(grid, pulse.time_s, pulse.displacement_m),
        note=pulse.note,
    )
