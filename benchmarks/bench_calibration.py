"""Calibration of ``lpm discover``'s verdicts on virtual crashes from two synthesisers.

    python benchmarks/bench_calibration.py [--cases N] [--families synth independent]
                                           [--workers W] [--out DIR] [--results FILE]

Each case is a vehicle with two or three identification crashes and one verification crash,
written as EV5 exports under ``DIR/cases/``, listed in ``DIR/manifest.csv`` and run through the
project's Dask engine exactly as ``lpm fleet DIR/manifest.csv --discover --out DIR/fleet``
runs it (:func:`lpm.fleet_run.fleet`: one task per vehicle, resumable: a re-run skips every
vehicle whose inputs, settings and lpm version are unchanged; the default ``DIR`` is named
after the checkout's commit, since the resume hash does not see lpm's code). Each vehicle's
``discovery.json`` is then read (``verdict``, ``effects``, and where the discover of issue 26
writes them ``confidence``, ``ambiguous_between``, ``next_test``; a missing field is recorded
as absent) and scored against the case's truth by :func:`score`; one row per case goes to
``FILE`` (default ``benchmarks/results/calibration.json``). ``benchmarks/calibration_tables.py``
makes the confusion matrix and the reliability table from that file.

Families (every case's draws come from one Generator seeded by :func:`case_seed`):

``synth`` (:mod:`lpm.synth`, 88 cases): the paper's values times U(0.8, 1.2) (inside Table 1,
springs sorted), mass U(1100, 2400) kg; identification at 20, 35, 56 km/h (scaling knots there)
or 20, 56 km/h (scaling linear between, flat beyond), verification at 45 or 40 km/h; 10 kHz,
noise U(0.1, 0.3) g, ringing U(1, 4) g at U(500, 1000) Hz. Kinds: clean; unloading (factor
U(3, 12)); an engine (fraction U(0.12, 0.25), mount U(1.5e5, 6e5) N/m, damping U(1000, 4000) N
s/m, gap U(0.08, 0.2) m, contact log-U(2e6, 8e6) N/m); a rate-sensitive crush (gain
U(0.3, 0.8), q U(3, 6)); a Maxwell element (log-U(3e5, 1e6) N/m, U(0.02, 0.06) s); belted
occupants (fraction U(0.05, 0.12), U(4, 9) Hz, damping ratio U(0.1, 0.4), slack U(0.02, 0.07)
m); unloading with an engine, with a Maxwell element, with occupants; a misreported speed (the
middle, or with two speeds the upper, identification header times U(1.05, 1.12)); a mis-zeroed
accelerometer (U(0.3, 1.0) g of either sign on every sample of every test).

``independent`` (:mod:`benchmarks.synth_independent`, 112 cases): the same speeds; mass
U(1000, 2400) kg, onset U(2, 5) g over U(0.08, 0.2) m, hardening U(18, 32) g at 0.5 m with
exponent U(1.3, 1.9), damping U(8, 30) /s engaged over U(0.03, 0.1) m of crush, speed exponent
U(0, 0.15); sampled at 10, 12.5 or
20 kHz with noise U(0.1, 0.3) g, anti-aliasing at a fifth of the rate, ringing modes U(1, 3) g
at U(400, 900) Hz and U(0.5, 1.5) g at U(1000, 1800) Hz, ADC +/-U(200, 500) g, 16 bits. Kinds:
clean; power-law unloading (recovery U(0.05, 0.3), exponent U(1.5, 4)); an engine on a cubic
mount (fraction U(0.12, 0.25), U(1.5e5, 6e5) N/m, hardening U(50, 400) /m^2, damping U(1000,
4000) N s/m, gap U(0.08, 0.2) m, Hertz log-U(3e6, 2e7) N/m^1.5, contact damping U(0.1, 0.5)
s/m); a bilinear belt (fraction U(0.05, 0.12), U(4, 9) Hz, damping ratio U(0.1, 0.4), slack
U(0.02, 0.07) m, knee U(0.02, 0.06) m, slope after it U(0.1, 0.4)); a Johnson-Cook rate
(C U(0.06, 0.15), threshold U(0.5, 2) m/s); two Maxwell branches (log-U(2e5, 8e5) N/m with
U(0.005, 0.02) s, log-U(1e5, 5e5) N/m with U(0.03, 0.1) s); unloading with an engine, with the
Maxwell branches, with the belt; a force plateau at U(0.6, 0.8) of the clean peak barrier force
of the fastest identification crash; a mis-zeroed accelerometer (as above); a zero shifting at
impact (U(0.4, 1.2) g of either sign from impact on, every test); a misreported speed (as
above); a clipped channel (the fastest identification crash saturating at U(0.6, 0.85) of its
clean peak deceleration).

``heldout26``: the held-out family of issue 26, defined in ``benchmarks/PREREGISTERED_26.md``
before any run; it runs only when named alone, into ``benchmarks/results/heldout26.json``. It
has been run (it is development data now). ``heldout26b``: the next held-out family, defined
in ``benchmarks/PREREGISTERED_26b.md`` before any run, likewise.

The truth of each kind and the scoring rule (:data:`TRUTH`, :func:`score`) were fixed before
any case was run:

- clean -> ``none``. A mis-zeroed accelerometer -> ``none`` as well: its offset is present
  before impact, where preprocessing measures the zero level and removes a significant one
  (``tests/test_offset.py``), so the physics underneath, clean, is what discover sees.
- in-library effects -> ``explained`` with exactly those effects (any order), or ``ambiguous``
  with at most two entries in ``ambiguous_between`` of which one is the truth (an effect name,
  or a ``+``-joined set equal to the truth as a set).
- outside the library (the force plateau) and data faults discover cannot undo (a zero that
  shifts at impact, unseen before it; a misreported speed; a clipped channel) ->
  ``unexplained``; for a data fault a refusal of the input in one line (the fleet's
  ``refused``) is right too, as the project's standard for bad input.
- any other outcome (another verdict, a crash of the task) is wrong.

How the independent synthesiser's physics maps to the library's names:
:data:`benchmarks.synth_independent.LIBRARY_NAME` (unloading -> unloading_hysteresis, engine ->
second_mass, belt -> restrained_occupant, rate -> rate_sensitive_crush, viscoelastic ->
maxwell_element; the plateau has no name there).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: the checkout's root holds benchmarks/
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.synth_independent import (  # noqa: E402
    LIBRARY_NAME,
    BilinearBelt,
    EngineOnNonlinearMount,
    Faults,
    ForcePlateau,
    IndependentSpec,
    JohnsonCookRate,
    PowerLawUnloading,
    Recording,
    Structure,
    TwoMaxwell,
    simulate_independent,
    write_independent_test,
)
from lpm.fit import CEST_RULES  # noqa: E402
from lpm.io.atomic import atomic_write_json, atomic_write_text  # noqa: E402
from lpm.model.parameters import LOWER_BOUNDS, PAPER_VALUES, UPPER_BOUNDS  # noqa: E402
from lpm.model.vehicle import VehicleModel  # noqa: E402
from lpm.synth import (  # noqa: E402
    Maxwell,
    Occupant,
    RateSensitivity,
    SecondMass,
    SensorNoise,
    Unloading,
    VirtualTestSpec,
    write_virtual_test,
)
from lpm.units import STANDARD_GRAVITY  # noqa: E402

BASE_SEED = 2626
G = STANDARD_GRAVITY
RESULTS = Path(__file__).resolve().parent / "results"
VERDICTS = ("explained", "ambiguous", "none", "unexplained")
MAX_AMBIGUOUS = 2

# Kinds and their truth: the library's effects to be named ([] for none), or None when the
# truth is unexplained. Both synthesisers' physics carry the names of
# synth_independent.LIBRARY_NAME (for lpm.synth: Unloading, SecondMass, Occupant,
# RateSensitivity, Maxwell); the outside-library and data-fault kinds are named by what they are.
SINGLE_KINDS = {kind: [name] for kind, name in LIBRARY_NAME.items()}
PAIR_KINDS = {
    pair: [LIBRARY_NAME[part] for part in pair.split("+")]
    for pair in ("unloading+engine", "unloading+viscoelastic", "belt+unloading")
}
CLASS_OF_KIND = {
    "clean": "clean",
    "offset_removed": "fault removed by preprocessing",
    "plateau": "outside the library",
    "zero_shift": "data fault",
    "misreported_speed": "data fault",
    "clipped": "data fault",
}
SYNTH_KINDS = {
    "clean": [],
    **SINGLE_KINDS,
    **PAIR_KINDS,
    "misreported_speed": None,
    "offset_removed": [],
}
INDEPENDENT_KINDS = {
    "clean": [],
    **SINGLE_KINDS,
    **PAIR_KINDS,
    "plateau": None,
    "offset_removed": [],
    "zero_shift": None,
    "misreported_speed": None,
    "clipped": None,
}
HELDOUT_KINDS = {k: v for k, v in INDEPENDENT_KINDS.items() if k != "unloading+viscoelastic"}


@dataclass(frozen=True)
class Family:
    """A family of cases: its synthesiser, kinds, speeds and replicates."""

    name: str
    synthesiser: str  # "lpm.synth" or "synth_independent"
    kinds: dict
    speeds: dict  # number of identification speeds -> (identification speeds, verification)
    replicates: int
    held_out: bool = False


FAMILIES = {
    "synth": Family(
        "synth",
        "lpm.synth",
        SYNTH_KINDS,
        {3: ((20.0, 35.0, 56.0), 45.0), 2: ((20.0, 56.0), 40.0)},
        4,
    ),
    "independent": Family(
        "independent",
        "synth_independent",
        INDEPENDENT_KINDS,
        {3: ((20.0, 35.0, 56.0), 45.0), 2: ((20.0, 56.0), 40.0)},
        4,
    ),
    # Held out (benchmarks/PREREGISTERED_26.md): its own speeds, ranges and recording.
    "heldout26": Family(
        "heldout26",
        "synth_independent",
        HELDOUT_KINDS,
        {3: ((18.0, 32.0, 52.0), 42.0), 2: ((24.0, 48.0), 36.0)},
        2,
        held_out=True,
    ),
    # Held out (benchmarks/PREREGISTERED_26b.md): other speeds and ranges again.
    "heldout26b": Family(
        "heldout26b",
        "synth_independent",
        HELDOUT_KINDS,
        {3: ((16.0, 30.0, 50.0), 40.0), 2: ((22.0, 46.0), 34.0)},
        2,
        held_out=True,
    ),
}
FAMILY_INDEX = {name: i for i, name in enumerate(FAMILIES)}


@dataclass(frozen=True)
class Case:
    """One vehicle of the benchmark and its truth."""

    case_id: str
    family: str
    kind: str
    n_speeds: int
    replicate: int

    @property
    def synthesiser(self) -> str:
        return FAMILIES[self.family].synthesiser

    @property
    def truth_effects(self) -> list[str] | None:
        """The library effects to be named, or None when the truth is ``unexplained``."""
        return FAMILIES[self.family].kinds[self.kind]

    @property
    def truth_verdict(self) -> str:
        effects = self.truth_effects
        return "unexplained" if effects is None else ("explained" if effects else "none")

    @property
    def truth_class(self) -> str:
        if self.kind in CLASS_OF_KIND:
            return CLASS_OF_KIND[self.kind]
        return "one effect" if len(self.truth_effects) == 1 else "two effects"


def case_seed(case: Case) -> np.random.SeedSequence:
    """The case's seed: fixed by its family, kind, number of speeds and replicate."""
    family = FAMILIES[case.family]
    kind = list(family.kinds).index(case.kind)
    return np.random.SeedSequence(
        BASE_SEED, spawn_key=(FAMILY_INDEX[case.family], kind, case.n_speeds, case.replicate)
    )


