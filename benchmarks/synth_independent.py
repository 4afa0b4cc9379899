"""A second synthesiser of barrier crash tests, written apart from :mod:`lpm.synth` and
:mod:`lpm.model`: other functional forms for the same physics, its own integrator and its own
recording chain, so that a calibration of ``lpm discover`` is not made on the data it was
developed on.

The car (test mass ``m``) hits a rigid barrier at ``v0``; ``x`` is the body's crush (positive
into the barrier). Physics, each differing in form from the library's candidate of the same name
(:data:`LIBRARY_NAME` maps them):

- :class:`Structure`, always present: a smooth crush force ``F(x) = m g [onset_g (1 -
  exp(-x / onset_crush_m)) + hardening_g (x / reference_crush_m) ^ p]`` (a crush zone that
  builds up over a few centimetres, then a power-law stiffening as the engine bay stacks up),
  odd in ``x`` and elastic (it unloads along the same curve and carries tension, as the paper's
  model does: separation belongs to unloading), times ``(v0 / 50 km/h) ^ speed_exponent``, plus
  a viscous ``c (1 - exp(-|x| / damping_crush_m)) v`` that grows as the crush engages the
  structure (a pulse starts from zero). Not the paper's piecewise-linear
  ``k(|x|) x + c(|x|) v``.
- :class:`PowerLawUnloading` (library: unloading with a steep line): below the largest crush
  ``x_m`` reached, the structure unloads along ``F_m ((x - x_p) / (x_m - x_p)) ^ n`` to the
  permanent crush ``x_p = (1 - recovery) x_m``, and the barrier never pulls.
- :class:`EngineOnNonlinearMount` (library: a linear mount and contact): the engine rides on a
  cubic-hardening mount ``k1 d + k3 d^3 + c d'`` and meets the barrier after a gap through a
  Hertz contact ``kh delta^1.5 (1 + alpha delta')`` without tension.
- :class:`BilinearBelt` (library: Hunt-Crossley): belted occupants free until the slack is
  taken up, then a bilinear belt (a stiff webbing, then a load limiter's soft slope past a knee)
  with a damper, never pushing.
- :class:`JohnsonCookRate` (library: Cowper-Symonds power law): while the car crushes faster
  than a threshold speed, the static crush force times ``1 + C ln(v / v_threshold)``.
- :class:`TwoMaxwell` (library: one Maxwell element): two Maxwell branches of distinct
  relaxation times beside the structure (a generalised Maxwell solid).
- :class:`ForcePlateau` (outside the library): the structure's force never exceeds a level
  (the front rails fold progressively at a constant mean force, whatever the crush and speed).

Data faults (:class:`Faults`): a mis-zeroed accelerometer (a constant offset on every sample,
the pre-impact ones included), a zero that shifts at impact (an offset from the first sample
after impact on), a misreported impact speed in the header, and a clipped channel (the
acceleration saturating at a level below its peak).

Recording (:class:`Recording`): the crash is integrated by ``scipy.integrate.solve_ivp``
(DOP853 at rtol 1e-9, split at every change of unloading phase by terminal events), evaluated on
a fine grid with the structure's ringing (a sum of decaying modes excited at impact), passed
through a causal 4-pole Butterworth anti-aliasing filter, sampled at the lab's rate, given white
noise and quantised by an ADC of a given range and resolution; the record starts before impact.
Every random draw of a test comes from the Generator it is given.

The tests are written as EV5 exports (:func:`lpm.synth.write_ev5_export`) with ``truth.json``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp
from scipy.signal import butter, sosfilt

from lpm.io.atomic import atomic_write_json
from lpm.synth import write_ev5_export
from lpm.units import STANDARD_GRAVITY

REFERENCE_SPEED_KMH = 50.0
FINE_RATE_HZ = 200_000.0  # the grid the continuous crash is evaluated on before sampling
RTOL = 1e-9
ATOL = 1e-11
MAX_STEP_S = 5e-5

# What the library calls each physics of this synthesiser (ForcePlateau has no name there).
LIBRARY_NAME = {
    "unloading": "unloading_hysteresis",
    "engine": "second_mass",
    "belt": "restrained_occupant",
    "rate": "rate_sensitive_crush",
    "viscoelastic": "maxwell_element",
}


@dataclass(frozen=True)
class Structure:
    """The car's elastic crush zone (see the module docstring).

    Attributes
    ----------
    mass_kg : float
        Test mass [kg].
    onset_g, onset_crush_m : float
        The onset term's level [g of the test mass] and its e-folding crush [m].
    hardening_g, hardening_exponent : float
        The power-law term's level at ``reference_crush_m`` [g] and its exponent.
    reference_crush_m : float
        Crush at which ``hardening_g`` is given [m].
    damping_per_s : float
        Viscous coefficient over the test mass [1/s] (c = m times it) once engaged.
    damping_crush_m : float
        The crush over which the viscous term engages (e-folding) [m].
    speed_exponent : float
        The static force scales as ``(v0 / 50 km/h) ^ speed_exponent``.
    """

    mass_kg: float = 1500.0
    onset_g: float = 4.0
    onset_crush_m: float = 0.12
    hardening_g: float = 25.0
    hardening_exponent: float = 1.6
    reference_crush_m: float = 0.5
    damping_per_s: float = 12.0
    damping_crush_m: float = 0.05
    speed_exponent: float = 0.08

    def static_force_n(self, x_m: float, impact_speed_kmh: float) -> float:
        """The static crush force [N] at the crush ``x_m`` (odd in it) for a crash at
        ``impact_speed_kmh``."""
        u = abs(x_m)
        level = self.onset_g * (1.0 - math.exp(-u / self.onset_crush_m)) + self.hardening_g * (
            u / self.reference_crush_m
        ) ** self.hardening_exponent
        scale = (impact_speed_kmh / REFERENCE_SPEED_KMH) ** self.speed_exponent
        return math.copysign(self.mass_kg * STANDARD_GRAVITY * level * scale, x_m)

    def static_work_j(self, x_m: float, impact_speed_kmh: float) -> float:
        """The closed-form integral of the static force from 0 to ``x_m >= 0`` [J]."""
        x0 = self.onset_crush_m
        onset = self.onset_g * (x_m - x0 * (1.0 - math.exp(-x_m / x0)))
        p = self.hardening_exponent
        hardening = self.hardening_g * self.reference_crush_m * (x_m / self.reference_crush_m) ** (
            p + 1
        ) / (p + 1)
        scale = (impact_speed_kmh / REFERENCE_SPEED_KMH) ** self.speed_exponent
        return self.mass_kg * STANDARD_GRAVITY * (onset + hardening) * scale

    def damping_nspm(self, x_m: float) -> float:
        """The viscous coefficient [N s/m] at the crush ``x_m``."""
        engaged = 1.0 - math.exp(-abs(x_m) / self.damping_crush_m)
        return self.mass_kg * self.damping_per_s * engaged


@dataclass(frozen=True)
class PowerLawUnloading:
    """Power-law unloading to a permanent crush, no tension.

    Attributes
    ----------
    recovery_fraction : float
        Share of the largest crush recovered elastically (0 < r < 1): the permanent crush is
        ``(1 - r) x_m``.
    exponent : float
        The unloading curve's exponent n (> 1: it falls steeply off the peak).
    """

    recovery_fraction: float = 0.15
    exponent: float = 2.5


@dataclass(frozen=True)
class EngineOnNonlinearMount:
    """An engine on a cubic-hardening mount, stopped by the barrier after a gap (Hertz).

    Attributes
    ----------
    mass_fraction : float
        Engine mass over the test mass.
    mount_stiffness_npm, mount_hardening_per_m2, mount_damping_nspm : float
        The mount's force ``k1 d (1 + h d^2) + c d'`` for the engine's travel ``d`` relative
        to the body.
    gap_m : float
        Engine travel before it meets the barrier [m].
    contact_n_per_m15, contact_damping_spm : float
        The Hertz contact ``kh delta^1.5 (1 + alpha delta')`` [N/m^1.5, s/m], no tension.
    """

    mass_fraction: float = 0.18
    mount_stiffness_npm: float = 2.5e5
    mount_hardening_per_m2: float = 200.0
    mount_damping_nspm: float = 2.0e3
    gap_m: float = 0.15
    contact_n_per_m15: float = 2.0e7
    contact_damping_spm: float = 0.3


@dataclass(frozen=True)
class BilinearBelt:
    """Belted occupants: free until the slack is taken up, then a bilinear belt.

    Attributes
    ----------
    mass_fraction : float
        The occupants' mass over the test mass.
    slack_m : float
        Their travel relative to the car before the belt holds [m].
    stiffness_npm : float
        The belt's stiffness up to the knee [N/m].
    knee_stretch_m : float
        Stretch past which the load limiter yields [m].
    after_knee_ratio : float
        The slope past the knee over the stiffness (< 1: a load limiter).
    damping_nspm : float
        The belt's damper [N s/m] (the belt never pushes).
    """

    mass_fraction: float = 0.08
    slack_m: float = 0.04
    stiffness_npm: float = 1.5e5
    knee_stretch_m: float = 0.04
    after_knee_ratio: float = 0.15
    damping_nspm: float = 1.0e3


@dataclass(frozen=True)
class JohnsonCookRate:
    """Strain-rate hardening of Johnson-Cook's logarithmic form.

    Attributes
    ----------
    coefficient : float
        C of ``1 + C ln(v / v_threshold)`` (> 0).
    threshold_speed_mps : float
        Crush speed below which the static force holds [m/s].
    """

    coefficient: float = 0.1
    threshold_speed_mps: float = 1.0


@dataclass(frozen=True)
class TwoMaxwell:
    """Two Maxwell branches (spring and damper in series) beside the structure.

    Attributes
    ----------
    stiffness_npm : tuple of float
        The branches' springs [N/m].
    relaxation_s : tuple of float
        Their relaxation times [s].
    """

    stiffness_npm: tuple[float, float] = (3e5, 2e5)
    relaxation_s: tuple[float, float] = (0.008, 0.06)


@dataclass(frozen=True)
class ForcePlateau:
    """The structure's force never exceeds ``level_n`` [N] (outside the library)."""

    level_n: float = 3.0e5


@dataclass(frozen=True)
class Faults:
    """What is wrong with a recording.

    Attributes
    ----------
    offset_g : float
        Added to every sample of the acceleration, the pre-impact ones included [g].
    zero_shift_g : float
        Added to every sample from impact on [g] (a zero that shifts with the shock).
    reported_speed_kmh : float or None
        The impact speed the header gives when it is not the true one.
    clip_g : float or None
        The channel saturates at +/- this [g].
    """

    offset_g: float = 0.0
    zero_shift_g: float = 0.0
    reported_speed_kmh: float | None = None
    clip_g: float | None = None


@dataclass(frozen=True)
class Recording:
    """The data acquisition.

    Attributes
    ----------
    sample_rate_hz : float
        The lab's sampling rate [Hz].
    pre_impact_s, record_s : float
        Record before and after impact [s].
    noise_g : float
        White noise at the sampling rate [g].
    antialias_hz : float
        Cut-off of the 4-pole Butterworth anti-aliasing filter [Hz].
    ringing : tuple of (amplitude [g], frequency [Hz], decay [s])
        The structure's modes excited at impact.
    adc_range_g : float
        The ADC's full scale +/- [g].
    adc_bits : int
        Its resolution.
    """

    sample_rate_hz: float = 10_000.0
    pre_impact_s: float = 0.02
    record_s: float = 0.25
    noise_g: float = 0.15
    antialias_hz: float = 2_000.0
    ringing: tuple[tuple[float, float, float], ...] = ((2.0, 650.0, 0.02), (1.0, 1400.0, 0.01))
    adc_range_g: float = 250.0
    adc_bits: int = 16


@dataclass(frozen=True)
class IndependentSpec:
    """One crash: the structure, its hidden physics, its recording and faults."""

    structure: Structure
    impact_speed_kmh: float
    unloading: PowerLawUnloading | None = None
    engine: EngineOnNonlinearMount | None = None
    belt: BilinearBelt | None = None
    rate: JohnsonCookRate | None = None
    viscoelastic: TwoMaxwell | None = None
    plateau: ForcePlateau | None = None
    recording: Recording = field(default_factory=Recording)
    faults: Faults = field(default_factory=Faults)

    @property
    def hidden(self) -> list[str]:
        """The names of the hidden physics present (this module's names)."""
        names = ("unloading", "engine", "belt", "rate", "viscoelastic", "plateau")
        return [name for name in names if getattr(self, name) is not None]


# State vector: body x, v; engine x, v; occupants x, v; the two Maxwell branches' forces.
X, V, XE, VE, XO, VO, F1, F2 = range(8)


class _Crash:
    """The equations of motion of one spec; ``peak`` is the unloading phase's (x_m, F_m) or
    None while loading."""

    def __init__(self, spec: IndependentSpec) -> None:
        self.spec = spec
        s = spec.structure
        self.m_engine = s.mass_kg * spec.engine.mass_fraction if spec.engine else 0.0
        self.m_occupant = s.mass_kg * spec.belt.mass_fraction if spec.belt else 0.0
        self.m_body = s.mass_kg - self.m_engine - self.m_occupant
        if self.m_body <= 0:
            raise ValueError("the engine and the occupants outweigh the car")
        self.peak: tuple[float, float] | None = None

    def structure_force_n(self, x: float, v: float) -> float:
        spec, s = self.spec, self.spec.structure
        c = s.damping_nspm(x)
        if self.peak is None:
            force = s.static_force_n(x, spec.impact_speed_kmh)
            if spec.rate is not None and v > spec.rate.threshold_speed_mps:
                force *= 1.0 + spec.rate.coefficient * math.log(v / spec.rate.threshold_speed_mps)
            force += c * v
            if spec.unloading is not None:
                force = max(force, 0.0)
        else:
            x_m, f_m = self.peak
            x_p = (1.0 - spec.unloading.recovery_fraction) * x_m
            share = (x - x_p) / (x_m - x_p)
            elastic = f_m * share**spec.unloading.exponent if share > 0 else 0.0
            force = max(elastic + c * v, 0.0) if share > 0 else 0.0
        if spec.plateau is not None:
            force = min(force, spec.plateau.level_n)
        return force

    def forces(self, y: np.ndarray) -> dict[str, float]:
        """Every force at the state ``y`` [N]."""
        spec = self.spec
        out = {"structure": self.structure_force_n(y[X], y[V]), "mount": 0.0, "contact": 0.0}
        out["belt"] = 0.0
        if spec.engine is not None:
            e = spec.engine
            d, dv = y[XE] - y[X], y[VE] - y[V]
            out["mount"] = e.mount_stiffness_npm * d * (1 + e.mount_hardening_per_m2 * d * d)
            out["mount"] += e.mount_damping_nspm * dv
            delta = y[XE] - e.gap_m
            if delta > 0:
                hertz = e.contact_n_per_m15 * delta**1.5 * (1 + e.contact_damping_spm * y[VE])
                out["contact"] = max(hertz, 0.0)
        if spec.belt is not None:
            b = spec.belt
            stretch = y[XO] - y[X] - b.slack_m
            if stretch > 0:
                knee = min(stretch, b.knee_stretch_m)
                elastic = b.stiffness_npm * (
                    knee + b.after_knee_ratio * (stretch - knee)
                )
                out["belt"] = max(elastic + b.damping_nspm * (y[VO] - y[V]), 0.0)
        out["maxwell"] = y[F1] + y[F2]
        out["barrier"] = out["structure"] + out["maxwell"] + out["contact"]
        return out

    def rates(self, _t: float, y: np.ndarray) -> np.ndarray:
        spec, f = self.spec, self.forces(y)
        dy = np.zeros(8)
        dy[X] = y[V]
        dy[V] = (-f["structure"] - f["maxwell"] + f["mount"] + f["belt"]) / self.m_body
        if spec.engine is not None:
            dy[XE] = y[VE]
            dy[VE] = (-f["mount"] - f["contact"]) / self.m_engine
        if spec.belt is not None:
            dy[XO] = y[VO]
            dy[VO] = -f["belt"] / self.m_occupant
        if spec.viscoelastic is not None:
            k, tau = spec.viscoelastic.stiffness_npm, spec.viscoelastic.relaxation_s
            dy[F1] = k[0] * y[V] - y[F1] / tau[0]
            dy[F2] = k[1] * y[V] - y[F2] / tau[1]
        return dy


def fine_rate_hz(sample_rate_hz: float) -> float:
    """The fine grid's rate for a sampling rate: the smallest multiple of it that is at least
    :data:`FINE_RATE_HZ` (FINE_RATE_HZ itself for a rate that divides it)."""
    return sample_rate_hz * math.ceil(FINE_RATE_HZ / sample_rate_hz - 1e-9)


def simulate_independent(
    spec: IndependentSpec, duration_s: float | None = None, grid_hz: float = FINE_RATE_HZ
) -> dict:
    """Integrate the crash from impact, on a fine grid of ``grid_hz`` (default
    :data:`FINE_RATE_HZ`).

    Returns
    -------
    dict
        ``time_s``; the body's ``displacement_m``, ``velocity_mps``, ``acceleration_mps2``;
        ``engine_x_m``, ``engine_v_mps``, ``occupant_x_m``, ``occupant_v_mps``; the forces
        ``structure_n``, ``maxwell_n``, ``mount_n``, ``contact_n``, ``belt_n`` and
        ``barrier_force_n`` (structure, Maxwell branches and engine contact: what the wall
        feels); the two branches' forces ``maxwell_branches_n`` (n x 2).
    """
    crash = _Crash(spec)
    duration = spec.recording.record_s if duration_s is None else duration_s
    v0 = spec.impact_speed_kmh / 3.6
    grid = np.arange(int(round(duration * grid_hz)) + 1) / grid_hz
    y0 = np.array([0.0, v0, 0.0, v0, 0.0, v0, 0.0, 0.0])
    states = np.empty((grid.size, 8))
    peaks: list[tuple[float, float] | None] = [None] * grid.size
    t0, done = 0.0, 0
    while done < grid.size:
        loading = crash.peak is None

        def turn(_t, y, loading=loading, peak=crash.peak):
            return y[V] if loading else y[X] - peak[0]

        turn.terminal = True
        turn.direction = -1 if loading else 1
        events = [turn] if spec.unloading is not None else None
        solution = solve_ivp(
            crash.rates,
            (t0, duration),
            y0,
            method="DOP853",
            rtol=RTOL,
            atol=ATOL,
            max_step=MAX_STEP_S,
            dense_output=True,
            events=events,
        )
        if solution.status < 0:
            raise RuntimeError(f"the integration failed: {solution.message}")
        end = solution.t[-1]
        take = grid[done:][grid[done:] <= end + 1e-12] if solution.status == 1 else grid[done:]
        states[done : done + take.size] = solution.sol(take).T
        peaks[done : done + take.size] = [crash.peak] * take.size
        done += take.size
        if solution.status != 1:
            break
        t0, y0 = end, solution.y[:, -1].copy()
        if loading:
            x_m = float(y0[X])
            crash.peak = (x_m, spec.structure.static_force_n(x_m, spec.impact_speed_kmh))
        else:
            crash.peak = None
    keys = ("structure", "maxwell", "mount", "contact", "belt", "barrier")
    forces = {key: np.empty(grid.size) for key in keys}
    acceleration = np.empty(grid.size)
    for i, (y, peak) in enumerate(zip(states, peaks, strict=True)):
        crash.peak = peak
        f = crash.forces(y)
        for key in keys:
            forces[key][i] = f[key]
        acceleration[i] = crash.rates(0.0, y)[V]
    return {
        "time_s": grid,
        "displacement_m": states[:, X],
        "velocity_mps": states[:, V],
        "acceleration_mps2": acceleration,
        "engine_x_m": states[:, XE],
        "engine_v_mps": states[:, VE],
        "occupant_x_m": states[:, XO],
        "occupant_v_mps": states[:, VO],
        "maxwell_branches_n": states[:, F1:F2 + 1],
        "masses_kg": (crash.m_body, crash.m_engine, crash.m_occupant),
        **{f"{key}_n": forces[key] for key in keys[:-1]},
        "barrier_force_n": forces["barrier"],
    }


def record_independent(spec: IndependentSpec, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Record the crash as the lab would: ringing, anti-aliasing, sampling, noise, faults,
    quantisation.

    Returns sample times [s] (0 at impact), the acceleration [g] and the barrier force [N].
    """
    rec, faults = spec.recording, spec.faults
    fine_hz = fine_rate_hz(rec.sample_rate_hz)
    truth = simulate_independent(spec, grid_hz=fine_hz)
    n_pre_fine = int(round(rec.pre_impact_s * fine_hz))
    fine_t = np.concatenate([(np.arange(-n_pre_fine, 0)) / fine_hz, truth["time_s"]])
    acc_g = np.concatenate([np.zeros(n_pre_fine), truth["acceleration_mps2"] / STANDARD_GRAVITY])
    force = np.concatenate([np.zeros(n_pre_fine), truth["barrier_force_n"]])
    after = fine_t >= 0
    for amplitude_g, frequency_hz, decay_s in rec.ringing:
        phase = rng.uniform(0.0, 2 * math.pi)
        t = fine_t[after]
        mode = np.exp(-t / decay_s) * np.sin(2 * math.pi * frequency_hz * t + phase)
        acc_g[after] += amplitude_g * mode
    sos = butter(4, rec.antialias_hz, fs=fine_hz, output="sos")
    acc_g = sosfilt(sos, acc_g)
    force = sosfilt(sos, force)
    step = fine_hz / rec.sample_rate_hz
    first = n_pre_fine % int(round(step))  # a sample falls on t = 0
    picked = slice(first, None, int(round(step)))
    time_s, acc_g, force = fine_t[picked], acc_g[picked], force[picked]
    acc_g = acc_g + rng.normal(0.0, rec.noise_g, acc_g.size) + faults.offset_g
    acc_g[time_s >= 0] += faults.zero_shift_g
    force = force + rng.normal(0.0, 2e3, force.size)
    if faults.clip_g is not None:
        acc_g = np.clip(acc_g, -faults.clip_g, faults.clip_g)
    lsb = 2 * rec.adc_range_g / 2**rec.adc_bits
    acc_g = np.clip(np.round(acc_g / lsb) * lsb, -rec.adc_range_g, rec.adc_range_g)
    time_s = np.round(time_s * rec.sample_rate_hz) / rec.sample_rate_hz
    return {"time_s": time_s, "acceleration_g": acc_g, "barrier_force_n": force}


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def write_independent_test(spec: IndependentSpec, folder: Path, rng: np.random.Generator) -> Path:
    """Simulate, record and write one crash as an EV5 export with ``truth.json`` (last).

    Returns the export folder.
    """
    folder = Path(folder)
    data = record_independent(spec, rng)
    reported = spec.faults.reported_speed_kmh
    speed = spec.impact_speed_kmh if reported is None else reported
    write_ev5_export(
        folder,
        data["time_s"],
        data["acceleration_g"],
        data["barrier_force_n"],
        impact_speed_kmh=round(speed, 3),
        mass_kg=round(spec.structure.mass_kg, 1),
        title=f"INDEPENDENT VIRTUAL TEST {folder.name} AT {speed:.3f} KM/H",
        source="benchmarks.synth_independent",
    )
    truth = {
        "synthesiser": "benchmarks.synth_independent",
        "impact_speed_kmh": spec.impact_speed_kmh,
        "hidden": spec.hidden,
        **{
            name: _jsonable(asdict(getattr(spec, name))) if getattr(spec, name) else None
            for name in ("structure", "unloading", "engine", "belt", "rate", "viscoelastic")
        },
        "plateau": asdict(spec.plateau) if spec.plateau else None,
        "recording": _jsonable(asdict(spec.recording)),
        "faults": asdict(spec.faults),
    }
    atomic_write_json(folder / "truth.json", truth)
    return folder


def at_speed(spec: IndependentSpec, impact_speed_kmh: float, **changes) -> IndependentSpec:
    """The same car and physics in another crash (changes: e.g. ``faults``)."""
    return replace(spec, impact_speed_kmh=impact_speed_kmh, **changes)
