"""The discrepancy workflow: find where the model and the measurement disagree, name the missing
effects one after another, add them, refit, and say what is left.

1. The baseline is the two-stage identification; the *floor* of its fit (:func:`fit_floor`) is
   what sensor noise and the model's scheme would leave had the model the right physics.
2. If the baseline is within :data:`FLOOR_MARGIN` times its floor there is nothing to explain:
   the verdict is ``none``.
3. Otherwise the paper's model is first refitted alike (the control: if it beats the
   identification, it is the baseline and the candidates extend it), then a round (a *step*)
   refits every remaining candidate effect on the current model
   (:func:`lpm.fit.effect_fit.fit_effect`, from the current model itself among its starts: every
   candidate is nested, so none ends worse than its base), in parallel over the cores, in the
   order of the data-driven hint (:func:`residual_hint`). A
   candidate is accepted when it closes at least :data:`MIN_SHRINK` of the gap above the floor,
   with verification tests predicts them no worse than :data:`VERIFICATION_TOLERANCE` times
   the current model, and acts as it describes in the refitted model's crashes
   (:meth:`lpm.model.effects.Effect.inactive`: an engine that meets the barrier at impact, or
   only after the maximum crush, is no engine stopped after a gap); of the accepted ones
   within :data:`EQUAL_CANDIDATES_RATIO` of the
   lowest Etot, the best prediction of the verification tests is added.
4. Rounds go on until the fit is at its floor or no candidate is accepted (:func:`_search_on`:
   the first round only when the baseline is beyond the margin). A later round refits, beside
   the candidates, the current model's effects spread afresh alike (its *control*: when it
   fits better it becomes the current model, so that a candidate is credited only with what
   its own effect adds), and once the current model is within the margin a candidate must
   leave at most 1/:data:`FLOOR_MARGIN` of its Etot (the current model is then beyond the
   margin of the fit with the effect, as the baseline had to be beyond the floor's). With two
   or more effects added, a backward elimination ends the search (:func:`_prune`). The
   verdict is ``explained`` when what is left is within the floor's margin and the final model
   predicts every verification crash: its measured maximum crush within the model's 95 % band
   at its speed, its record within :data:`VERIFICATION_REFUSAL_RMS_M` rms
   (:func:`verification_mispredicted`; ``none`` alike when nothing was added), else
   ``unexplained`` (where it is, how large, and what the residual looks like): a model that fits
   the identification crashes and mispredicts one it has not seen does not explain the data
   (measured on a development series whose 32.4 km/h header says 35 km/h: an engine fits it to
   6.8 times the floor, and the verification crash's crush, 228 mm, lies outside the band,
   235-270 mm).

The rules rest on the floor and on a crash the fit has not seen, not on a likelihood of
independent residuals: the displacement residuals are twice-integrated and strongly correlated
(their second differences every 5 ms, on which the previous rule computed a BIC, were reported
with a lag-1 correlation of about 0.23), and a BIC change on them is large for any extension
that trims scheme error (-195 for the wrong candidate, ``second_mass``, on the embedded
series). An extension must instead close most of what lies above what noise, scheme and filter
leave, and predict the verification crashes about as well or better. The hint and the
signatures decide nothing: the hint orders the refits, the signatures are descriptive.
"""

from __future__ import annotations

import multiprocessing
import sys
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.linalg import block_diag
from scipy.signal import find_peaks

from lpm.analysis.predict import predict
from lpm.errors import LpmInputError
from lpm.fit import DEFAULT_SCHEME, usable_cores
from lpm.fit.effect_fit import (
    SPREAD_STARTS_PER_PARAMETER,
    EffectFitResult,
    candidate_seed,
    fit_effect,
)
from lpm.fit.identify import (
    Bounds,
    IdentificationResult,
    identify,
    simulate_like,
    verification_error,
)
from lpm.fit.local_stage import LocalSolver, ctrl_c_stops_solves
from lpm.fit.objective import residual_weight
from lpm.fit.problem import IdentificationProblem
from lpm.fit.residuals import Residuals
from lpm.io.reader import ReadOptions
from lpm.model.effects import Effect
from lpm.model.registry import known_effects, load_effects, user_effect_files
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel
from lpm.signal.filters import cfc_filter
from lpm.signal.metrics import pulse_metrics
from lpm.signal.preprocess import DEFAULT_CFC, integrate_trapezoid
from lpm.signal.pulse import Pulse

