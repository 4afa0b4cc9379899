"""The discrepancy workflow: find where the model and the measurement disagree, name the missing
effect, add it, refit, and show the gap shrink.

1. The baseline is the two-stage identification.
2. The disagreement is located by crash phase (loading to the maximum crush, unloading to the
   separation, after separation) and test, and the signatures that point to a cause are measured
   on the force-crush loop (-m a against x): energy returned, force after separation, secondary
   peaks, a residual oscillation.
3. Every candidate of :data:`lpm.model.effects.EFFECTS` is refitted from the baseline, and so is the
   paper's model itself (the control), with the same effort and from the candidates' answers as
   well: a candidate must beat the better of the identification and the control, so that a
   better optimisation is not taken for physics.
4. A candidate counts only if it is significant on residuals that are honest about correlation:
   the second differences of the displacement residuals every 5 ms (white for twice-integrated
   noise, unlike the displacement itself), scored by the change in the Bayesian information
   criterion; if it closes at least 70 % of the gap; with a verification test, only if it
   predicts that test no worse than twice the baseline; and only if the baseline is above
   twice the floor of the fit (:func:`fit_floor`: what sensor noise and the paper's scheme
   would leave, had the model the right physics). The largest significant
   improvement wins; otherwise ``none``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.linalg import block_diag
from scipy.signal import find_peaks

from lpm.fit.effect_fit import EffectFitResult, fit_effect
from lpm.fit.identify import IdentificationResult, identify, simulate_like, verification_error
from lpm.fit.objective import residual_weight
from lpm.fit.residuals import Residuals
from lpm.io.reader import ReadOptions
from lpm.model.effects import EFFECTS
from lpm.model.simulate import simulate
from lpm.signal.pulse import Pulse

SIGNIFICANCE = -10.0  # BIC change that counts as strong evidence (Kass and Raftery 1995)
BIC_SPACING_S = 5e-3  # spacing of the second differences the BIC is computed on
SEPARATION_FORCE = 0.02  # of the peak force: below it the car has left the barrier
# A missing effect, once added, closes most of the gap; an extension that only trims it is
# fitting noise and scheme error (measured: 54 % on clean virtual tests for second_mass, 99 %
# on hidden unloading and hidden second mass).
MIN_SHRINK = 0.7
# Below this multiple of the fit's floor the baseline leaves nothing for an effect to explain.
FLOOR_MARGIN = 2.0
MIN_PRE_IMPACT_SAMPLES = 20
FLOOR_SMOOTHING_M = 3e-4  # the Jacobian of the floor: the last width of the Ipopt stage
SCHEME_SUBSTEPS = 10  # the continuous crash of the floor: RK4 at a tenth of the model step
# A candidate must predict the verification tests no worse than this factor times the
# baseline: the trap it guards against (GUIDE section 7) misses by centimetres, tens of times
# the baseline's E (measured: 0.11 against 0.004 for a non-predictive unloading refit), while
# refits that found a hidden unloading predicted a verification crash with E 0.0016 against
# the baseline's 0.0012, and 0.028 against 0.016, a few millimetres either way.
VERIFICATION_TOLERANCE = 2.0


@dataclass
class Floor:
    """What a fit of the right physics would still leave, as Etot: the sensor noise and the
    paper's scheme (forward Euler at the model step) outside the span of the baseline's
    residual Jacobian, which a fit absorbs. ``noise`` is None without records before impact."""

    noise: float | None
    scheme: float

    @property
    def total(self) -> float:
        """Noise and scheme together."""
        return self.scheme + (self.noise or 0.0)


@dataclass
class Candidate:
    """One refitted effect and its evidence."""

    effect: str
    fit: EffectFitResult | None
    objective: float
    score: float
    verification: list[float]
    parameters: dict[str, float] = field(default_factory=dict)


@dataclass
class DiscoveryResult:
    """What the workflow found."""

    baseline: IdentificationResult
    candidates: list[Candidate]
    chosen: Candidate | None
    where: dict
    signatures: dict
    notes: list[str]
    floor: Floor

    @property
    def effect(self) -> str:
        """The chosen effect's name, or ``none``."""
        return self.chosen.effect if self.chosen else "none"

    @property
    def model(self):
        """The chosen model (the baseline when the answer is ``none``)."""
        return self.chosen.fit.model if self.chosen else self.baseline.model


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