def family_cases(name: str) -> list[Case]:
    """A family's cases, replicate by replicate, three speeds then two, kind by kind."""
    family = FAMILIES[name]
    return [
        Case(f"{name}-{kind.replace('+', '-')}-{n}s-r{r}", name, kind, n, r)
        for r in range(family.replicates)
        for n in sorted(family.speeds, reverse=True)
        for kind in family.kinds
    ]


def all_cases(names: list[str]) -> list[Case]:
    """The families' cases interleaved (one of each family in turn), so that the first N cover
    both synthesisers and the kinds in order."""
    lists = [family_cases(name) for name in names]
    merged = []
    for i in range(max(len(x) for x in lists)):
        merged += [x[i] for x in lists if i < len(x)]
    return merged


def score(case: Case, outcome: dict) -> bool:
    """Whether an outcome is right for the case's truth (the rule of the module docstring).

    ``outcome``: ``verdict`` (one of :data:`VERDICTS`, or None when the task failed),
    ``effects``, ``ambiguous_between`` (or None) and ``refused`` (the input was refused).
    """
    truth = case.truth_effects
    if outcome.get("refused"):
        return truth is None and CLASS_OF_KIND.get(case.kind) == "data fault"
    verdict = outcome.get("verdict")
    if truth is None:
        return verdict == "unexplained"
    if not truth:
        return verdict == "none"
    if verdict == "explained":
        return sorted(outcome.get("effects") or []) == sorted(truth)
    if verdict == "ambiguous":
        entries = outcome.get("ambiguous_between") or []
        return len(entries) <= MAX_AMBIGUOUS and any(
            sorted(str(e).split("+")) == sorted(truth) for e in entries
        )
    return False