SEPARATION_FORCE = 0.02  # of the peak force: below it the car has left the barrier
# A missing effect, once added, closes most of the gap above the floor; an extension that only
# trims it is fitting noise and scheme error (measured before these rules: 54 % of the whole gap
# on clean virtual tests for second_mass, 99 % on hidden unloading and hidden second mass).
MIN_SHRINK = 0.7
# Within this multiple of the fit's floor nothing is left for an effect to explain. The floor
# counts noise, scheme and filter, not what the paper's pipeline itself cannot follow on a
# crash of its own family (Cest estimated from the tests, an unconverged NLP), which is larger:
# measured on development series (seed 7), a clean series left 5.5 times its floor after the
# identification (4.3 after the control refit; Ipopt from it with 300 iterations a step, 3.9),
# a mis-zeroed one with the offset removed 7.2 times, and on both a heavily damped second mass
# that never reaches the barrier then closed 76-84 % of what lay above the floor (it smooths the
# model's pulse like the filter). Set from those two series, before the held-out family ran.
FLOOR_MARGIN = 8.0
# Accepted candidates within this ratio of the best one's Etot are equally good fits; the one
# that predicts the verification tests best is added (measured on hidden unloading with a
# hidden engine: a Maxwell element left 0.0202 and predicted E 0.018, the engine 0.0213 and
# 0.009). Without verification tests, the lowest Etot.
EQUAL_CANDIDATES_RATIO = 1.25
MIN_PRE_IMPACT_SAMPLES = 20
FLOOR_SMOOTHING_M = 3e-4  # the Jacobian of the floor: the last width of the Ipopt stage
FLOOR_TAIL_S = 0.02  # the floor's continuous crash runs this much past the record (filter edge)
# The floor's refit starts where the baseline fits the *recorded* crash, which on a stiff model
# is far from where the model fits its own continuous crash (v10146: Etot 0.13 at the start,
# forward Euler up to 16 mm off RK4). With the identification's 60 Ipopt iterations a width
# (set for refining a global stage's best) the last width ended at its iteration limit at
# 5.5e-4, above the baseline itself (2.5e-4): no floor. With 150 or more it ends by Ipopt's
# stagnation test at 7.3e-5 (the global stage and Ipopt from its best: 7.3e-5 too); on the
# embedded series 60 and 1000 give the same 6.0e-5. But a longer run is not always lower on
# the exact model: on two clean development series (paper and wide families, seed 1) 300
# iterations ended at 4.6e-4 and 3.9e-4 where 60 had reached 1.3e-4 and 1.2e-4, the first
# above its baseline (4.3e-4). Both runs are upper bounds of the floor's minimum: the lower is
# taken. Resumed while still stopped by the limit.
FLOOR_MAX_ITER = 300
FLOOR_RESUMES = 3
FLOOR_RESUME_GAIN = 0.01
# A candidate must predict the verification tests no worse than this factor times the current
# model: the trap it guards against (GUIDE section 7) misses by centimetres, tens of times the
# baseline's E (measured: 0.11 against 0.004 for a non-predictive unloading refit), while
# refits that found a hidden unloading predicted a verification crash with E 0.0016 against
# the baseline's 0.0012, and 0.028 against 0.016, a few millimetres either way. (Raised from
# 1.5 after a development benchmark; fixed since, before the held-out family was run.)
VERIFICATION_TOLERANCE = 2.0
# The final model must predict a verification crash's record within this rms displacement for
# the verdict to be explained (or none): a larger miss is one by centimetres, the scale at which
# GUIDE section 7's naive fit fails its fourth crash, whatever the maximum crush. Measured before
# the rule (session 9): the right answers of the held-out runs of heldout2-heldout5 predicted
# their verification crashes within 0.7-11 mm rms (E 0.0005-0.12); the misreported speeds of
# heldout5 were missed by 43 and 63 mm, and an outside tester's misreported speed (36 km/h for
# 32.4) was explained by an engine whose verification crush lay inside a band widened by its
# spiky baseline's floor, its record missed by 92 mm (E 8.54).
VERIFICATION_REFUSAL_RMS_M = 0.02
# Once the model holds effects, every refit spreads their parameters afresh with the new
# effect's (an effect fitted without the one still missing may sit in a wrong basin; see
# :func:`lpm.fit.effect_fit.fit_effect`), with this many times the starts per parameter:
# measured on the development series with a hidden engine and unloading, the engine and the
# unloading refitted together from the control with one start per parameter ended at Etot
# 2.3e-4 (engine fraction 0.30, gap 0.20 m, unloading share 0.40), with two at 6.3e-6 (0.19,
# 0.121 m and 1.0; the truth 0.2, 0.12 m, the plastic unloading alone).
LATER_STEP_SPREAD = 2
HINT_THRESHOLD = 0.05  # STLSQ: a term stays when it carries this share of the residual's RMS
HINT_TERMS_REPORTED = 3
HINT_SMOOTHING_S = 0.02  # moving average of the residual force and the terms: no ringing
# The refit of a model as it is, without a new effect: before the first step the paper's model
# refitted alike; in a later step the current model's effects spread afresh as every candidate
# spreads them, so that a candidate is credited only with what its own effect adds (measured
# on two hidden engines of the family heldout3, found first in wrong basins at 11 and 15 times
# the floor: a rate-sensitive crush refitted with the engine spread afresh closed the rest and
# was added, while the engine was what moved).
CONTROL = "(control)"
PRUNE_SEED_STEP = 1000  # the pruning rounds' seeds: past any step's number


def _moving_average(values: np.ndarray, width: int) -> np.ndarray:
    return np.convolve(values, np.ones(width) / width, mode="same")


