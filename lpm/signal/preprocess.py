"""Preprocessing as in the paper: CFC filter, crop from impact, forward-Euler integration,
resampling onto the model step."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lpm.errors import LpmInputError
from lpm.io.crashtest import CrashTest
from lpm.signal.filters import cfc_filter, check_rate
from lpm.signal.pulse import Pulse, crop_at_return
from lpm.units import STANDARD_GRAVITY

DEFAULT_CFC = 180
DEFAULT_DT_S = 1.25e-3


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
    """

    cfc: float = DEFAULT_CFC
    dt_s: float = DEFAULT_DT_S
    detect_onset: bool = False
    onset_threshold_g: float = 2.0

    def __post_init__(self) -> None:
        if not self.cfc > 0:
            raise ValueError("cfc must be positive")
        if not self.dt_s > 0:
            raise ValueError("dt_s must be positive")
        if not self.onset_threshold_g > 0:
            raise ValueError("onset_threshold_g must be positive")


def detect_onset(time_s: np.ndarray, acceleration_g: np.ndarray, threshold_g: float) -> float:
    """Time of impact: the last time before the first crossing of ``-threshold_g`` at which the
    filtered deceleration was still below a tenth of the threshold."""
    crossing = np.nonzero(acceleration_g <= -threshold_g)[0]
    if crossing.size == 0:
        return 0.0
    quiet = np.nonzero(acceleration_g[: crossing[0]] > -0.1 * threshold_g)[0]
    return float(time_s[quiet[-1]]) if quiet.size else float(time_s[0])


def integrate_euler(acceleration_mps2: np.ndarray, dt_s: float, impact_speed_mps: float):
    """Forward-Euler velocity and displacement from x = 0, v = v0.

    v[i+1] = v[i] + dt a[i], x[i+1] = x[i] + dt v[i].
    """
    velocity = impact_speed_mps + dt_s * np.concatenate([[0.0], np.cumsum(acceleration_mps2[:-1])])
    displacement = dt_s * np.concatenate([[0.0], np.cumsum(velocity[:-1])])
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
    """

    test: CrashTest
    native: Pulse
    pulse: Pulse


def preprocess(test: CrashTest, options: PreprocessOptions | None = None) -> PreprocessedTest:
    """Filter, crop, integrate and resample a crash test's acceleration.

    Returns
    -------
    PreprocessedTest
        From impact to the first return of x to 0 after the maximum crush, or to the end of the
        record (said in the pulses' ``note``), at the native rate and on the model grid.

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
    filtered = cfc_filter(test.acceleration_mps2, dt, options.cfc)
    time_s = test.time_s
    t0 = 0.0
    if options.detect_onset:
        t0 = detect_onset(time_s, filtered / STANDARD_GRAVITY, options.onset_threshold_g)
    start = int(np.argmin(np.abs(time_s - t0)))
    if abs(time_s[start] - t0) > 0.5 * dt or start >= time_s.size - 2:
        raise LpmInputError(test.source, "the record holds no impact at t = 0")
    acc = filtered[start:]
    velocity, displacement = integrate_euler(acc, dt, test.impact_speed_kmh / 3.6)
    keep, returned = crop_at_return(displacement)
    note = (
        "" if returned else "record ended before the displacement returned to 0; cropped at its end"
    )
    native = Pulse(np.arange(keep) * dt, acc[:keep], velocity[:keep], displacement[:keep], note)
    return PreprocessedTest(test, native, resample(native, options.dt_s))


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
