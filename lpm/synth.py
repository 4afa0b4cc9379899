"""Virtual crash tests: EV5 exports simulated from a known truth.

A crash is integrated with classical Runge-Kutta at a fine internal step (1/40 of a
millisecond by default), sampled at 8 kHz, given white sensor noise and a decaying
high-frequency structural ringing, with 20 ms of quiet record before impact, and written as an
NHTSA EV5 ASCII X-Y export (vehicle CG X accelerometer and the barrier's total Fx). Hidden
effects the single-mass model lacks can be switched on:

- :class:`Unloading`: after the maximum crush the structure unloads along a steeper line to a
  permanent crush and carries no tension: the car separates from the barrier and flies free.
- :class:`SecondMass`: an engine on a mount (spring and damper) inside the car, stopped by the
  barrier once the front end has crushed by a gap; the accelerometer is on the body.
- :class:`RateSensitivity`: the crush force grows with the crush velocity (Cowper-Symonds).
- :class:`Maxwell`: a spring and damper in series beside the structure (viscoelastic).
- :class:`Occupant`: belted occupants, free until the belt's slack is taken up, then held by
  the belt (spring and damper, no compression), whose load pulls the car forward.

A recording can also be wrong in ways no model effect describes: a misreported impact speed in
the header (``reported_speed_kmh``) or a mis-zeroed accelerometer (``offset_g``).

The truth (model, effects, noise, seed) is written beside the export as ``truth.json``.

This integrator is written independently of :mod:`lpm.model.equations` (plain Python with
``numpy.interp`` for the curves), so virtual tests also check the model code.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from lpm.io.atomic import atomic_write_json, atomic_write_text
from lpm.model.vehicle import VehicleModel, paper_model
from lpm.units import STANDARD_GRAVITY


@dataclass(frozen=True)
class Unloading:
    """Unloading along a steep line to a permanent crush, no tension.

    Attributes
    ----------
    stiffness_factor : float
        Unloading stiffness over the secant stiffness at the maximum crush (> 1); the permanent
        crush is then (1 - 1 / factor) of the maximum crush.
    """

    stiffness_factor: float = 6.0

    def __post_init__(self) -> None:
        if not self.stiffness_factor > 1:
            raise ValueError("stiffness_factor must exceed 1")


@dataclass(frozen=True)
class SecondMass:
    """An engine mass on a mount inside the car, stopped by the barrier after a gap.

    Attributes
    ----------
    mass_fraction : float
        Engine mass over the test mass (0 < f < 1).
    mount_stiffness_npm : float
        Mount spring [N/m].
    mount_damping_nspm : float
        Mount damper [N s/m].
    gap_m : float
        Engine travel before it meets the barrier [m].
    contact_stiffness_npm : float
        Stiffness of the engine-barrier contact [N/m] (no tension).
    """

    mass_fraction: float = 0.15
    mount_stiffness_npm: float = 2.0e5
    mount_damping_nspm: float = 2.0e3
    gap_m: float = 0.15
    contact_stiffness_npm: float = 3.0e6

    def __post_init__(self) -> None:
        if not 0 < self.mass_fraction < 1:
            raise ValueError("mass_fraction must be in (0, 1)")
        if min(self.mount_stiffness_npm, self.contact_stiffness_npm, self.gap_m) <= 0:
            raise ValueError("stiffnesses and gap must be positive")
        if self.mount_damping_nspm < 0:
            raise ValueError("mount_damping_nspm must be non-negative")


@dataclass(frozen=True)
class RateSensitivity:
    """A crush force that grows with the crush velocity, as steel's flow stress with the strain
    rate (Cowper and Symonds 1957): while crushing, the spring force is multiplied by
    ``1 + gain (v / 10 m/s) ^ (1 / q)``.

    Attributes
    ----------
    gain : float
        Extra share of the spring force at 10 m/s (> 0).
    exponent_q : float
        The Cowper-Symonds exponent q (>= 1; 5 for mild steel).
    """

    gain: float = 0.4
    exponent_q: float = 5.0

    def __post_init__(self) -> None:
        if not self.gain > 0 or not self.exponent_q >= 1:
            raise ValueError("gain must be positive and exponent_q at least 1")


@dataclass(frozen=True)
class Maxwell:
    """A Maxwell element (spring and damper in series) between the car and the barrier: its
    force f follows f' = k v - f / tau and pushes the car back.

    Attributes
    ----------
    stiffness_npm : float
        Its spring [N/m] (> 0).
    relaxation_s : float
        Its relaxation time damper / spring [s] (> 0).
    """

    stiffness_npm: float = 4e5
    relaxation_s: float = 0.03

    def __post_init__(self) -> None:
        if not self.stiffness_npm > 0 or not self.relaxation_s > 0:
            raise ValueError("stiffness_npm and relaxation_s must be positive")


@dataclass(frozen=True)
class Occupant:
    """Belted occupants: a mass that flies free relative to the car until the belt's slack is
    taken up, then is held by the belt (a spring and damper, no compression), whose load pulls
    the car forward.

    Attributes
    ----------
    mass_fraction : float
        The occupants' mass over the test mass (0 < f < 1); the body is the rest.
    stiffness_npm : float
        The restraint's spring [N/m] (> 0).
    damping_nspm : float
        The restraint's damper [N s/m] (>= 0).
    slack_m : float
        The occupants' travel relative to the car before the belt holds them [m] (>= 0).
    """

    mass_fraction: float = 0.08
    stiffness_npm: float = 2.0e5
    damping_nspm: float = 2.0e3
    slack_m: float = 0.05

    def __post_init__(self) -> None:
        if not 0 < self.mass_fraction < 1:
            raise ValueError("mass_fraction must be in (0, 1)")
        if not self.stiffness_npm > 0 or self.damping_nspm < 0 or self.slack_m < 0:
            raise ValueError("stiffness_npm must be positive, damping and slack non-negative")


@dataclass(frozen=True)
class SensorNoise:
    """Measurement imperfections.

    Attributes
    ----------
    noise_g : float
        Standard deviation of white noise [g] at the sampling rate.
    ringing_g : float
        Amplitude of the structural ringing [g], excited at impact.
    ringing_hz : float
        Ringing frequency [Hz] (well above CFC180's pass band).
    ringing_decay_s : float
        Decay time constant of the ringing [s].
    """

    noise_g: float = 0.12  # pre-impact standard deviation of v10146's crossmember channels
    ringing_g: float = 3.0
    ringing_hz: float = 900.0
    ringing_decay_s: float = 0.03


@dataclass(frozen=True)
class VirtualTestSpec:
    """What to simulate and how to record it.

    ``offset_g`` is a mis-zeroed accelerometer: a constant [g] added to every sample of the
    recorded acceleration, the pre-impact ones included. ``reported_speed_kmh`` is the impact
    speed written into the export's header when it differs from the true one (a misreported
    speed).
    """

    model: VehicleModel
    impact_speed_kmh: float
    unloading: Unloading | None = None
    second_mass: SecondMass | None = None
    rate_sensitivity: RateSensitivity | None = None
    maxwell: Maxwell | None = None
    occupant: Occupant | None = None
    noise: SensorNoise = field(default_factory=SensorNoise)
    sample_rate_hz: float = 8000.0
    substeps: int = 5
    pre_impact_s: float = 0.02
    record_s: float = 0.3
    offset_g: float = 0.0
    reported_speed_kmh: float | None = None


def _curves(model: VehicleModel, impact_speed_kmh: float):
    """Spring and damper curves at the impact speed as (nodes, heights) for numpy.interp."""
    theta = model.theta
    speeds = model.scaling_speeds_kmh
    s_damper = np.interp(impact_speed_kmh, speeds, theta[12:15])
    s_spring = np.interp(impact_speed_kmh, speeds, theta[15:18])
    cest = float(model.cest(impact_speed_kmh))
    spring = ([0.0, theta[8] * cest, theta[9] * cest, cest], list(s_spring * theta[0:4]))
    damper = ([0.0, theta[10] * cest, theta[11] * cest, cest], list(s_damper * theta[4:8]))
    return spring, damper


def simulate_truth(spec: VirtualTestSpec) -> dict[str, np.ndarray]:
    """Integrate the true crash on the fine grid.

    Returns
    -------
    dict
        ``time_s``, body ``displacement_m``, ``velocity_mps``, ``acceleration_mps2`` and the
        ``barrier_force_n`` on the fine grid from impact to the end of the record.
    """
    spring, damper = _curves(spec.model, spec.impact_speed_kmh)
    mass = spec.model.mass_kg
    engine, occupant = spec.second_mass, spec.occupant
    m_engine = mass * engine.mass_fraction if engine else 0.0
    m_occupant = mass * occupant.mass_fraction if occupant else 0.0
    m_body = mass - m_engine - m_occupant
    if m_body <= 0:
        raise ValueError("the engine and the occupants outweigh the car")
    dt = 1.0 / (spec.sample_rate_hz * spec.substeps)
    n = int(round(spec.record_s / dt)) + 1
    v0 = spec.impact_speed_kmh / 3.6
    peak = {"x": 0.0, "force": 0.0}  # loading history for the unloading effect

    rate = spec.rate_sensitivity
    maxwell = spec.maxwell

    def structure_force(x: float, v: float) -> float:
        crush = abs(x)
        k = float(np.interp(crush, *spring))
        c = float(np.interp(crush, *damper))
        if spec.unloading is None or x >= peak["x"]:
            if rate is not None and v > 0:
                k *= 1 + rate.gain * (v / 10.0) ** (1 / rate.exponent_q)
            return c * v + k * x
        # Below the maximum crush: the steep unloading (and reloading) line, no tension.
        secant = peak["force"] / peak["x"] if peak["x"] > 0 else k
        stiffness = spec.unloading.stiffness_factor * secant
        permanent = peak["x"] - peak["force"] / stiffness
        if x <= permanent:
            return 0.0
        return max(0.0, stiffness * (x - permanent) + c * v)

    def belt_force(x1: float, v1: float, x3: float, v3: float) -> float:
        """The belt's pull on the car [N]: none while the occupants' slack lasts."""
        stretch = x3 - x1 - occupant.slack_m
        if stretch <= 0:
            return 0.0
        return max(0.0, occupant.stiffness_npm * stretch + occupant.damping_nspm * (v3 - v1))

    def rates(state):
        x1, v1, x2, v2, f_maxwell, x3, v3 = state
        f_structure = structure_force(x1, v1) + f_maxwell
        df_maxwell = (
            maxwell.stiffness_npm * v1 - f_maxwell / maxwell.relaxation_s if maxwell else 0.0
        )
        f_belt = belt_force(x1, v1, x3, v3) if occupant else 0.0
        a3 = -f_belt / m_occupant if occupant else 0.0
        if engine is None:
            a1 = (-f_structure + f_belt) / m_body
            return (v1, a1, 0.0, 0.0, df_maxwell, v3, a3), f_structure
        f_mount = engine.mount_stiffness_npm * (x2 - x1) + engine.mount_damping_nspm * (v2 - v1)
        f_contact = (
            max(0.0, engine.contact_stiffness_npm * (x2 - engine.gap_m))
            if x2 > engine.gap_m
            else 0.0
        )
        a1 = (-f_structure + f_mount + f_belt) / m_body
        a2 = (-f_mount - f_contact) / m_engine
        return (v1, a1, v2, a2, df_maxwell, v3, a3), f_structure + f_contact

    state = (0.0, v0, 0.0, v0, 0.0, 0.0, v0)
    out = np.empty((n, 4))
    for i in range(n):
        k1, force = rates(state)
        out[i] = (state[0], state[1], k1[1], force)
        if spec.unloading is not None and state[0] >= peak["x"]:
            k = float(np.interp(abs(state[0]), *spring))
            peak["x"], peak["force"] = state[0], k * state[0]
        s2 = tuple(s + 0.5 * dt * r for s, r in zip(state, k1, strict=True))
        k2, _ = rates(s2)
        s3 = tuple(s + 0.5 * dt * r for s, r in zip(state, k2, strict=True))
        k3, _ = rates(s3)
        s4 = tuple(s + dt * r for s, r in zip(state, k3, strict=True))
        k4, _ = rates(s4)
        state = tuple(
            s + dt / 6 * (r1 + 2 * r2 + 2 * r3 + r4)
            for s, r1, r2, r3, r4 in zip(state, k1, k2, k3, k4, strict=True)
        )
    return {
        "time_s": np.arange(n) * dt,
        "displacement_m": out[:, 0],
        "velocity_mps": out[:, 1],
        "acceleration_mps2": out[:, 2],
        "barrier_force_n": out[:, 3],
    }


def record(spec: VirtualTestSpec, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Sample the truth like a data acquisition system: pre-impact quiet, noise, ringing (and a
    zero offset when the spec has one).

    Returns sample numbers, times [s], acceleration [g] and barrier force [N].
    """
    truth = simulate_truth(spec)
    sampled = slice(None, None, spec.substeps)
    acc_g = truth["acceleration_mps2"][sampled] / STANDARD_GRAVITY
    force = truth["barrier_force_n"][sampled]
    n_pre = int(round(spec.pre_impact_s * spec.sample_rate_hz))
    first = -n_pre
    samples = np.arange(first, acc_g.size)
    time_s = samples / spec.sample_rate_hz
    acc = np.concatenate([np.zeros(n_pre), acc_g])
    forces = np.concatenate([np.zeros(n_pre), force])
    noise = spec.noise
    ringing = np.zeros_like(acc)
    after = time_s >= 0
    phase = rng.uniform(0, 2 * math.pi)
    ringing[after] = (
        noise.ringing_g
        * np.exp(-time_s[after] / noise.ringing_decay_s)
        * np.sin(2 * math.pi * noise.ringing_hz * time_s[after] + phase)
    )
    acc = acc + ringing + rng.normal(0.0, noise.noise_g, acc.size) + spec.offset_g
    forces = forces + rng.normal(0.0, 2e3, forces.size)
    return {"samples": samples, "time_s": time_s, "acceleration_g": acc, "barrier_force_n": forces}