@dataclass
class Floor:
    """What a fit of the right physics would still leave, as Etot: the paper's scheme (forward
    Euler at the model step) after a refit, and the sensor noise outside the span of the
    baseline's residual Jacobian, which a fit absorbs. ``noise`` is None without records before
    impact."""

    noise: float | None
    scheme: float

    @property
    def total(self) -> float:
        """Noise and scheme together."""
        return self.scheme + (self.noise or 0.0)


@dataclass
class Candidate:
    """One refitted effect of one step and the rules it met or failed."""

    effect: str
    fit: EffectFitResult
    verification: list[float]
    score: float
    verdict: str = "rejected"
    reasons: list[str] = field(default_factory=list)

    @property
    def objective(self) -> float:
        """Etot of the refit."""
        return self.fit.objective

    @property
    def base_objective(self) -> float:
        """Etot of the model it extends."""
        return self.fit.base_objective

    @property
    def parameters(self) -> dict[str, float]:
        """The refitted effects' parameters."""
        return dict(self.fit.model.effect_parameters)


@dataclass
class Step:
    """One round: the candidates refitted on the current model and the one added, if any."""

    added: str | None
    gap_before: float
    gap_after: float
    candidates: list[Candidate]
    hint: dict
    # Candidates that met every rule but were not added (a better or equal fit was): the data
    # do not single out the one added.
    rivals: list[Candidate] = field(default_factory=list)
    # Etot of the step's control (a later step's refit of the current model's effects alone;
    # None in the first step) and whether it became the current model the candidates were
    # judged against (their ``base_objective`` stays the model they extend).
    control_objective: float | None = None
    control_adopted: bool = False


@dataclass
class DiscoveryResult:
    """What the workflow found.

    ``verdict`` is ``none`` (the baseline was at its floor), ``explained`` (effects were added
    and what is left is within the floor's margin) or ``unexplained`` (a gap above the floor
    remains that no candidate explains, or the final model mispredicts a verification crash;
    ``unexplained`` then says where and what it looks like).
    """

    baseline: IdentificationResult
    model: VehicleModel
    steps: list[Step]
    verdict: str
    floor: Floor
    where: dict
    signatures: dict
    hint: dict
    unexplained: dict | None
    notes: list[str]
    # Effects added in a step and removed at the end (:func:`_prune`): each with its name
    # (``effect``), Etot with it (``gap_before``) and refitted without it (``gap_after``), and
    # the rules the model with it failed against the model without it (``reasons``).
    removed: list[dict] = field(default_factory=list)
    refits: list[EffectFitResult] = field(default_factory=list)

    @property
    def refits_converged(self) -> float | None:
        """The share of the refits whose taken answer converged at Ipopt's tolerance
        (:attr:`lpm.fit.effect_fit.EffectFitResult.converged`); None when none ran."""
        if not self.refits:
            return None
        return float(np.mean([fit.converged for fit in self.refits]))

    @property
    def effects(self) -> list[str]:
        """The effects of the final model, in the order added."""
        gone = {entry["effect"] for entry in self.removed}
        return [step.added for step in self.steps if step.added and step.added not in gone]

    @property
    def effect(self) -> str:
        """The first effect added, or ``none``."""
        return self.effects[0] if self.effects else "none"

    @property
    def gap_before(self) -> float:
        """Etot of the baseline."""
        return float(np.sum(self.baseline.problem.errors_of(self.baseline.model)))

    @property
    def gap_after(self) -> float:
        """Etot of the final model."""
        if self.removed:
            return self.removed[-1]["gap_after"]
        return self.steps[-1].gap_after if self.steps else self.gap_before

    @property
    def candidates(self) -> list[Candidate]:
        """Every candidate of every step."""
        return [c for step in self.steps for c in step.candidates]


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


def recorded_crash(model: VehicleModel, data, length: int) -> np.ndarray:
    """The displacement [m] a test's recording and preprocessing would give of a model's
    continuous crash: RK4 at the export's sample interval, quiet before impact as long as the
    record, the J211 filter, the integration and the model grid of :mod:`lpm.signal`."""
    test = data.done.test
    dt = test.sample_interval_s
    duration = (length - 1) * model.dt_s + FLOOR_TAIL_S
    fine = replace(model, dt_s=dt, integrator="rk4")
    crash = simulate(fine, test.impact_speed_kmh, duration_s=duration)
    before = int(np.sum(test.time_s < 0))
    acceleration = np.concatenate([np.zeros(before), crash.acceleration_mps2])
    filtered = cfc_filter(acceleration, dt, DEFAULT_CFC)[before:]
    _, displacement = integrate_trapezoid(filtered, dt, test.impact_speed_kmh / 3.6)
    grid = np.arange(length) * model.dt_s
    return np.interp(grid, np.arange(displacement.size) * dt, displacement)


