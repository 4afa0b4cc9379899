"""The residual hint: a sparse regression of the force the model misses on a few terms of the
measured motion (SINDy-style). It orders the candidate refits; it decides nothing."""

from __future__ import annotations

import numpy as np

from lpm.fit.identify import IdentificationResult, simulate_like
from lpm.model.effects import Effect
from lpm.model.vehicle import VehicleModel

HINT_THRESHOLD = 0.05  # STLSQ: a term stays when it carries this share of the residual's RMS
HINT_TERMS_REPORTED = 3
HINT_SMOOTHING_S = 0.02  # moving average of the residual force and the terms: no ringing


def _moving_average(values: np.ndarray, width: int) -> np.ndarray:
    return np.convolve(values, np.ones(width) / width, mode="same")


def residual_hint(result: IdentificationResult, model: VehicleModel) -> dict:
    """A sparse regression of the residual force on a few terms, SINDy-style.

    The residual force -m (a_measured - a_model) [N] of every identification test is regressed
    on terms of the measured crush x, velocity v, the crush since the maximum and the sign of
    v (:func:`hint_library`) by sequentially thresholded least squares (Brunton, Proctor and
    Kutz 2016): least squares on unit-RMS columns, then terms whose part carries less than
    :data:`HINT_THRESHOLD` of the residual's RMS are dropped and the rest refitted, until no
    term drops; both sides are first averaged over :data:`HINT_SMOOTHING_S` (the structure's
    ringing is no force of the crash). Reported: the share of the residual's variance the
    sparse fit explains (``r2``) and the terms that carry most of it (by what the fit loses
    without each), with their coefficients in their own units.
    """
    rows, targets = [], []
    for data in result.identification:
        measured = data.done.pulse
        simulated = simulate_like(model, data)
        n = min(measured.time_s.size, simulated.time_s.size)
        targets.append(
            -model.mass_kg * (measured.acceleration_mps2[:n] - simulated.acceleration_mps2[:n])
        )
        rows.append(hint_library(measured.displacement_m[:n], measured.velocity_mps[:n]))
    names = list(rows[0])
    width = max(1, round(HINT_SMOOTHING_S / model.dt_s))
    library = np.vstack(
        [np.column_stack([_moving_average(r[name], width) for name in names]) for r in rows]
    )
    target = np.concatenate([_moving_average(t, width) for t in targets])
    scale = np.sqrt(np.mean(library**2, axis=0))
    usable = scale > 0
    columns = np.where(usable, library / np.where(usable, scale, 1.0), 0.0)
    rms = float(np.sqrt(np.mean(target**2)))
    total = float(np.sum(target**2))

    def fit(active: np.ndarray) -> tuple[np.ndarray, float]:
        coefficients = np.zeros(len(names))
        if active.any():
            coefficients[active] = np.linalg.lstsq(columns[:, active], target, rcond=None)[0]
        left = float(np.sum((target - columns @ coefficients) ** 2))
        return coefficients, 1.0 - left / total if total > 0 else 0.0

    active = usable.copy()
    for _ in range(len(names)):
        coefficients, r2 = fit(active)
        keep = active & (np.abs(coefficients) >= HINT_THRESHOLD * rms)
        if np.array_equal(keep, active):
            break
        active = keep
    coefficients, r2 = fit(active)
    # A term's share: what the fit loses without it (terms in crush and velocity are far from
    # orthogonal, so the sizes of their coefficients say little), over the sum of these.
    loss = np.zeros(len(names))
    for j in np.nonzero(active)[0]:
        without = active.copy()
        without[j] = False
        loss[j] = max(r2 - fit(without)[1], 0.0)
    share = loss / loss.sum() if loss.sum() > 0 else loss
    order = [int(j) for j in np.argsort(-share) if share[j] > 0]
    return {
        "residual_rms_n": rms,
        "r2": r2,
        "terms": [
            {
                "term": names[j],
                "coefficient": float(coefficients[j] / scale[j]),
                "share": float(share[j]),
            }
            for j in order[:HINT_TERMS_REPORTED]
        ],
        "shares": {names[j]: float(share[j]) for j in range(len(names))},
    }


def hint_library(x: np.ndarray, v: np.ndarray) -> dict[str, np.ndarray]:
    """The hint's terms on a measured crash: crush x [m] and velocity v [m/s] and products,
    the crush since its maximum, hinges in v (crushing, rebounding) and a constant."""
    rebound = (v < 0).astype(float)
    since_max = np.maximum.accumulate(x) - x
    return {
        "1": np.ones_like(x),
        "x": x,
        "v": v,
        "x^2": x**2,
        "x v": x * v,
        "v |v|": v * np.abs(v),
        "[v < 0]": rebound,
        "x [v < 0]": x * rebound,
        "v [v < 0]": v * rebound,
        "x_max - x": since_max,
        "x max(v, 0)^0.2": x * np.maximum(v, 0.0) ** 0.2,
    }


def hint_share(hint: dict, effect: Effect) -> float:
    """The share of the hint's sparse fit that lies on the terms an effect declares
    (``Effect.hint_terms``; 0 for one that declares none)."""
    return float(sum(hint["shares"].get(term, 0.0) for term in effect.hint_terms))