def _log_uniform(rng: np.random.Generator, low: float, high: float) -> float:
    return float(np.exp(rng.uniform(np.log(low), np.log(high))))


def _signed(rng: np.random.Generator, low: float, high: float) -> float:
    return float(rng.choice((-1.0, 1.0)) * rng.uniform(low, high))


def _seed_of(rng: np.random.Generator) -> int:
    return int(rng.integers(1 << 31))


# --- lpm.synth cases -----------------------------------------------------------------------


def _synth_vehicle(rng: np.random.Generator, speeds: tuple[float, ...]) -> VehicleModel:
    theta = np.clip(PAPER_VALUES * rng.uniform(0.8, 1.2, PAPER_VALUES.size), LOWER_BOUNDS, None)
    theta = np.minimum(theta, 0.98 * UPPER_BOUNDS)
    theta[0:4] = np.sort(theta[0:4])
    mass_kg = float(rng.uniform(1100, 2400))
    if len(speeds) == 3:
        return VehicleModel(theta, mass_kg=mass_kg, scaling_speeds_kmh=speeds)
    # Two speeds: the scaling linear between them and flat beyond, as identification assumes.
    theta[14], theta[17] = theta[13], theta[16]
    return VehicleModel(theta, mass_kg=mass_kg, scaling_speeds_kmh=(*speeds, speeds[1] + 1.0))