def _floor_refit(problem: IdentificationProblem, start: np.ndarray) -> float:
    """The lowest Etot (exact model) the Ipopt stage reaches from ``start`` through the schedule
    without its widest width, with the identification's iterations a width and with
    :data:`FLOOR_MAX_ITER`; the longer run is resumed from where it ended while a width was
    stopped by the iteration limit and the run gained at least :data:`FLOOR_RESUME_GAIN` (at
    most :data:`FLOOR_RESUMES` times). Every run is an upper bound of the floor's minimum, and
    a longer one is not always lower on the exact model (it minimises the smooth one)."""
    short = LocalSolver(problem)
    widths = short.options.smoothing_steps_m[1:] or short.options.smoothing_steps_m
    found = [short.solve(start, widths).objective]
    solver = LocalSolver(problem, replace(short.options, max_iter=FLOOR_MAX_ITER))
    run = solver.solve(start, widths)
    found.append(run.objective)
    for _ in range(FLOOR_RESUMES):
        if "Maximum_Iterations_Exceeded" not in run.statuses:
            break
        resumed = solver.solve(run.values, widths)
        gained = run.objective - resumed.objective
        run = resumed
        found.append(run.objective)
        if gained < FLOOR_RESUME_GAIN * (run.objective + gained):
            break
    return min(found)


def fit_floor(result: IdentificationResult) -> Floor:
    """The floor of the baseline's fit (see :class:`Floor`).

    Scheme: the baseline's model (forward Euler at its step) refitted by the Ipopt stage
    (:func:`_floor_refit`), from the baseline, to the continuous crash of that same model as
    the tests' recording and preprocessing would give it (:func:`recorded_crash`): what the
    model's scheme and the filter leave on a crash the model describes exactly.
    (The part of the scheme's difference outside the span of the residual Jacobian, which this
    floor used to be, is a linearisation; measured on a clean virtual series, the paper's model
    at the true parameters left Etot 0.019, refitted from them 2.5e-4, the linear floor said
    3.9e-5, and a second mass then "explained" a clean series.) Noise: the raw acceleration
    before t = 0 is noise; integrated twice from the impact (the filter keeps its low
    frequencies, which drive the drift), white noise of variance s^2 sampled every h has the
    covariance of :func:`integrated_noise_covariance`, nearly all of which a fit absorbs (a
    twice-integrated random walk is mostly one smooth bend): its part outside the span of the
    baseline's residual Jacobian. Both parts weigh the residuals as Eq. 9.
    """
    model = result.model
    problem = result.problem
    measurements = problem.measurements
    continuous = [
        replace(meas, displacement_m=recorded_crash(model, data, meas.displacement_m.size))
        for meas, data in zip(measurements, result.identification, strict=True)
    ]
    scheme_problem = replace(problem, template=model, measurements=continuous)
    scheme = _floor_refit(scheme_problem, model.values)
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
    noise = None
    if blocks:
        _, jac = Residuals(model, measurements, "smooth")(model.values, FLOOR_SMOOTHING_M)
        u, singular, _ = np.linalg.svd(jac[:, problem.free], full_matrices=False)
        basis = u[:, singular > singular[0] * 1e-10]
        noise = _outside(basis, block_diag(*blocks))
    return Floor(noise, scheme)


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


def verification_mispredicted(result: IdentificationResult, model: VehicleModel) -> list[dict]:
    """The verification crashes the model mispredicts: their measured maximum crush outside the
    model's 95 % band at their speed (:func:`lpm.analysis.predict.predict`, estimated from the
    identification tests as ``lpm predict`` estimates it; on held-out virtual families the band
    held the measured crush of 72 of 72 unseen crashes, README "Is the band honest?"), or their
    record missed by more than :data:`VERIFICATION_REFUSAL_RMS_M` rms. Each with its ``test``,
    ``impact_speed_kmh``, the ``measured_max_crush_m``, ``predicted_max_crush_m``, ``band_m``,
    ``outside_band`` and the ``rms_miss_m`` (from E, Eq. 9: sqrt(E / 1000)). A crash whose band
    or measured crush is not finite (a record that ends before the car stops) is judged by its
    record alone."""
    if not result.verification:
        return []
    metrics = [pulse_metrics(d.done.native) for d in result.identification]
    speeds = [d.done.test.impact_speed_kmh for d in result.verification]
    predictions = predict(model, speeds, result.measured(), measured_metrics=metrics).predictions
    errors = verification_errors(result, model)
    mispredicted = []
    for data, speed, prediction, error in zip(
        result.verification, speeds, predictions, errors, strict=True
    ):
        crush = pulse_metrics(data.done.native).max_crush_m
        low, high = prediction.low("max_crush_m"), prediction.high("max_crush_m")
        outside_band = bool(np.all(np.isfinite([crush, low, high])) and not low <= crush <= high)
        rms_miss_m = float(np.sqrt(error / 1000.0))
        if outside_band or rms_miss_m > VERIFICATION_REFUSAL_RMS_M:
            mispredicted.append(
                {
                    "test": data.name,
                    "impact_speed_kmh": float(speed),
                    "measured_max_crush_m": float(crush),
                    "predicted_max_crush_m": float(prediction.metrics.max_crush_m),
                    "band_m": [float(low), float(high)],
                    "outside_band": outside_band,
                    "rms_miss_m": rms_miss_m,
                }
            )
    return mispredicted


