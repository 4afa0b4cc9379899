"""The barrier's load cells: the force the wall felt, a measurement the model never saw."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lpm.io.crashtest import CrashTest
from lpm.io.ev5 import read_export_channel
from lpm.signal.filters import cfc_filter
from lpm.signal.pulse import Pulse

BARRIER_CFC = 60


def barrier_force_channels(test: CrashTest) -> list[int]:
    """Curve numbers of the barrier's usable X force channels (VEHNO 0, load cell, newtons)."""
    return [
        info.curve
        for info in test.channels
        if info.vehicle == 0
        and info.sensor_type == "LC"
        and info.y_units == "NWT"
        and info.axis.startswith("X")
        and info.usable
    ]


def barrier_force(test: CrashTest, grid_s: np.ndarray) -> np.ndarray | None:
    """Summed barrier Fx [N], CFC60, compression positive, on ``grid_s`` (times after impact);
    None without load cells."""
    curves = barrier_force_channels(test)
    if not curves:
        return None
    total = None
    time_s = None
    for curve in curves:
        _, time_s, values = read_export_channel(test.source, curve)
        total = values if total is None else total + values
    filtered = cfc_filter(total, float(time_s[1] - time_s[0]), BARRIER_CFC)
    # Load cells report compression with either sign (NHTSA's barriers: negative); the wall's
    # force on the car is returned positive in compression, like the model's c x' + k x.
    filtered = filtered * np.sign(filtered[np.argmax(np.abs(filtered))])
    return np.interp(grid_s, time_s, filtered)


@dataclass(frozen=True)
class ForceComparison:
    """How well a force history matches the barrier's.

    Attributes
    ----------
    peak_measured_n, peak_model_n : float
        Peak forces [N].
    peak_error : float
        (model peak - barrier peak) / barrier peak.
    nrmse : float
        RMS of the difference over the barrier's peak.
    accelerometer_nrmse : float
        The same for -m a of the measured acceleration: how far the input itself is.
    """

    peak_measured_n: float
    peak_model_n: float
    peak_error: float
    nrmse: float
    accelerometer_nrmse: float


def compare_force(barrier_n: np.ndarray, model_n: np.ndarray, accelerometer_n: np.ndarray):
    """Peak-force error and normalised RMS error of a model force against the barrier's."""
    peak = float(np.max(barrier_n))

    def nrmse(force: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.square(force - barrier_n))) / peak)

    return ForceComparison(
        peak,
        float(np.max(model_n)),
        float(np.max(model_n) / peak - 1),
        nrmse(model_n),
        nrmse(accelerometer_n),
    )


def model_force(simulated: Pulse, mass_kg: float) -> np.ndarray:
    """The model's force on the wall, c(|x|) x' + k(|x|) x = -m x'' [N]."""
    return -mass_kg * simulated.acceleration_mps2