def _synth_effects(rng: np.random.Generator, mass_kg: float) -> dict:
    """Every hidden effect's settings, drawn in a fixed order (used or not)."""
    unloading = Unloading(float(rng.uniform(3, 12)))
    engine = SecondMass(
        mass_fraction=float(rng.uniform(0.12, 0.25)),
        mount_stiffness_npm=float(rng.uniform(1.5e5, 6e5)),
        mount_damping_nspm=float(rng.uniform(1000, 4000)),
        gap_m=float(rng.uniform(0.08, 0.2)),
        contact_stiffness_npm=_log_uniform(rng, 2e6, 8e6),
    )
    rate = RateSensitivity(float(rng.uniform(0.3, 0.8)), float(rng.uniform(3, 6)))
    maxwell = Maxwell(_log_uniform(rng, 3e5, 1e6), float(rng.uniform(0.02, 0.06)))
    fraction = float(rng.uniform(0.05, 0.12))
    omega = 2 * np.pi * float(rng.uniform(4, 9))
    zeta = float(rng.uniform(0.1, 0.4))
    occupant = Occupant(
        mass_fraction=fraction,
        stiffness_npm=fraction * mass_kg * omega**2,
        damping_nspm=2 * zeta * fraction * mass_kg * omega,
        slack_m=float(rng.uniform(0.02, 0.07)),
    )
    return {
        "unloading": {"unloading": unloading},
        "engine": {"second_mass": engine},
        "rate": {"rate_sensitivity": rate},
        "viscoelastic": {"maxwell": maxwell},
        "belt": {"occupant": occupant},
    }