def _instrumentation_line(
    vehicle, curve, sensor, attachment, axis, units, first, last, delt_us, comment
):
    fields = [
        vehicle,
        curve,
        sensor,
        "NA",
        attachment,
        axis,
        "SEC",
        units,
        "NONE",
        "LPM SYNTH",
        "01/JAN/2026",
        1000,
        0,
        0.0,
        first,
        last,
        delt_us,
        "AM",
        "P",
        comment,
    ]
    return "|".join(str(f) for f in fields)


def write_ev5_export(
    folder: Path,
    time_s: np.ndarray,
    acceleration_g: np.ndarray,
    barrier_force_n: np.ndarray,
    *,
    impact_speed_kmh: float,
    mass_kg: float,
    title: str,
    source: str = "lpm.synth virtual test",
) -> Path:
    """Write a recorded crash as an NHTSA EV5 ASCII X-Y export into ``folder`` (its name is
    the test number): the vehicle CG X acceleration [g] as curve 1 and the barrier's total Fx
    [N] as curve 2, sampled at ``time_s`` [s] (evenly spaced, 0 at impact), with the impact
    speed [km/h] and test mass [kg] in the header. Files are written atomically.

    Returns the export folder.
    """
    folder = Path(folder)
    stem = folder.name
    step_s = (time_s[-1] - time_s[0]) / (time_s.size - 1)
    first = int(round(time_s[0] / step_s))
    last = first + time_s.size - 1
    delt_us = 1e6 * step_s
    test_fields = [
        "V5",
        title,
        "LPM VIRTUAL TEST",
        "01/JAN/2026",
        "LPM",
        "NONE",
        stem,
        "NCA",
        "VTB",
        "CON",
        "DRY",
        20,
        "OTH",
        "OTH",
        f"{impact_speed_kmh:g}",
        0,
        0,
        0,
        2,
        "SYNTHETIC",
    ]
    vehicle_fields = [1, 0, 0, 1986, "", "4S", "", "", 0, "", f"{mass_kg:g}"]
    lines = [
        f"# Source: {source} - Test Number: {stem}",
        "----- EV5 -----",
        "----- TEST -----",
        "|".join(str(f) for f in test_fields),
        "----- VEHICLE -----",
        "|".join(str(f) for f in vehicle_fields),
        "----- BARRIER -----",
        "R|LCB|0|0|VIRTUAL RIGID LOAD CELL BARRIER",
        "----- INSTRUMENTATION -----",
        _instrumentation_line(
            1, 1, "AC", "VECG", "XG", "G'S", first, last, f"{delt_us:g}", "VEHICLE CG X"
        ),
        _instrumentation_line(
            0, 2, "LC", "LCSUM", "XG", "NWT", first, last, f"{delt_us:g}", "BARRIER TOTAL Fx"
        ),
        "----- END -----",
    ]
    channels = {1: acceleration_g, 2: barrier_force_n}
    for curve, values in channels.items():
        text = "".join(f"{t:.6f}\t{y:.6f}\n" for t, y in zip(time_s, values, strict=True))
        atomic_write_text(folder / f"{stem}.{curve:03d}", text)
    atomic_write_text(folder / f"{stem}.EV5", "\r\n".join(lines) + "\r\n")
    return folder


