"""A crash pulse: time, acceleration, velocity and displacement on one grid, and its summary."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from lpm.io.atomic import atomic_write_text
from lpm.units import STANDARD_GRAVITY

PULSE_COLUMNS = (
    "time [s]",
    "acceleration [m/s^2]",
    "acceleration [g]",
    "velocity [m/s]",
    "displacement [m]",
)


@dataclass(frozen=True)
class CrashSummary:
    """The numbers a crash engineer reads first.

    Attributes
    ----------
    max_crush_m : float
        Maximum dynamic crush (largest displacement into the barrier) [m].
    time_of_max_crush_s : float
        Time of the maximum crush after impact [s]: where the velocity, interpolated linearly
        between samples, first crosses 0 (the sample of the maximum if it never does).
    peak_deceleration_g : float
        Largest deceleration (positive number) [g].
    rebound_speed_kmh : float
        Largest speed away from the barrier within the record [km/h]; 0 if none.
    """

    max_crush_m: float
    time_of_max_crush_s: float
    peak_deceleration_g: float
    rebound_speed_kmh: float

    def lines(self) -> list[str]:
        """Human-readable lines, one number each."""
        return [
            f"maximum crush      {self.max_crush_m:.4f} m",
            f"time of max crush  {self.time_of_max_crush_s * 1e3:.2f} ms",
            f"peak deceleration  {self.peak_deceleration_g:.2f} g",
            f"rebound speed      {self.rebound_speed_kmh:.2f} km/h",
        ]


@dataclass(frozen=True)
class Pulse:
    """Acceleration, velocity and displacement of the vehicle on one time grid.

    Sign convention: x positive into the barrier (vehicle forward), so a frontal crash has
    negative acceleration and velocity falling from the impact speed.

    Attributes
    ----------
    time_s, acceleration_mps2, velocity_mps, displacement_m : numpy.ndarray
        Samples on the same grid, starting at impact (t = 0, x = 0, v = v0).
    note : str
        How the record was cropped (for example "record ended before x returned to 0").
    """

    time_s: np.ndarray
    acceleration_mps2: np.ndarray
    velocity_mps: np.ndarray
    displacement_m: np.ndarray
    note: str = ""

    @property
    def acceleration_g(self) -> np.ndarray:
        """Acceleration in g."""
        return self.acceleration_mps2 / STANDARD_GRAVITY

    @property
    def peak_index(self) -> int:
        """Index of the largest deceleration (0: at the impact instant)."""
        return int(np.argmin(self.acceleration_mps2))

    def summary(self) -> CrashSummary:
        """Maximum crush, its time, peak deceleration and rebound speed."""
        i_max = int(np.argmax(self.displacement_m))
        crossing = velocity_crossing(self.velocity_mps)
        if crossing is None:
            time_of_max = float(self.time_s[i_max])
        else:
            j, fraction = crossing
            time_of_max = float(self.time_s[j] + fraction * (self.time_s[j + 1] - self.time_s[j]))
        return CrashSummary(
            max_crush_m=float(self.displacement_m[i_max]),
            time_of_max_crush_s=time_of_max,
            peak_deceleration_g=float(max(0.0, -np.min(self.acceleration_g))),
            rebound_speed_kmh=float(max(0.0, -np.min(self.velocity_mps)) * 3.6),
        )

    def to_frame(self) -> pd.DataFrame:
        """The pulse as a table with the documented column names."""
        return pd.DataFrame(
            {
                "time [s]": self.time_s,
                "acceleration [m/s^2]": self.acceleration_mps2,
                "acceleration [g]": self.acceleration_g,
                "velocity [m/s]": self.velocity_mps,
                "displacement [m]": self.displacement_m,
            }
        )

    def write_csv(self, path: Path, columns: tuple[str, ...] = PULSE_COLUMNS) -> None:
        """Write the chosen columns to a CSV file atomically."""
        atomic_write_text(path, self.to_frame()[list(columns)].to_csv(index=False))


def velocity_crossing(velocity_mps: np.ndarray) -> tuple[int, float] | None:
    """Where the velocity first falls from positive to 0 or below: the sample j before it and
    the fraction v_j / (v_j - v_{j+1}) of the interval at which the straight line between the
    two samples crosses 0; None if it never does."""
    v = np.asarray(velocity_mps)
    found = np.nonzero((v[:-1] > 0) & (v[1:] <= 0))[0]
    if found.size == 0:
        return None
    j = int(found[0])
    return j, float(v[j] / (v[j] - v[j + 1]))


def crop_at_return(displacement_m: np.ndarray) -> tuple[int, bool]:
    """Number of samples up to the first return of x to 0 after the maximum crush.

    Parameters
    ----------
    displacement_m : numpy.ndarray
        Displacement starting at impact.

    Returns
    -------
    n_samples : int
        Samples to keep (the first sample with x <= 0 after the maximum is included).
    returned : bool
        False when the record ends before x returns to 0 (then all samples are kept).
    """
    # The first maximum, not the largest: an undamped model under forward Euler swings on with
    # a growing amplitude, and its largest maximum, near the end, never returns.
    falling = np.nonzero(np.diff(displacement_m) < 0.0)[0]
    i_max = int(falling[0]) if falling.size else int(np.argmax(displacement_m))
    after = np.nonzero(displacement_m[i_max:] <= 0.0)[0]
    if after.size == 0:
        return displacement_m.size, False
    return i_max + int(after[0]) + 1, True