def write_synth_case(case: Case, folder: Path) -> list[tuple[str, str]]:
    """Write a case of lpm.synth; returns (test folder, role) in manifest order."""
    rng = np.random.default_rng(case_seed(case))
    speeds, verify = FAMILIES[case.family].speeds[case.n_speeds]
    model = _synth_vehicle(rng, speeds)
    drawn = _synth_effects(rng, model.mass_kg)
    noise = SensorNoise(
        noise_g=float(rng.uniform(0.1, 0.3)),
        ringing_g=float(rng.uniform(1, 4)),
        ringing_hz=float(rng.uniform(500, 1000)),
    )
    factor = float(rng.uniform(1.05, 1.12))
    offset_g = _signed(rng, 0.3, 1.0)
    settings = {}
    if case.kind not in ("clean", "misreported_speed", "offset_removed"):
        for part in case.kind.split("+"):
            settings.update(drawn[part])
    misreported = speeds[len(speeds) // 2] if case.kind == "misreported_speed" else None
    rows = []
    for speed in (*speeds, verify):
        spec = VirtualTestSpec(
            model,
            speed,
            noise=noise,
            sample_rate_hz=10000.0,
            offset_g=offset_g if case.kind == "offset_removed" else 0.0,
            reported_speed_kmh=round(speed * factor, 2) if speed == misreported else None,
            **settings,
        )
        path = write_virtual_test(spec, folder / f"t{speed:g}", seed=_seed_of(rng))
        rows.append((str(path), "verify" if speed == verify else "identify"))
    return rows


# --- synth_independent cases ---------------------------------------------------------------


def _independent_structure(rng: np.random.Generator, ranges: dict) -> Structure:
    return Structure(
        mass_kg=float(rng.uniform(*ranges["mass_kg"])),
        onset_g=float(rng.uniform(*ranges["onset_g"])),
        onset_crush_m=float(rng.uniform(*ranges["onset_crush_m"])),
        hardening_g=float(rng.uniform(*ranges["hardening_g"])),
        hardening_exponent=float(rng.uniform(*ranges["hardening_exponent"])),
        damping_per_s=float(rng.uniform(*ranges["damping_per_s"])),
        damping_crush_m=float(rng.uniform(*ranges["damping_crush_m"])),
        speed_exponent=float(rng.uniform(*ranges["speed_exponent"])),
    )


def _independent_effects(rng: np.random.Generator, ranges: dict, mass_kg: float) -> dict:
    """Every hidden physics' settings, drawn in a fixed order (used or not)."""
    unloading = PowerLawUnloading(
        float(rng.uniform(*ranges["recovery"])), float(rng.uniform(*ranges["unloading_exponent"]))
    )
    engine = EngineOnNonlinearMount(
        mass_fraction=float(rng.uniform(*ranges["engine_fraction"])),
        mount_stiffness_npm=float(rng.uniform(*ranges["mount_npm"])),
        mount_hardening_per_m2=float(rng.uniform(*ranges["mount_hardening_per_m2"])),
        mount_damping_nspm=float(rng.uniform(*ranges["mount_damping_nspm"])),
        gap_m=float(rng.uniform(*ranges["gap_m"])),
        contact_n_per_m15=_log_uniform(rng, *ranges["hertz_n_per_m15"]),
        contact_damping_spm=float(rng.uniform(*ranges["contact_damping_spm"])),
    )
    fraction = float(rng.uniform(*ranges["occupant_fraction"]))
    omega = 2 * np.pi * float(rng.uniform(*ranges["belt_hz"]))
    zeta = float(rng.uniform(*ranges["belt_damping_ratio"]))
    belt = BilinearBelt(
        mass_fraction=fraction,
        slack_m=float(rng.uniform(*ranges["slack_m"])),
        stiffness_npm=fraction * mass_kg * omega**2,
        knee_stretch_m=float(rng.uniform(*ranges["knee_m"])),
        after_knee_ratio=float(rng.uniform(*ranges["after_knee_ratio"])),
        damping_nspm=2 * zeta * fraction * mass_kg * omega,
    )
    rate = JohnsonCookRate(
        float(rng.uniform(*ranges["jc_c"])), float(rng.uniform(*ranges["jc_threshold_mps"]))
    )
    viscoelastic = TwoMaxwell(
        (_log_uniform(rng, *ranges["maxwell1_npm"]), _log_uniform(rng, *ranges["maxwell2_npm"])),
        (float(rng.uniform(*ranges["maxwell1_s"])), float(rng.uniform(*ranges["maxwell2_s"]))),
    )
    return {
        "unloading": {"unloading": unloading},
        "engine": {"engine": engine},
        "belt": {"belt": belt},
        "rate": {"rate": rate},
        "viscoelastic": {"viscoelastic": viscoelastic},
    }


def _independent_recording(rng: np.random.Generator, ranges: dict) -> Recording:
    rate = float(rng.choice(ranges["sample_rates_hz"]))
    return Recording(
        sample_rate_hz=rate,
        pre_impact_s=0.02,
        record_s=0.25,
        noise_g=float(rng.uniform(*ranges["noise_g"])),
        antialias_hz=rate / 5,
        ringing=(
            (
                float(rng.uniform(*ranges["ring1_g"])),
                float(rng.uniform(*ranges["ring1_hz"])),
                float(rng.uniform(0.01, 0.03)),
            ),
            (
                float(rng.uniform(*ranges["ring2_g"])),
                float(rng.uniform(*ranges["ring2_hz"])),
                float(rng.uniform(0.005, 0.015)),
            ),
        ),
        adc_range_g=float(rng.uniform(*ranges["adc_range_g"])),
    )


INDEPENDENT_RANGES = {
    "mass_kg": (1000, 2400),
    "onset_g": (2, 5),
    "onset_crush_m": (0.08, 0.2),
    "hardening_g": (18, 32),
    "hardening_exponent": (1.3, 1.9),
    "damping_per_s": (8, 30),
    "damping_crush_m": (0.03, 0.1),
    "speed_exponent": (0.0, 0.15),
    "recovery": (0.05, 0.3),
    "unloading_exponent": (1.5, 4.0),
    "engine_fraction": (0.12, 0.25),
    "mount_npm": (1.5e5, 6e5),
    "mount_hardening_per_m2": (50, 400),
    "mount_damping_nspm": (1000, 4000),
    "gap_m": (0.08, 0.2),
    "hertz_n_per_m15": (3e6, 2e7),
    "contact_damping_spm": (0.1, 0.5),
    "occupant_fraction": (0.05, 0.12),
    "belt_hz": (4, 9),
    "belt_damping_ratio": (0.1, 0.4),
    "slack_m": (0.02, 0.07),
    "knee_m": (0.02, 0.06),
    "after_knee_ratio": (0.1, 0.4),
    "jc_c": (0.06, 0.15),
    "jc_threshold_mps": (0.5, 2.0),
    "maxwell1_npm": (2e5, 8e5),
    "maxwell1_s": (0.005, 0.02),
    "maxwell2_npm": (1e5, 5e5),
    "maxwell2_s": (0.03, 0.1),
    "plateau_share": (0.6, 0.8),
    "offset_g": (0.3, 1.0),
    "zero_shift_g": (0.4, 1.2),
    "misreport": (1.05, 1.12),
    "clip_share": (0.6, 0.85),
    "sample_rates_hz": (10000.0, 12500.0, 20000.0),
    "noise_g": (0.1, 0.3),
    "ring1_g": (1, 3),
    "ring1_hz": (400, 900),
    "ring2_g": (0.5, 1.5),
    "ring2_hz": (1000, 1800),
    "adc_range_g": (200, 500),
}
# The held-out family (benchmarks/PREREGISTERED_26.md): other ranges, speeds and recording.
HELDOUT_RANGES = {
    **INDEPENDENT_RANGES,
    "mass_kg": (950, 2600),
    "onset_g": (1.5, 6),
    "onset_crush_m": (0.06, 0.25),
    "hardening_g": (15, 35),
    "hardening_exponent": (1.2, 2.0),
    "damping_per_s": (6, 35),
    "damping_crush_m": (0.02, 0.12),
    "speed_exponent": (0.0, 0.2),
    "recovery": (0.08, 0.35),
    "unloading_exponent": (1.3, 5.0),
    "engine_fraction": (0.1, 0.22),
    "mount_npm": (1e5, 5e5),
    "mount_hardening_per_m2": (30, 500),
    "mount_damping_nspm": (800, 3500),
    "gap_m": (0.07, 0.18),
    "hertz_n_per_m15": (2e6, 3e7),
    "contact_damping_spm": (0.05, 0.6),
    "occupant_fraction": (0.06, 0.14),
    "belt_hz": (3.5, 8),
    "belt_damping_ratio": (0.05, 0.35),
    "slack_m": (0.015, 0.06),
    "knee_m": (0.015, 0.05),
    "after_knee_ratio": (0.05, 0.3),
    "jc_c": (0.05, 0.18),
    "jc_threshold_mps": (0.3, 1.5),
    "maxwell1_npm": (1.5e5, 7e5),
    "maxwell1_s": (0.004, 0.015),
    "maxwell2_npm": (1.5e5, 6e5),
    "maxwell2_s": (0.025, 0.08),
    "plateau_share": (0.55, 0.75),
    "offset_g": (0.25, 0.9),
    "zero_shift_g": (0.5, 1.5),
    "misreport": (1.06, 1.14),
    "clip_share": (0.55, 0.8),
    "sample_rates_hz": (8000.0, 12500.0, 25000.0),
    "noise_g": (0.15, 0.35),
    "ring1_g": (1.5, 4),
    "ring1_hz": (350, 800),
    "ring2_g": (0.5, 2),
    "ring2_hz": (1100, 2000),
    "adc_range_g": (150, 400),
}
# The second held-out family (benchmarks/PREREGISTERED_26b.md), written before any run.
HELDOUT_B_RANGES = {
    **HELDOUT_RANGES,
    "mass_kg": (900, 2500),
    "onset_g": (1.8, 5.5),
    "onset_crush_m": (0.05, 0.22),
    "hardening_g": (16, 34),
    "hardening_exponent": (1.25, 1.95),
    "damping_per_s": (7, 32),
    "damping_crush_m": (0.025, 0.11),
    "speed_exponent": (0.0, 0.18),
    "recovery": (0.07, 0.32),
    "unloading_exponent": (1.4, 4.5),
    "engine_fraction": (0.11, 0.24),
    "gap_m": (0.06, 0.19),
    "occupant_fraction": (0.05, 0.13),
    "belt_hz": (3.8, 8.5),
    "jc_c": (0.06, 0.16),
    "jc_threshold_mps": (0.4, 1.8),
    "maxwell1_npm": (1.8e5, 7.5e5),
    "maxwell2_npm": (1.2e5, 5.5e5),
    "plateau_share": (0.58, 0.78),
    "offset_g": (0.3, 0.95),
    "zero_shift_g": (0.45, 1.4),
    "misreport": (1.06, 1.13),
    "clip_share": (0.58, 0.82),
    "sample_rates_hz": (10000.0, 16000.0, 20000.0),
    "noise_g": (0.12, 0.32),
}
RANGES = {
    "independent": INDEPENDENT_RANGES,
    "heldout26": HELDOUT_RANGES,
    "heldout26b": HELDOUT_B_RANGES,
}


def write_independent_case(case: Case, folder: Path) -> list[tuple[str, str]]:
    """Write a case of the independent synthesiser; returns (test folder, role)."""
    ranges = RANGES[case.family]
    rng = np.random.default_rng(case_seed(case))
    speeds, verify = FAMILIES[case.family].speeds[case.n_speeds]
    structure = _independent_structure(rng, ranges)
    drawn = _independent_effects(rng, ranges, structure.mass_kg)
    recording = _independent_recording(rng, ranges)
    plateau_share = float(rng.uniform(*ranges["plateau_share"]))
    offset_g = _signed(rng, *ranges["offset_g"])
    zero_shift_g = _signed(rng, *ranges["zero_shift_g"])
    factor = float(rng.uniform(*ranges["misreport"]))
    clip_share = float(rng.uniform(*ranges["clip_share"]))
    physics = {}
    if case.kind in LIBRARY_NAME or "+" in case.kind:
        for part in case.kind.split("+"):
            physics.update(drawn[part])
    fastest = max(speeds)
    if case.kind in ("plateau", "clipped"):  # their levels are shares of the clean peak
        clean_fastest = simulate_independent(IndependentSpec(structure, fastest))
    if case.kind == "plateau":
        physics["plateau"] = ForcePlateau(plateau_share * clean_fastest["barrier_force_n"].max())
    middle = speeds[len(speeds) // 2]
    rows = []
    for speed in (*speeds, verify):
        faults = Faults(
            offset_g=offset_g if case.kind == "offset_removed" else 0.0,
            zero_shift_g=zero_shift_g if case.kind == "zero_shift" else 0.0,
            reported_speed_kmh=(
                round(speed * factor, 2)
                if case.kind == "misreported_speed" and speed == middle
                else None
            ),
            clip_g=(
                clip_share * float(np.abs(clean_fastest["acceleration_mps2"]).max()) / G
                if case.kind == "clipped" and speed == fastest
                else None
            ),
        )
        spec = IndependentSpec(structure, speed, recording=recording, faults=faults, **physics)
        path = write_independent_test(spec, folder / f"t{speed:g}", rng)
        rows.append((str(path), "verify" if speed == verify else "identify"))
    return rows


# --- running -------------------------------------------------------------------------------


def write_case(case: Case, root: Path) -> list[tuple[str, str]]:
    """Write a case's tests under ``root/<case_id>/`` unless they are there from the same
    definition (``case.json``); returns (test folder, role) in manifest order."""
    folder = root / case.case_id
    marker = folder / "case.json"
    definition = {**asdict(case), "base_seed": BASE_SEED, "synthesiser": case.synthesiser}
    if marker.is_file():
        stored = json.loads(marker.read_text(encoding="utf-8"))
        if stored.get("definition") == definition:
            return [tuple(row) for row in stored["tests"]]
    writer = write_synth_case if case.synthesiser == "lpm.synth" else write_independent_case
    rows = writer(case, folder)
    atomic_write_json(marker, {"definition": definition, "tests": rows})
    return rows


def write_manifest(cases: list[Case], out: Path) -> Path:
    """Write every case and the fleet manifest; returns the manifest."""
    lines = ["vehicle,test,role"]
    for number, case in enumerate(cases, 1):
        started = time.perf_counter()
        for path, role in write_case(case, out / "cases"):
            lines.append(f"{case.case_id},{path},{role}")
        print(f"case {number}/{len(cases)} {case.case_id} ({time.perf_counter() - started:.1f} s)")
    manifest = out / "manifest.csv"
    atomic_write_text(manifest, "\n".join(lines) + "\n")
    return manifest


def read_outcome(folder: Path) -> dict:
    """A vehicle's outcome from its fleet folder: the discovery's fields (absent ones None) and
    the task's status."""
    record = {}
    task = folder / "fleet-task.json"
    if task.is_file():
        record = json.loads(task.read_text(encoding="utf-8"))
    row = record.get("row", {})
    outcome = {
        "status": row.get("status", "missing"),
        "error": row.get("error", ""),
        "refused": bool(record.get("refused", False)),
        "seconds": row.get("seconds"),
        "verdict": None,
        "effects": None,
        "confidence": None,
        "ambiguous_between": None,
        "next_test": None,
    }
    discovery = folder / "discovery.json"
    if outcome["status"] == "ok" and discovery.is_file():
        document = json.loads(discovery.read_text(encoding="utf-8"))
        for key in ("verdict", "effects", "confidence", "ambiguous_between", "next_test"):
            outcome[key] = document.get(key)
    return outcome


def _commit() -> str:
    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return f"{head}-dirty" if dirty else head


def result_rows(cases: list[Case], fleet_out: Path) -> list[dict]:
    """One scored row per case."""
    rows = []
    for case in cases:
        outcome = read_outcome(fleet_out / case.case_id)
        rows.append(
            {
                "case": case.case_id,
                "family": case.family,
                "synthesiser": case.synthesiser,
                "kind": case.kind,
                "truth_class": case.truth_class,
                "n_identification_speeds": case.n_speeds,
                "replicate": case.replicate,
                "truth": {"verdict": case.truth_verdict, "effects": case.truth_effects},
                **outcome,
                "right": score(case, outcome),
            }
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    """Write the cases, run them on the fleet engine, score them, write the results file."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", type=int, help="only the first N cases (default all)")
    parser.add_argument(
        "--families", nargs="+", choices=list(FAMILIES), default=["synth", "independent"]
    )
    parser.add_argument("--workers", type=int, help="Dask workers (default: the cores)")
    parser.add_argument("--out", type=Path, help="working folder: cases, manifest, fleet outputs")
    parser.add_argument("--results", type=Path, help="the results file to write")
    parser.add_argument(
        "--cest", choices=CEST_RULES, default=CEST_RULES[0], help="as for lpm discover"
    )
    args = parser.parse_args(argv)
    held_out = [name for name in args.families if FAMILIES[name].held_out]
    if held_out and len(args.families) > 1:
        parser.error("a held-out family runs alone")
    commit = _commit()
    out = args.out or Path(tempfile.gettempdir()) / f"lpm-calibration-{commit}"
    default_results = f"{held_out[0]}.json" if held_out else "calibration.json"
    results = args.results or RESULTS / default_results
    cases = all_cases(args.families)[: args.cases]
    out.mkdir(parents=True, exist_ok=True)
    manifest = write_manifest(cases, out)

    from lpm.fleet_run import fleet

    started = time.perf_counter()
    fleet(
        manifest, out / "fleet", workers=args.workers, discover=True, progress=True, cest=args.cest
    )
    rows = result_rows(cases, out / "fleet")
    document = {
        "commit": commit,
        "lpm_version": metadata.version("lpm"),
        "families": args.families,
        "cest": args.cest,
        "n_cases": len(rows),
        "base_seed": BASE_SEED,
        "fleet_seconds": time.perf_counter() - started,
        "scoring": score.__doc__.strip().splitlines()[0],
        "rows": rows,
    }
    results.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(results, document)
    right = sum(row["right"] for row in rows)
    print(f"{right} of {len(rows)} right; written {results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