def locate(result: IdentificationResult, model=None) -> dict:
    """Where the squared displacement error lives: share per test and phase, with the RMS of the
    displacement, velocity and acceleration residuals in each."""
    model = model or result.model
    rows, total = [], 0.0
    for data in result.identification:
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
    the dominant frequency of the acceleration residual."""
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


def integrated_noise_covariance(time_s: np.ndarray, density: float) -> np.ndarray:
    """Covariance of white acceleration noise integrated twice from t = 0 [m^2].

    ``density`` is the noise variance times its sample interval [m^2/s^3]; then
    cov(x(t), x(u)) = density (t u m - (t + u) m^2 / 2 + m^3 / 3) with m = min(t, u), whose
    diagonal is density t^3 / 3.
    """
    t, u = np.meshgrid(time_s, time_s, indexing="ij")
    m = np.minimum(t, u)
    return density * (t * u * m - (t + u) * m**2 / 2 + m**3 / 3)


def _outside(basis: np.ndarray, covariance: np.ndarray) -> float:
    """trace((I - P) S (I - P)) for the projection P onto an orthonormal ``basis``."""
    return float(np.trace(covariance) - np.trace(basis.T @ covariance @ basis))


def fit_floor(result: IdentificationResult) -> Floor:
    """The floor of the baseline's fit (see :class:`Floor`).

    Noise: the raw acceleration before t = 0 is noise; integrated twice from the impact (the
    filter keeps its low frequencies, which drive the drift), white noise of variance s^2
    sampled every h has the covariance of :func:`integrated_noise_covariance`, nearly all of
    which a fit absorbs (a twice-integrated random walk is mostly one smooth bend). Scheme: the
    baseline simulated with forward Euler at its step against the same parameters with RK4 at a
    tenth of it (a continuous crash); the paper's model, fitted to a crash it describes, still
    leaves the part of that difference its parameters cannot follow. Measured on clean virtual
    series: 5e-5 to 9e-5, where the baselines reached 9e-5 to 4e-4 and a second mass trimmed up
    to 90 % of a 9e-5 baseline; with hidden effects the baselines were 100 to 1000 times their
    floor. Both parts weigh the residuals as Eq. 9.
    """
    model = result.model
    measurements = result.problem.measurements
    _, jac = Residuals(model, measurements, "smooth")(model.values, FLOOR_SMOOTHING_M)
    u, singular, _ = np.linalg.svd(jac[:, result.problem.free], full_matrices=False)
    basis = u[:, singular > singular[0] * 1e-10]
    fine = replace(model, dt_s=model.dt_s / SCHEME_SUBSTEPS, integrator="rk4")
    scheme = []
    for meas in measurements:
        length = meas.displacement_m.size
        duration = (length - 1) * model.dt_s
        coarse = simulate(model, meas.impact_speed_kmh, duration_s=duration).displacement_m
        exact = simulate(fine, meas.impact_speed_kmh, duration_s=duration).displacement_m
        scheme.append((exact[::SCHEME_SUBSTEPS][:length] - coarse) * residual_weight(length))
    difference = np.concatenate(scheme)
    blocks = []
    for data in result.identification:
        test = data.done.test
        before = test.acceleration_mps2[test.time_s < 0]
        if before.size < MIN_PRE_IMPACT_SAMPLES:
            blocks = None
            break
        t = data.done.pulse.time_s
        density = float(np.var(before)) * test.sample_interval_s
        blocks.append(integrated_noise_covariance(t, density) * residual_weight(t.size) ** 2)
    noise = _outside(basis, block_diag(*blocks)) if blocks else None
    return Floor(noise, _outside(basis, np.outer(difference, difference)))


def decorrelated_bic(result: IdentificationResult, model, n_parameters: int) -> float:
    """BIC on the second differences of the displacement residuals of every test, taken every
    :data:`BIC_SPACING_S`.

    Second differences of twice-integrated white noise are white at any spacing. At the model
    step they weigh the acceleration's high frequencies (noise, structural ringing, contact
    spikes), where no effect lives: measured there, a hidden engine whose refit closed 97 % of
    the gap scored -8.6, and an unloading refit 32 % worse than the baseline scored -20.7; every
    5 ms, -23.9 and -1.5.
    """
    spacing = max(1, round(BIC_SPACING_S / model.dt_s))
    parts = []
    for data in result.identification:
        measured = data.done.pulse.displacement_m
        simulated = simulate_like(model, data).displacement_m
        parts.append(np.diff((simulated - measured)[::spacing], 2))
    r = np.concatenate(parts)
    return float(r.size * np.log(np.mean(r**2)) + n_parameters * np.log(r.size))


def verification_errors(result: IdentificationResult, model) -> list[float]:
    """E of every verification test for a model (with or without an effect)."""
    return [verification_error(model, data) for data in result.verification]


def discover(
    identification_paths: Sequence[str],
    verification_paths: Sequence[str] = (),
    *,
    seed: int | None = 0,
    effects: Sequence[str] | None = None,
    epochs: int = 268,
    effect_epochs: int = 150,
    read_options: ReadOptions | None = None,
) -> DiscoveryResult:
    """Run the workflow; see the module docstring (``read_options`` as for ``identify``)."""
    names = list(effects) if effects else list(EFFECTS)
    unknown = [name for name in names if name not in EFFECTS]
    if unknown:
        raise ValueError(f"unknown effect(s) {', '.join(unknown)}; known: {', '.join(EFFECTS)}")
    baseline = identify(
        identification_paths,
        verification_paths,
        seed=seed,
        epochs=epochs,
        read_options=read_options,
    )
    fits = {
        name: fit_effect(
            baseline.problem, baseline.model, (EFFECTS[name],), seed=seed, epochs=effect_epochs
        )
        for name in names
    }
    # The control: the paper's model refitted with the candidates' effort, from their answers
    # too (an extension can lead the optimiser out of a poor basin of the paper's model). If it
    # beats the identification's answer, it is the baseline the candidates must beat.
    control = fit_effect(
        baseline.problem,
        baseline.model,
        (),
        seed=seed,
        epochs=effect_epochs,
        theta_starts=[fit.model.theta for fit in fits.values()],
    )
    notes = []
    if control.objective < float(np.sum(baseline.per_test_errors())):
        notes.append(
            f"the control refit of the paper's model improved the baseline "
            f"({float(np.sum(baseline.per_test_errors())):.4g} -> "
            f"{control.objective:.4g}); it is the baseline"
        )
        baseline = replace(baseline, model=control.model)
    n_base = int(baseline.problem.free.sum())
    bic_base = decorrelated_bic(baseline, baseline.model, n_base)
    verify_base = verification_errors(baseline, baseline.model)
    candidates = []
    for name, fit in fits.items():
        score = decorrelated_bic(baseline, fit.model, int(fit.model.free.sum()))
        candidates.append(
            Candidate(
                name,
                fit,
                fit.objective,
                score - bic_base,
                verification_errors(baseline, fit.model),
                dict(fit.model.effect_parameters),
            )
        )
    base_total = float(np.sum(baseline.per_test_errors()))
    floor = fit_floor(baseline)
    at_floor = base_total < FLOOR_MARGIN * floor.total
    noise = "no record before impact" if floor.noise is None else f"{floor.noise:.2g}"
    notes.append(
        f"floor of the fit: Etot {floor.total:.3g} (scheme {floor.scheme:.2g}, noise {noise})"
        + (
            f"; the baseline is within {FLOOR_MARGIN:g} times of it, nothing left to explain"
            if at_floor
            else ""
        )
    )

    def significant(c: Candidate) -> bool:
        predicts = not verify_base or sum(c.verification) <= VERIFICATION_TOLERANCE * sum(
            verify_base
        )
        shrink = 1.0 - c.objective / base_total if base_total > 0 else 0.0
        return c.score < SIGNIFICANCE and shrink >= MIN_SHRINK and predicts and not at_floor

    good = [c for c in candidates if significant(c)]
    chosen = min(good, key=lambda c: c.objective) if good else None
    for c in candidates:
        verdict = "chosen" if c is chosen else ("significant" if c in good else "not significant")
        notes.append(
            f"{c.effect}: Etot {c.objective:.4g} (baseline {base_total:.4g}), "
            f"BIC change {c.score:+.1f} on decorrelated residuals, {verdict}"
        )
    return DiscoveryResult(
        baseline, candidates, chosen, locate(baseline), signatures(baseline), notes, floor
    )
