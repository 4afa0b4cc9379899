"""Where a model and the measurement disagree: per test and crash phase (loading, unloading,
after separation), the signatures of the records, and the description of a gap no candidate
explains."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.signal import find_peaks

from lpm.analysis.floor import Floor
from lpm.fit.identify import IdentificationResult, simulate_like
from lpm.fit.objective import residual_weight
from lpm.model.vehicle import VehicleModel
from lpm.signal.pulse import Pulse

SEPARATION_FORCE = 0.02  # of the peak force: below it the car has left the barrier


def phases(pulse: Pulse) -> dict[str, slice]:
    """Loading (to the maximum crush), unloading (to separation), after separation."""
    force = -pulse.acceleration_mps2
    i_max = int(np.argmax(pulse.displacement_m))
    low = np.nonzero(force[i_max:] < SEPARATION_FORCE * force.max())[0]
    i_sep = i_max + int(low[0]) if low.size else force.size
    return {
        "loading": slice(0, i_max + 1),
        "unloading": slice(i_max + 1, i_sep),
        "after_separation": slice(i_sep, force.size),
    }


def locate(result: IdentificationResult, model=None, tests=None) -> dict:
    """Where the squared displacement error lives: share per test and phase, with the RMS of the
    displacement, velocity and acceleration residuals in each (over ``tests``, default the
    identification tests)."""
    model = model or result.model
    rows, total = [], 0.0
    for data in result.identification if tests is None else tests:
        measured = data.done.pulse
        simulated = simulate_like(model, data)
        for phase, part in phases(measured).items():
            rx = simulated.displacement_m[part] - measured.displacement_m[part]
            squared = float(np.sum((rx * residual_weight(measured.time_s.size)) ** 2))
            total += squared
            rows.append(
                {
                    "test": data.name,
                    "phase": phase,
                    "samples": int(rx.size),
                    "E": squared,
                    "rms_displacement_mm": float(np.sqrt(np.mean(rx**2)) * 1e3) if rx.size else 0.0,
                    "rms_velocity_kmh": float(
                        np.sqrt(
                            np.mean(
                                (simulated.velocity_mps[part] - measured.velocity_mps[part]) ** 2
                            )
                        )
                        * 3.6
                    )
                    if rx.size
                    else 0.0,
                    "rms_acceleration_g": float(
                        np.sqrt(
                            np.mean(
                                (simulated.acceleration_g[part] - measured.acceleration_g[part])
                                ** 2
                            )
                        )
                    )
                    if rx.size
                    else 0.0,
                }
            )
    for row in rows:
        row["share"] = row["E"] / total if total > 0 else 0.0
    worst = max(rows, key=lambda row: row["E"])
    return {
        "rows": rows,
        "largest": f"{worst['test']}, {worst['phase']}",
        "largest_share": worst["share"],
    }


def _loop_energy(pulse: Pulse, mass_kg: float) -> tuple[float, float]:
    """Energy absorbed while loading and returned while unloading [J], from -m a against x."""
    force = -mass_kg * pulse.acceleration_mps2
    x = pulse.displacement_m
    i_max = int(np.argmax(x))
    absorbed = float(np.trapezoid(force[: i_max + 1], x[: i_max + 1]))
    returned = float(-np.trapezoid(force[i_max:], x[i_max:]))
    return absorbed, returned


def signatures(result: IdentificationResult) -> dict:
    """Measured against baseline: energy returned, force after separation, secondary peaks, and
    the dominant frequency of the acceleration residual. Descriptive: they decide nothing
    (the hint, :func:`residual_hint`, ranks the candidates)."""
    found = {}
    for data in result.identification:
        measured = data.done.pulse
        simulated = simulate_like(result.model, data)
        mass = result.model.mass_kg
        m_abs, m_ret = _loop_energy(measured, mass)
        s_abs, s_ret = _loop_energy(simulated, mass)
        after = phases(measured)["after_separation"]
        peak = float(np.max(-mass * measured.acceleration_mps2))
        model_force = -mass * simulated.acceleration_mps2[after]

        def peaks(pulse: Pulse) -> int:
            deceleration = -pulse.acceleration_g
            return int(find_peaks(deceleration, prominence=0.2 * deceleration.max())[0].size)

        residual = simulated.acceleration_g - measured.acceleration_g
        spectrum = np.abs(np.fft.rfft(residual - residual.mean()))
        freqs = np.fft.rfftfreq(residual.size, result.model.dt_s)
        band = (freqs >= 5) & (freqs <= 150)
        k = int(np.argmax(np.where(band, spectrum, 0)))
        found[data.name] = {
            "energy_returned_measured": m_ret / m_abs if m_abs > 0 else 0.0,
            "energy_returned_model": s_ret / s_abs if s_abs > 0 else 0.0,
            "model_tension_after_separation_kn": float(max(0.0, -model_force.min()) / 1e3)
            if model_force.size
            else 0.0,
            "measured_force_after_separation_share": float(
                np.max(np.abs(-mass * measured.acceleration_mps2[after])) / peak
            )
            if after.stop > after.start
            else 0.0,
            "secondary_peaks_measured": peaks(measured) - 1,
            "secondary_peaks_model": peaks(simulated) - 1,
            "residual_oscillation_hz": float(freqs[k]),
            "residual_oscillation_share": float(spectrum[k] ** 2 / np.sum(spectrum[band] ** 2))
            if np.any(band)
            else 0.0,
        }
    return found


def unexplained_block(
    result: IdentificationResult,
    model: VehicleModel,
    gap: float,
    floor: Floor,
    hint: dict,
    mispredicted: Sequence[dict] = (),
    in_verification: bool = False,
) -> dict:
    """Where the gap left lives (the test and phase with the largest share, and the time window
    where the displacement residual exceeds half its largest value there), how large it is
    against the floor, and what the residual looks like (the hint's terms, its dominant
    frequency and how much of it a straight line in time carries). ``verification_mispredicted``
    lists the verification crashes the model mispredicts (``mispredicted``,
    :func:`verification_mispredicted`); with ``in_verification`` (the identification tests
    are fitted within the margin) where is sought in those crashes, and
    ``largest_in_identification`` names the identification test and phase where the final
    model's own gap is largest."""
    names = {entry["test"] for entry in mispredicted} if in_verification else set()
    tests = [d for d in result.verification if d.name in names] or result.identification
    where = locate(result, model, tests)
    # Where the identification tests' own (smaller) gap is largest: a test whose header
    # distorts the fit may show there, not in the crash that is mispredicted.
    largest_in_identification = (locate(result, model) if names else where)["largest"]
    worst = max(where["rows"], key=lambda row: row["E"])
    data = next(d for d in tests if d.name == worst["test"])
    measured = data.done.pulse
    simulated = simulate_like(model, data)
    residual = simulated.displacement_m - measured.displacement_m
    part = phases(measured)[worst["phase"]]
    times = measured.time_s[part]
    local = residual[part]
    large = np.nonzero(np.abs(local) >= 0.5 * np.max(np.abs(local)))[0] if local.size else []
    window = [float(times[large[0]]), float(times[large[-1]])] if len(large) else [0.0, 0.0]
    acc = simulated.acceleration_g - measured.acceleration_g
    spectrum = np.abs(np.fft.rfft(acc - acc.mean()))
    freqs = np.fft.rfftfreq(acc.size, model.dt_s)
    band = (freqs >= 5) & (freqs <= 150)
    k = int(np.argmax(np.where(band, spectrum, 0)))
    line = np.polyval(np.polyfit(measured.time_s, residual, 1), measured.time_s)
    total = float(np.sum((residual - residual.mean()) ** 2))
    trend = 1.0 - float(np.sum((residual - line) ** 2)) / total if total > 0 else 0.0
    return {
        "test": worst["test"],
        "phase": worst["phase"],
        "share": worst["share"],
        "time_window_s": window,
        "gap": gap,
        "floor": floor.total,
        "times_floor": gap / floor.total if floor.total > 0 else float("inf"),
        "largest_displacement_residual_mm": float(np.max(np.abs(residual)) * 1e3),
        "hint_terms": hint["terms"],
        "hint_r2": hint["r2"],
        "dominant_acceleration_residual_hz": float(freqs[k]),
        "linear_trend_share": trend,
        "verification_mispredicted": list(mispredicted),
        "largest_in_identification": largest_in_identification,
        # Which crashes test, phase, share and the window describe; gap and times_floor are
        # always the identification tests'.
        "located_in": "verification" if names else "identification",
    }