def write_virtual_test(
    spec: VirtualTestSpec, folder: Path, *, seed: int, title: str | None = None
) -> Path:
    """Simulate, record and write one virtual test as an EV5 export with ``truth.json``.

    Returns the export folder. Files are written atomically, the truth last.
    """
    folder = Path(folder)
    rng = np.random.default_rng(seed)
    data = record(spec, rng)
    speed = spec.impact_speed_kmh if spec.reported_speed_kmh is None else spec.reported_speed_kmh
    write_ev5_export(
        folder,
        data["time_s"],
        data["acceleration_g"],
        data["barrier_force_n"],
        impact_speed_kmh=speed,
        mass_kg=spec.model.mass_kg,
        title=title or f"LPM VIRTUAL TEST {folder.name} AT {speed:g} KM/H",
    )
    truth = {
        "impact_speed_kmh": spec.impact_speed_kmh,
        **({"reported_speed_kmh": speed} if spec.reported_speed_kmh is not None else {}),
        "seed": seed,
        "model": spec.model.to_dict(),
        "unloading": asdict(spec.unloading) if spec.unloading else None,
        "second_mass": asdict(spec.second_mass) if spec.second_mass else None,
        "rate_sensitivity": asdict(spec.rate_sensitivity) if spec.rate_sensitivity else None,
        "maxwell": asdict(spec.maxwell) if spec.maxwell else None,
        "occupant": asdict(spec.occupant) if spec.occupant else None,
        "noise": asdict(spec.noise),
        "sample_rate_hz": spec.sample_rate_hz,
        "internal_step_s": 1.0 / (spec.sample_rate_hz * spec.substeps),
        "pre_impact_s": spec.pre_impact_s,
        "record_s": spec.record_s,
        **({"offset_g": spec.offset_g} if spec.offset_g else {}),
    }
    atomic_write_json(folder / "truth.json", truth)
    return folder