def mispredicted_text(entry: dict) -> str:
    """Why a verification crash of :func:`verification_mispredicted` is mispredicted, in words
    with its numbers."""
    low, high = entry["band_m"]
    crush = (
        f"its measured maximum crush, {1e3 * entry['measured_max_crush_m']:.1f} mm, lies "
        f"outside the final model's 95 % band, {1e3 * low:.1f}-{1e3 * high:.1f} mm (predicted "
        f"{1e3 * entry['predicted_max_crush_m']:.1f} mm)"
    )
    record = (
        f"the final model misses its record by {1e3 * entry['rms_miss_m']:.0f} mm rms, more "
        f"than {1e3 * VERIFICATION_REFUSAL_RMS_M:.0f} mm"
    )
    reasons = [crush] if entry["outside_band"] else []
    if entry["rms_miss_m"] > VERIFICATION_REFUSAL_RMS_M:
        reasons.append(record)
    return f"{entry['test']} ({entry['impact_speed_kmh']:g} km/h): " + "; ".join(reasons)


def verification_errors(result: IdentificationResult, model) -> list[float]:
    """E of every verification test for a model (with or without an effect)."""
    return [verification_error(model, data) for data in result.verification]


def candidate_library(
    names: Sequence[str] | None = None, extra: Sequence[Effect] = ()
) -> dict[str, Effect]:
    """The candidates: the library's effects, the installed ``lpm.effects`` entry points' and
    ``extra`` ones, all of them or those named.

    Raises
    ------
    LpmInputError
        For a name that is none of them (the message lists the known ones), or an entry point
        that cannot be used (:func:`lpm.model.registry.known_effects`).
    """
    known = known_effects(extra)
    if not names:
        return known
    unknown = [name for name in names if name not in known]
    if unknown:
        raise LpmInputError(
            "--effects", f"unknown effect(s) {', '.join(unknown)}; known: {', '.join(known)}"
        )
    return {name: known[name] for name in names}


def _load_user_files(paths: Sequence[str]) -> None:
    """A worker's initializer: load the user effects' files the jobs refer to."""
    for path in paths:
        load_effects(path)


@dataclass(frozen=True)
class _Refit:
    """One refit job (picklable, run in a worker process)."""

    name: str
    problem: IdentificationProblem
    base: VehicleModel
    effects: tuple[Effect, ...]
    seed: np.random.SeedSequence
    spread_per_parameter: int


def _run_refit(job: _Refit) -> EffectFitResult:
    return fit_effect(
        job.problem,
        job.base,
        job.effects,
        seed=job.seed,
        spread_per_parameter=job.spread_per_parameter,
    )


class _Progress:
    """Refits done: tqdm's bar on a terminal, plain lines on stderr otherwise (as
    :mod:`metaheur.minimize`); silent when off."""

    def __init__(self, enabled: bool, total: int, desc: str) -> None:
        self.bar = None
        self.enabled, self.total, self.desc, self.n = enabled, total, desc, 0
        if enabled and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=desc, unit="refit")
        elif enabled:
            print(f"{desc}: start, {total} refits", file=sys.stderr, flush=True)

    def done(self, what: str) -> None:
        self.n += 1
        if self.bar is not None:
            self.bar.set_postfix_str(what)
            self.bar.update(1)
        elif self.enabled:
            print(f"{self.desc}: {self.n}/{self.total}, {what}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _refit_all(
    jobs: list[_Refit], workers: int, progress: _Progress, ledger: list[EffectFitResult]
) -> dict[str, EffectFitResult]:
    """Run the jobs, in parallel over ``workers`` processes (for 1, in this one, over
    :func:`lpm.fit.usable_cores` threads: each refit builds its own solvers and compiled
    buffers, so its result is the one it gets alone; measured on the embedded series,
    19.5 s for the whole command against 21.4-22.1 s one refit after another)."""
    results = {}

    def report(job: _Refit, fit: EffectFitResult) -> None:
        results[job.name] = fit
        ledger.append(fit)
        progress.done(f"{job.name} Etot {fit.objective:.3g} (base {fit.base_objective:.3g})")

    if workers <= 1 or len(jobs) <= 1:
        threads = min(usable_cores(), len(jobs))
        # Ctrl-C stops the solves of every thread; the refits not started are cancelled.
        pool = ThreadPoolExecutor(threads, thread_name_prefix="lpm-refit")
        with ctrl_c_stops_solves(), pool:
            futures = [(job, pool.submit(_run_refit, job)) for job in jobs]
            try:
                for job, future in futures:
                    report(job, future.result())
            except BaseException:
                pool.shutdown(cancel_futures=True)
                raise
        return results
    # Spawned workers, not forked: a fork of a process that has run CasADi and the compiled
    # code deadlocked (measured: workers idle at 5 % CPU for minutes).
    files = user_effect_files(e for job in jobs for e in job.base.effects + job.effects)
    with ProcessPoolExecutor(
        max_workers=min(workers, len(jobs)),
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_load_user_files,
        initargs=(files,),
    ) as pool:
        futures = [(job, pool.submit(_run_refit, job)) for job in jobs]
        for job, future in futures:
            report(job, future.result())
    return results


def _crashes(model: VehicleModel, baseline: IdentificationResult) -> list[Pulse]:
    """The model's crashes at the identification tests."""
    return [simulate_like(model, data) for data in baseline.identification]


def _inactive(model: VehicleModel, crashes: list[Pulse]) -> list[str]:
    """Why an effect of ``model`` does not act as it describes in its identification crashes
    (:meth:`lpm.model.effects.Effect.inactive`), one reason per such effect: the candidate's and
    those it refitted afresh with it."""
    motion = [(crash.displacement_m, crash.velocity_mps) for crash in crashes]
    found = (
        (effect.name, effect.inactive(model.effect_parameters, model.dt_s, motion))
        for effect in model.effects
    )
    # Each reason names its effect: in a later step's refit it may be one added before.
    return [f"{name}: {reason}" for name, reason in found if reason]


def _judge(
    name: str,
    fit: EffectFitResult,
    gap: float,
    floor: Floor,
    verification: list[float],
    base_verification: list[float],
    crashes: list[Pulse],
) -> Candidate:
    """A candidate with every rule it fails, in words with the numbers (``crashes``: the
    refitted model's identification crashes, in which its effect must act as it describes,
    :meth:`lpm.model.effects.Effect.inactive`)."""
    reasons = _inactive(fit.model, crashes)
    above = gap - floor.total
    closed = (gap - fit.objective) / above if above > 0 else 0.0
    if closed < MIN_SHRINK:
        reasons.append(
            f"closes {round(100 * closed)} % of the gap above the floor (Etot {gap:.3g} -> "
            f"{fit.objective:.3g}, floor {floor.total:.3g}); at least {100 * MIN_SHRINK:.0f} % "
            "needed"
        )
    if base_verification and sum(verification) > VERIFICATION_TOLERANCE * sum(base_verification):
        reasons.append(
            f"predicts the verification tests with E {sum(verification):.3g}, more than "
            f"{VERIFICATION_TOLERANCE:g} times the current model's {sum(base_verification):.3g}"
        )
    if gap < FLOOR_MARGIN * floor.total and FLOOR_MARGIN * fit.objective > gap:
        reasons.append(
            f"the current model is already within {FLOOR_MARGIN:g} times the floor (Etot "
            f"{gap:.3g}, floor {floor.total:.3g}) and this candidate's Etot {fit.objective:.3g} "
            f"is more than 1/{FLOOR_MARGIN:g} of it ({gap / FLOOR_MARGIN:.3g}): not beyond the "
            "margin of a fit with the effect"
        )
    if not fit.no_worse:
        reasons.append(
            f"ends worse than the model it extends (Etot {fit.objective:.4g} against "
            f"{fit.base_objective:.4g})"
        )
    score = fit.objective / floor.total if floor.total > 0 else float("inf")
    return Candidate(name, fit, verification, score, "rejected", reasons)


def _search_on(gap: float, floor: Floor, steps: list[Step]) -> bool:
    """Whether another round is run: before any effect is added, while the gap is at least
    :data:`FLOOR_MARGIN` times the floor (within it nothing is left to explain); once the data
    have shown a missing effect, while the fit is above the floor itself (a first effect added
    in a wrong basin, or a second effect still missing, can leave less than the margin)."""
    added = any(step.added for step in steps)
    return gap >= (1.0 if added else FLOOR_MARGIN) * floor.total


def _choose(accepted: list[Candidate]) -> Candidate | None:
    """The candidate added among the accepted ones: of those within
    :data:`EQUAL_CANDIDATES_RATIO` of the lowest Etot, the best prediction of the verification
    tests (the lowest Etot without them); the others get their reason."""
    if not accepted:
        return None
    best = min(c.objective for c in accepted)
    equal = [c for c in accepted if c.objective <= EQUAL_CANDIDATES_RATIO * best]
    chosen = min(equal, key=lambda c: (sum(c.verification), c.objective))
    for c in accepted:
        if c is chosen:
            continue
        if c in equal:
            c.reasons.append(
                f"as good a fit as {chosen.effect} (Etot {c.objective:.3g} against "
                f"{chosen.objective:.3g}) but predicts the verification tests worse (E "
                f"{sum(c.verification):.3g} against {sum(chosen.verification):.3g})"
            )
        else:
            c.reasons.append(
                f"{chosen.effect} closes more (Etot {chosen.objective:.3g} against "
                f"{c.objective:.3g})"
            )
    return chosen