TAURUS_SPEEDS_KMH = {
    "taurus_15.5": 15.5,
    "taurus_32.4": 32.4,
    "taurus_48.3": 48.3,
    "taurus_29.9": 29.9,
}
TAURUS_UNLOADING = Unloading(stiffness_factor=6.0)
TAURUS_SEED = 1986


def write_series(
    root: Path, speeds_kmh: Sequence[float], seed: int, model: VehicleModel | None = None, **spec
) -> list[str]:
    """One virtual test per speed, in ``root/t<speed>``: ``model`` (default the ``paper``
    preset) crashed at that speed with the :class:`VirtualTestSpec` options ``spec``, seeded
    ``seed + int(speed)``. Returns the exports' paths in the order of the speeds."""
    car = model or paper_model()
    return [
        str(
            write_virtual_test(
                VirtualTestSpec(car, v, **spec), Path(root) / f"t{v}", seed=seed + int(v)
            )
        )
        for v in speeds_kmh
    ]


def write_taurus_series(root: Path, seed: int = TAURUS_SEED) -> list[Path]:
    """The embedded default: the ``paper`` preset with unloading and permanent crush hidden,
    at 15.5, 32.4, 48.3 km/h (identification) and 29.9 km/h (verification)."""
    folders = []
    for offset, (name, speed) in enumerate(TAURUS_SPEEDS_KMH.items()):
        spec = VirtualTestSpec(paper_model(), speed, unloading=TAURUS_UNLOADING)
        folders.append(write_virtual_test(spec, Path(root) / name, seed=seed + offset))
    return folders


def main(argv: list[str] | None = None) -> int:
    """``python -m lpm.synth OUT``: write the virtual Taurus series into OUT."""
    parser = argparse.ArgumentParser(prog="python -m lpm.synth", description=main.__doc__)
    parser.add_argument("out", help="folder to write the series into")
    parser.add_argument("--seed", type=int, default=TAURUS_SEED)
    args = parser.parse_args(argv)
    for folder in write_taurus_series(Path(args.out), args.seed):
        print(f"written {folder}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