def _prune(
    problem: IdentificationProblem,
    model: VehicleModel,
    gap: float,
    floor: Floor,
    baseline: IdentificationResult,
    seed: int | None,
    workers: int,
    progress: bool,
    ledger: list[EffectFitResult],
) -> tuple[VehicleModel, float, list[dict]]:
    """Backward elimination of a model with two or more effects added: each effect is removed
    in turn (the others kept at their values) and the rest refitted from there; the model with
    it is judged as a candidate extending the model without it (:func:`_judge`), and the
    effect whose removal costs least among those that fail is removed, until every remaining
    one passes. An effect added in a step may owe its gain to the refit of an earlier one
    spread afresh with it (measured on two hidden engines of the family heldout3, found first in
    wrong basins: a rate-sensitive crush was added with them)."""
    removed: list[dict] = []
    round_number = 0
    while len(model.effects) >= 2:
        round_number += 1
        jobs = []
        for effect in model.effects:
            own = {p.name for p in effect.parameters}
            reduced = model.with_effects(
                tuple(e for e in model.effects if e is not effect),
                {k: v for k, v in model.effect_parameters.items() if k not in own},
            )
            name = f"(without {effect.name})"
            jobs.append(
                _Refit(
                    name,
                    problem,
                    reduced,
                    (),
                    candidate_seed(seed, PRUNE_SEED_STEP + round_number, name),
                    0,
                )
            )
        bar = _Progress(progress, len(jobs), "discover pruning")
        try:
            fits = _refit_all(jobs, workers, bar, ledger)
        finally:
            bar.close()
        crashes = _crashes(model, baseline)
        per_test, verification = problem.errors_of(model), verification_errors(baseline, model)
        failing = []
        for effect, job in zip(model.effects, jobs, strict=True):
            without = fits[job.name]
            fit = EffectFitResult(model, gap, per_test, [], 0.0, without.objective)
            judged = _judge(
                effect.name,
                fit,
                without.objective,
                floor,
                verification,
                verification_errors(baseline, without.model),
                crashes,
            )
            if judged.reasons and not _inactive(without.model, _crashes(without.model, baseline)):
                failing.append((without, effect.name, judged.reasons))
        if not failing:
            break
        without, name, reasons = min(failing, key=lambda item: item[0].objective)
        removed.append(
            {"effect": name, "gap_before": gap, "gap_after": without.objective, "reasons": reasons}
        )
        model, gap = without.model, without.objective
    return model, gap, removed


def discover(
    identification_paths: Sequence[str],
    verification_paths: Sequence[str] = (),
    *,
    seed: int | None = 0,
    effects: Sequence[str] | None = None,
    extra_effects: Sequence[Effect] = (),
    epochs: int = 268,
    spread_per_parameter: int = SPREAD_STARTS_PER_PARAMETER,
    max_steps: int | None = None,
    workers: int | None = None,
    progress: bool = False,
    read_options: ReadOptions | None = None,
    bounds: Bounds = "auto",
    starts: int = 2,
    integrator: str = DEFAULT_SCHEME,
) -> DiscoveryResult:
    """Run the workflow (see the module docstring).

    Parameters
    ----------
    identification_paths, verification_paths : sequences of str
        Tests, as for :func:`lpm.fit.identify.identify` (``read_options`` too).
    seed : int or None
        The run's seed: the identification's, and each refit's own derived from it
        (:func:`lpm.fit.effect_fit.candidate_seed`), so the answer does not depend on how the
        refits are scheduled.
    effects : sequence of str, optional
        The candidates by name (default: the library's and ``extra_effects``).
    extra_effects : sequence of Effect
        Candidates besides the library's and the entry points' (e.g. from
        :func:`lpm.model.registry.load_effects`).
    epochs : int
        Epochs of the identification's global stage.
    spread_per_parameter : int
        Spread starts per refit and parameter of the effects (the candidate's and, once the
        model holds effects, theirs, :data:`LATER_STEP_SPREAD` times as many), besides the
        neutral start.
    max_steps : int, optional
        At most this many effects added (default: as many as there are candidates).
    workers : int, optional
        Processes for the refits (default: the cores, or 1 inside a daemonic process such as a
        Dask worker, which may not start children; 1 runs them in this process).
    progress : bool
        Progress of the identification and the refits on stderr.
    bounds : {"auto", "data", "paper"}
        The identification's search box (:func:`lpm.fit.identify.identify`), which every
        refit keeps.
    starts, integrator
        As for :func:`lpm.fit.identify.identify`: the baseline is exactly its answer, and
        every refit keeps its scheme.
    """
    library = candidate_library(effects, extra_effects)
    if workers is None:
        # A daemonic process (a Dask or multiprocessing worker, as in lpm fleet) may not start
        # children: the refits then run in it (usable_cores is 1 there).
        workers = usable_cores()
    baseline = identify(
        identification_paths,
        verification_paths,
        seed=seed,
        epochs=epochs,
        read_options=read_options,
        progress=progress,
        integrator=integrator,
        bounds=bounds,
        starts=starts,
    )
    notes: list[str] = []
    problem = baseline.problem
    floor = fit_floor(baseline)
    model = baseline.model
    gap = float(np.sum(problem.errors_of(model)))
    noise = "no record before impact" if floor.noise is None else f"{floor.noise:.2g}"
    notes.append(
        f"floor of the fit: Etot {floor.total:.3g} (scheme {floor.scheme:.2g}, noise {noise}); "
        f"the baseline's Etot {gap:.3g} is {gap / floor.total:.3g} times it"
    )
    if floor.total > gap:
        notes.append(
            "the floor exceeds the baseline's Etot: its refit ended above the fit it should "
            "bound, so it is no lower reference here and a verdict none rests on it"
        )
    steps: list[Step] = []
    refits: list[EffectFitResult] = []  # every refit run, in the order they ended
    remaining = dict(library)
    limit = len(library) if max_steps is None else max_steps
    hint = residual_hint(baseline, model)
    if gap >= FLOOR_MARGIN * floor.total and remaining and limit:
        # The control, first: the paper's model refitted alike. If it beats the identification
        # it is the baseline, and the candidates extend it.
        bar = _Progress(progress, 1, "discover control")
        try:
            control = _refit_all(
                [_Refit(CONTROL, problem, model, (), candidate_seed(seed, 1, ""), 0)],
                1,
                bar,
                refits,
            )[CONTROL]
        finally:
            bar.close()
        if control.objective < gap:
            notes.append(
                f"the control refit of the paper's model improved the baseline ({gap:.4g} -> "
                f"{control.objective:.4g}); candidates extend it and must beat it"
            )
            model, gap = control.model, control.objective
            baseline = replace(baseline, model=model)
            hint = residual_hint(baseline, model)
    while _search_on(gap, floor, steps) and remaining and len(steps) < limit:
        number = len(steps) + 1
        gap_before = gap
        ranked = sorted(remaining, key=lambda name: -hint_share(hint, remaining[name]))
        spread = spread_per_parameter * (LATER_STEP_SPREAD if model.effects else 1)
        jobs = [
            _Refit(
                name, problem, model, (remaining[name],), candidate_seed(seed, number, name), spread
            )
            for name in ranked
        ]
        if model.effects:
            # The step's control: the current model's effects spread afresh, no new one, with
            # at least as many starts as the candidate with the most parameters.
            held = sum(len(effect.parameters) for effect in model.effects)
            most = max(len(effect.parameters) for effect in remaining.values())
            control_spread = -(-spread * (held + most) // held)
            control_seed = candidate_seed(seed, number, CONTROL)
            jobs.insert(0, _Refit(CONTROL, problem, model, (), control_seed, control_spread))
        bar = _Progress(progress, len(jobs), f"discover step {number}")
        try:
            fits = _refit_all(jobs, workers, bar, refits)
        finally:
            bar.close()
        control = fits.pop(CONTROL, None)
        adopted = (
            control is not None
            and control.objective < gap
            and not _inactive(control.model, _crashes(control.model, baseline))
        )
        if adopted:
            notes.append(
                f"step {number}: the current model's effects refitted alike improved it "
                f"({gap:.4g} -> {control.objective:.4g}); candidates must beat it"
            )
            model, gap = control.model, control.objective
        base_verification = verification_errors(baseline, model)
        candidates = [
            _judge(
                name,
                fit,
                gap,
                floor,
                verification_errors(baseline, fit.model),
                base_verification,
                _crashes(fit.model, baseline),
            )
            for name, fit in ((name, fits[name]) for name in ranked)
        ]
        accepted = [c for c in candidates if not c.reasons]
        chosen = _choose(accepted)
        rivals = [c for c in accepted if c is not chosen]
        if chosen is not None:
            chosen.verdict = "chosen"
            model, gap = chosen.fit.model, chosen.objective
            del remaining[chosen.effect]
        added = chosen.effect if chosen else None
        control_objective = None if control is None else control.objective
        steps.append(
            Step(added, gap_before, gap, candidates, hint, rivals, control_objective, adopted)
        )
        hint = residual_hint(baseline, model)
        if chosen is None:
            break
    model, gap, removed = _prune(
        problem, model, gap, floor, baseline, seed, workers, progress, refits
    )
    if removed:
        hint = residual_hint(baseline, model)
    for entry in removed:
        notes.append(
            f"{entry['effect']} removed at the end: the rest refitted without it leaves Etot "
            f"{entry['gap_after']:.3g} (with it {entry['gap_before']:.3g}); "
            + "; ".join(entry["reasons"])
        )
    mispredicted = verification_mispredicted(baseline, model)
    fitted = gap < FLOOR_MARGIN * floor.total
    if fitted and not mispredicted:
        verdict = "explained" if any(step.added for step in steps) else "none"
    else:
        verdict = "unexplained"
    for entry in mispredicted:
        notes.append(
            f"{mispredicted_text(entry)}: the model does not explain a crash it has not seen"
        )
    unexplained = None
    if verdict == "unexplained":
        unexplained = unexplained_block(baseline, model, gap, floor, hint, mispredicted, fitted)
        notes.append(
            f"a gap {unexplained['times_floor']:.3g} times the floor remains that no candidate "
            f"explains, largest in {unexplained['test']}, {unexplained['phase']}"
            if not fitted
            else f"unexplained: the identification tests are fitted to "
            f"{unexplained['times_floor']:.3g} times the floor, but the final model mispredicts "
            f"a verification crash, largest in {unexplained['test']}, {unexplained['phase']} "
            f"(among the identification tests largest in "
            f"{unexplained['largest_in_identification']})"
        )
    if not baseline.verification:
        notes.append(
            "no verification test: the verdict rests on the identification tests alone (a "
            "crash the fit has not seen, --verify, would also be judged against the model's "
            "band)"
        )
    return DiscoveryResult(
        baseline,
        model,
        steps,
        verdict,
        floor,
        locate(baseline, baseline.model),
        signatures(baseline),
        hint,
        unexplained,
        notes,
        removed,
        refits,
    )
