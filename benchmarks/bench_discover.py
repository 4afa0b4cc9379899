"""How often ``lpm discover`` names the hidden effect on random virtual vehicles.

    python benchmarks/bench_discover.py [--seeds 1 2 3] [--family paper|wide|heldout...]
                                        [--hidden KIND ...]

``paper`` (default): for each seed, a random in-family vehicle (the paper's values times
U(0.8, 1.2), kept inside the Table 1 bounds, spring kept non-decreasing) is crashed at 15.5,
32.4 and 48.3 km/h (identification) and 29.9 km/h (verification), with unloading hidden
(factor U(3, 10)), with a second mass hidden (fraction U(0.1, 0.25), mount U(1e5, 5e5) N/m, gap
U(0.1, 0.2) m) and clean. ``wide``: cases unlike those the workflow was developed on: the
paper's values times U(0.7, 1.3) (the scaling's knots at the new speeds, Cest the paper's),
crashes at 20, 35 and 56 km/h with verification at 40 km/h,
sampled at 10 kHz with 0.25 g noise; unloading factor U(2, 15); engine fraction U(0.08, 0.3),
mount log-U(5e4, 1e6) N/m, mount damping U(500, 5000) N s/m, gap U(0.05, 0.3) m, contact
log-U(1e6, 1e7) N/m. These two are the development families, fixed as they were before the
sequential rules were written.

``heldout``: defined before the sequential rules were final and run once after: the paper's
values times U(0.75, 1.25) with the mass U(1100, 2000) kg, crashes at 25, 40 and 64 km/h with
verification at 50 km/h, sampled at 12.5 kHz with 0.18 g noise; hidden: unloading factor
U(2.5, 12), an engine (fraction U(0.1, 0.3), mount U(1e5, 6e5) N/m, gap U(0.08, 0.25) m),
a rate-sensitive crush (gain U(0.2, 0.6), q U(3, 8)), a Maxwell element (stiffness
log-U(2e5, 8e5) N/m, relaxation U(0.01, 0.06) s), and none.

``heldout2``: defined and committed (``benchmarks/PREREGISTERED_14.md``, branch h14c) before it
was first run: the paper's values times U(0.8, 1.2) with the mass U(950, 2400) kg, crashes at
22, 38 and 56 km/h with verification at 45 km/h (between them), sampled at 20 kHz with 0.3 g
noise and a 4 g ringing at 700 Hz; hidden: unloading factor U(3, 20); an engine (fraction
U(0.12, 0.28), mount U(1.5e5, 8e5) N/m, mount damping U(1000, 4000) N s/m, gap U(0.08, 0.28) m,
contact log-U(1.5e6, 8e6) N/m); a rate-sensitive crush (gain U(0.3, 0.8), q U(3, 6)); a
Maxwell element (stiffness log-U(2.5e5, 1.2e6) N/m, relaxation U(0.015, 0.07) s); unloading
and a Maxwell element together (both to be found, in either order); and none.

``heldout3``: defined and committed (``benchmarks/PREREGISTERED_14.md``, session 7) before it
was first run: the paper's values times U(0.75, 1.25) with the mass U(1000, 2600) kg, crashes at
18, 36 and 58 km/h with verification at 30 km/h, sampled at 10 kHz with 0.2 g noise and a 2 g
ringing at 450 Hz; hidden: unloading factor U(3, 15); an engine (fraction U(0.12, 0.28), mount
U(1e5, 6e5) N/m, mount damping U(800, 3000) N s/m, gap U(0.08, 0.22) m, contact
log-U(2e6, 8e6) N/m); a Maxwell element (stiffness log-U(2.5e5, 1e6) N/m, relaxation
U(0.015, 0.06) s); a rate-sensitive crush (gain U(0.3, 0.8), q U(3, 6)); an engine and
unloading together (both to be found, in either order); and none.

``heldout4``: defined and committed (session 7, after ``heldout3`` had been run and looked at)
before it was first run: the paper's values times U(0.8, 1.2) with the mass U(1200, 2200) kg,
crashes at 16, 30 and 50 km/h with verification at 40 km/h, sampled at 16 kHz with 0.25 g
noise; hidden: unloading factor U(4, 12); an engine (fraction U(0.12, 0.25), mount
U(1.5e5, 5e5) N/m, mount damping U(1000, 4000) N s/m, gap U(0.08, 0.2) m, contact
log-U(2e6, 6e6) N/m); a Maxwell element (stiffness log-U(3e5, 1e6) N/m, relaxation
U(0.02, 0.06) s); a rate-sensitive crush (gain U(0.3, 0.8), q U(3, 6)); an engine with
unloading; unloading with a Maxwell element; and none.

``heldout5``: defined and committed (session 8) before the verification rule of that session
was written and before it was first run: the paper's values times U(0.8, 1.2) with the mass
U(1100, 2500) kg, crashes at 20, 34 and 52 km/h with verification at 28 km/h, sampled at 12 kHz
with 0.2 g noise; hidden: unloading factor U(3, 12); an engine (fraction U(0.12, 0.26), mount
U(1.5e5, 6e5) N/m, mount damping U(1000, 4000) N s/m, gap U(0.08, 0.2) m, contact
log-U(2e6, 7e6) N/m); a Maxwell element (stiffness log-U(3e5, 1e6) N/m, relaxation
U(0.02, 0.06) s); a rate-sensitive crush (gain U(0.3, 0.8), q U(3, 6)); an engine with
unloading; the middle identification test's impact speed misreported in its header (times
U(1.05, 1.10)), outside the library, right only when ``unexplained``; and none.

``heldout6``: defined and committed (session 9) before the restrained occupant joined the
library's candidates in a run of it, and before it was first run: the paper's values times
U(0.8, 1.2) with the mass U(1000, 2300) kg, crashes at 24, 38 and 58 km/h with verification at
47 km/h, sampled at 10 kHz with 0.15 g noise and a 2 g ringing at 600 Hz; hidden: unloading
factor U(3, 12); an engine (fraction U(0.12, 0.25), mount U(1.5e5, 6e5) N/m, mount damping
U(1000, 4000) N s/m, gap U(0.08, 0.2) m, contact log-U(2e6, 7e6) N/m); a Maxwell element
(stiffness log-U(3e5, 1e6) N/m, relaxation U(0.02, 0.06) s); belted occupants (their mass
fraction U(0.05, 0.12), a belt of natural frequency U(4, 9) Hz and damping ratio U(0.1, 0.4)
for their mass, slack U(0.02, 0.07) m); occupants with unloading; the middle identification
test's impact speed misreported (times U(1.05, 1.10)); and none.

``heldout7``: defined and committed (session 9, while ``heldout6`` ran and before its results
were seen) before the verification-miss rule of that session was written and before it was
first run: the paper's values times U(0.75, 1.25) with the mass U(1100, 2600) kg, crashes at
18, 33 and 54 km/h verified at 41 km/h, sampled at 20 kHz with 0.25 g noise and a 3 g ringing
at 800 Hz; hidden: unloading factor U(3, 14); an engine (fraction U(0.12, 0.26), mount
U(1.5e5, 6e5) N/m, mount damping U(1000, 4000) N s/m, gap U(0.08, 0.2) m, contact
log-U(2e6, 8e6) N/m); a Maxwell element (stiffness log-U(3e5, 1e6) N/m, relaxation
U(0.02, 0.06) s); belted occupants (fraction U(0.05, 0.12), U(4, 9) Hz, damping ratio
U(0.1, 0.4), slack U(0.02, 0.07) m); an engine with unloading; the middle identification
test's impact speed misreported (times U(1.06, 1.14)); and none.

Prints the verdict and the effects found, the gap and the verification E before and after as a
Markdown table, then the share of correct answers (the hidden effects added and no other, in
any order, or nothing for a clean case; ``unexplained`` for a misreported speed), and the share
with the verdict as well (``explained`` with exactly the hidden effects, ``none`` for a clean
case), and the seconds per case.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from lpm.analysis.discover import discover
from lpm.analysis.rules import verification_errors
from lpm.errors import LpmInputError
from lpm.model.parameters import LOWER_BOUNDS, PAPER_VALUES, UPPER_BOUNDS
from lpm.model.vehicle import VehicleModel
from lpm.synth import (
    Maxwell,
    Occupant,
    RateSensitivity,
    SecondMass,
    SensorNoise,
    Unloading,
    VirtualTestSpec,
    write_virtual_test,
)

FAMILIES = {
    "paper": {"speeds": (15.5, 32.4, 48.3), "verify": 29.9, "spread": 0.2},
    "wide": {"speeds": (20.0, 35.0, 56.0), "verify": 40.0, "spread": 0.3},
    "heldout": {"speeds": (25.0, 40.0, 64.0), "verify": 50.0, "spread": 0.25},
    "heldout2": {"speeds": (22.0, 38.0, 56.0), "verify": 45.0, "spread": 0.2},
    "heldout3": {"speeds": (18.0, 36.0, 58.0), "verify": 30.0, "spread": 0.25},
    "heldout4": {"speeds": (16.0, 30.0, 50.0), "verify": 40.0, "spread": 0.2},
    "heldout5": {"speeds": (20.0, 34.0, 52.0), "verify": 28.0, "spread": 0.2},
    "heldout6": {"speeds": (24.0, 38.0, 58.0), "verify": 47.0, "spread": 0.2},
    "heldout7": {"speeds": (18.0, 33.0, 54.0), "verify": 41.0, "spread": 0.25},
}
# A disagreement outside the library: the expected verdict is unexplained, whatever is added.
MISREPORTED = "misreported_speed"
HIDDEN = {
    "paper": ("unloading_hysteresis", "second_mass", "none"),
    "wide": ("unloading_hysteresis", "second_mass", "none"),
    "heldout": (
        "unloading_hysteresis",
        "second_mass",
        "rate_sensitive_crush",
        "maxwell_element",
        "none",
    ),
    "heldout2": (
        "unloading_hysteresis",
        "second_mass",
        "rate_sensitive_crush",
        "maxwell_element",
        "unloading_hysteresis+maxwell_element",
        "none",
    ),
    "heldout3": (
        "unloading_hysteresis",
        "second_mass",
        "maxwell_element",
        "rate_sensitive_crush",
        "second_mass+unloading_hysteresis",
        "none",
    ),
    "heldout4": (
        "unloading_hysteresis",
        "second_mass",
        "maxwell_element",
        "rate_sensitive_crush",
        "second_mass+unloading_hysteresis",
        "unloading_hysteresis+maxwell_element",
        "none",
    ),
    "heldout5": (
        "unloading_hysteresis",
        "second_mass",
        "maxwell_element",
        "rate_sensitive_crush",
        "second_mass+unloading_hysteresis",
        MISREPORTED,
        "none",
    ),
    "heldout6": (
        "unloading_hysteresis",
        "second_mass",
        "maxwell_element",
        "restrained_occupant",
        "restrained_occupant+unloading_hysteresis",
        MISREPORTED,
        "none",
    ),
    "heldout7": (
        "unloading_hysteresis",
        "second_mass",
        "maxwell_element",
        "restrained_occupant",
        "second_mass+unloading_hysteresis",
        MISREPORTED,
        "none",
    ),
}


# The later held-out families draw the same quantities in the same order from their ranges
# (log-uniform where marked): the mass, the unloading factor, the engine's fraction, mount
# stiffness and damping, gap and contact stiffness (log), the rate sensitivity's gain and q,
# the Maxwell element's stiffness (log) and relaxation time.
DRAWN = {
    "heldout2": {
        "ranges": (
            (950, 2400),
            (3, 20),
            (0.12, 0.28),
            (1.5e5, 8e5),
            (1000, 4000),
            (0.08, 0.28),
            (1.5e6, 8e6),
            (0.3, 0.8),
            (3, 6),
            (2.5e5, 1.2e6),
            (0.015, 0.07),
        ),
        "recording": {
            "sample_rate_hz": 20000.0,
            "noise": SensorNoise(noise_g=0.3, ringing_g=4.0, ringing_hz=700.0),
        },
    },
    "heldout3": {
        "ranges": (
            (1000, 2600),
            (3, 15),
            (0.12, 0.28),
            (1e5, 6e5),
            (800, 3000),
            (0.08, 0.22),
            (2e6, 8e6),
            (0.3, 0.8),
            (3, 6),
            (2.5e5, 1e6),
            (0.015, 0.06),
        ),
        "recording": {
            "sample_rate_hz": 10000.0,
            "noise": SensorNoise(noise_g=0.2, ringing_g=2.0, ringing_hz=450.0),
        },
    },
    "heldout4": {
        "ranges": (
            (1200, 2200),
            (4, 12),
            (0.12, 0.25),
            (1.5e5, 5e5),
            (1000, 4000),
            (0.08, 0.2),
            (2e6, 6e6),
            (0.3, 0.8),
            (3, 6),
            (3e5, 1e6),
            (0.02, 0.06),
        ),
        "recording": {"sample_rate_hz": 16000.0, "noise": SensorNoise(noise_g=0.25)},
    },
    "heldout5": {
        "ranges": (
            (1100, 2500),
            (3, 12),
            (0.12, 0.26),
            (1.5e5, 6e5),
            (1000, 4000),
            (0.08, 0.2),
            (2e6, 7e6),
            (0.3, 0.8),
            (3, 6),
            (3e5, 1e6),
            (0.02, 0.06),
        ),
        "misreport": (1.05, 1.10),
        "recording": {"sample_rate_hz": 12000.0, "noise": SensorNoise(noise_g=0.2)},
    },
    "heldout6": {
        "ranges": (
            (1000, 2300),
            (3, 12),
            (0.12, 0.25),
            (1.5e5, 6e5),
            (1000, 4000),
            (0.08, 0.2),
            (2e6, 7e6),
            (0.3, 0.8),
            (3, 6),
            (3e5, 1e6),
            (0.02, 0.06),
        ),
        "misreport": (1.05, 1.10),
        # The occupants' mass fraction, their belt's natural frequency [Hz] and damping ratio
        # (for their mass), and the slack [m].
        "occupant": ((0.05, 0.12), (4.0, 9.0), (0.1, 0.4), (0.02, 0.07)),
        "recording": {
            "sample_rate_hz": 10000.0,
            "noise": SensorNoise(noise_g=0.15, ringing_g=2.0, ringing_hz=600.0),
        },
    },
    "heldout7": {
        "ranges": (
            (1100, 2600),
            (3, 14),
            (0.12, 0.26),
            (1.5e5, 6e5),
            (1000, 4000),
            (0.08, 0.2),
            (2e6, 8e6),
            (0.3, 0.8),
            (3, 6),
            (3e5, 1e6),
            (0.02, 0.06),
        ),
        "misreport": (1.06, 1.14),
        "occupant": ((0.05, 0.12), (4.0, 9.0), (0.1, 0.4), (0.02, 0.07)),
        "recording": {
            "sample_rate_hz": 20000.0,
            "noise": SensorNoise(noise_g=0.25, ringing_g=3.0, ringing_hz=800.0),
        },
    },
}


def _log_uniform(rng: np.random.Generator, low: float, high: float) -> float:
    return float(np.exp(rng.uniform(np.log(low), np.log(high))))


def _drawn(rng: np.random.Generator, family: dict) -> tuple[float, Unloading, SecondMass, dict]:
    """The mass, unloading, engine and the other hidden effects' settings of a family of
    :data:`DRAWN`, drawn in its order."""
    mass, factor, fraction, mount, damping, gap, contact, gain, q, k, tau = family["ranges"]
    mass_kg = float(rng.uniform(*mass))
    unloading = Unloading(float(rng.uniform(*factor)))
    engine = SecondMass(
        mass_fraction=float(rng.uniform(*fraction)),
        mount_stiffness_npm=float(rng.uniform(*mount)),
        mount_damping_nspm=float(rng.uniform(*damping)),
        gap_m=float(rng.uniform(*gap)),
        contact_stiffness_npm=_log_uniform(rng, *contact),
    )
    rate = RateSensitivity(float(rng.uniform(*gain)), float(rng.uniform(*q)))
    maxwell = Maxwell(_log_uniform(rng, *k), float(rng.uniform(*tau)))
    extra = {
        "rate_sensitive_crush": {"rate_sensitivity": rate},
        "maxwell_element": {"maxwell": maxwell},
    }
    if "misreport" in family:  # drawn last: the earlier families' draws are unchanged
        extra[MISREPORTED] = {"misreported_middle_factor": float(rng.uniform(*family["misreport"]))}
    if "occupant" in family:  # after the misreport: heldout5's draws are unchanged
        fraction_range, frequency, zeta, slack = family["occupant"]
        occupant_fraction = float(rng.uniform(*fraction_range))
        occupant_kg = occupant_fraction * mass_kg
        omega = 2 * np.pi * float(rng.uniform(*frequency))
        extra["restrained_occupant"] = {
            "occupant": Occupant(
                mass_fraction=occupant_fraction,
                stiffness_npm=occupant_kg * omega**2,
                damping_nspm=2 * float(rng.uniform(*zeta)) * occupant_kg * omega,
                slack_m=float(rng.uniform(*slack)),
            )
        }
    return mass_kg, unloading, engine, extra


def random_case(seed: int, hidden: str, family: str = "paper") -> tuple[VehicleModel, dict]:
    """A random vehicle and the virtual tests' settings (hidden effect, recording) for a seed."""
    rng = np.random.default_rng(seed)
    spread = FAMILIES[family]["spread"]
    theta = PAPER_VALUES * rng.uniform(1 - spread, 1 + spread, PAPER_VALUES.size)
    theta = np.clip(theta, LOWER_BOUNDS, 0.98 * UPPER_BOUNDS)  # in family: inside Table 1
    theta[0:4] = np.sort(theta[0:4])
    mass_kg = 1400.0
    extra = {}
    if family == "paper":
        unloading = Unloading(float(rng.uniform(3, 10)))
        engine = SecondMass(
            mass_fraction=float(rng.uniform(0.1, 0.25)),
            mount_stiffness_npm=float(rng.uniform(1e5, 5e5)),
            gap_m=float(rng.uniform(0.1, 0.2)),
        )
        recording = {}
    elif family == "wide":
        unloading = Unloading(float(rng.uniform(2, 15)))
        engine = SecondMass(
            mass_fraction=float(rng.uniform(0.08, 0.3)),
            mount_stiffness_npm=_log_uniform(rng, 5e4, 1e6),
            mount_damping_nspm=float(rng.uniform(500, 5000)),
            gap_m=float(rng.uniform(0.05, 0.3)),
            contact_stiffness_npm=_log_uniform(rng, 1e6, 1e7),
        )
        recording = {"sample_rate_hz": 10000.0, "noise": SensorNoise(noise_g=0.25)}
    elif family in DRAWN:
        mass_kg, unloading, engine, extra = _drawn(rng, DRAWN[family])
        recording = DRAWN[family]["recording"]
    else:
        mass_kg = float(rng.uniform(1100, 2000))
        unloading = Unloading(float(rng.uniform(2.5, 12)))
        engine = SecondMass(
            mass_fraction=float(rng.uniform(0.1, 0.3)),
            mount_stiffness_npm=float(rng.uniform(1e5, 6e5)),
            gap_m=float(rng.uniform(0.08, 0.25)),
        )
        extra = {
            "rate_sensitive_crush": {
                "rate_sensitivity": RateSensitivity(
                    float(rng.uniform(0.2, 0.6)), float(rng.uniform(3, 8))
                )
            },
            "maxwell_element": {
                "maxwell": Maxwell(_log_uniform(rng, 2e5, 8e5), float(rng.uniform(0.01, 0.06)))
            },
        }
        recording = {"sample_rate_hz": 12500.0, "noise": SensorNoise(noise_g=0.18)}
    effects = {
        "unloading_hysteresis": {"unloading": unloading},
        "second_mass": {"second_mass": engine},
        "none": {},
        **extra,
    }
    # Two hidden effects together: both singles' settings.
    for pair in (h for h in HIDDEN[family] if "+" in h):
        effects[pair] = {k: v for single in pair.split("+") for k, v in effects[single].items()}
    # The scaling functions' knots are the identification speeds, as identification assumes.
    truth = VehicleModel(theta, mass_kg=mass_kg, scaling_speeds_kmh=FAMILIES[family]["speeds"])
    return truth, {**effects[hidden], **recording}


def main() -> None:
    """Run every case and print the table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--family", choices=list(FAMILIES), default="paper")
    parser.add_argument(
        "--hidden", nargs="+", help="only these hidden kinds of the family (default all)"
    )
    parser.add_argument(
        "--cest",
        choices=("measured", "identified"),
        default="measured",
        help="discover's Cest: held at the measured crushes (default) or identified",
    )
    args = parser.parse_args()
    speeds, verify = FAMILIES[args.family]["speeds"], FAMILIES[args.family]["verify"]
    print(
        "| hidden | seed | verdict | effects found | gap before | gap after | floor "
        "| verification before | after | seconds |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    correct = with_verdict = 0
    kinds = [h for h in HIDDEN[args.family] if not args.hidden or h in args.hidden]
    cases = [(h, s) for h in kinds for s in args.seeds]
    for hidden, seed in cases:
        truth, settings = random_case(seed, hidden, args.family)
        factor = settings.pop("misreported_middle_factor", None)
        reported = {speeds[1]: {"reported_speed_kmh": speeds[1] * factor}} if factor else {}
        with tempfile.TemporaryDirectory() as root:
            paths = {
                v: str(
                    write_virtual_test(
                        VirtualTestSpec(truth, v, **settings, **reported.get(v, {})),
                        Path(root) / f"t{v}",
                        seed=seed + int(v * 10),
                    )
                )
                for v in (*speeds, verify)
            }
            started = time.perf_counter()
            try:
                result = discover(
                    [paths[v] for v in speeds], [paths[verify]], seed=seed, cest=args.cest
                )
            except LpmInputError as error:  # refused in one line: no verdict, not correct
                print(f"| {hidden} | {seed} | refused: {error} | | | | | | | |", flush=True)
                continue
            seconds = time.perf_counter() - started
        v_before = verification_errors(result.baseline, result.baseline.model)[0]
        v_after = verification_errors(result.baseline, result.model)[0]
        if hidden == MISREPORTED:
            found = result.verdict == "unexplained"
            correct += found
            with_verdict += found
        else:
            expected = [] if hidden == "none" else sorted(hidden.split("+"))
            found = sorted(result.effects) == expected
            correct += found
            with_verdict += found and result.verdict == ("explained" if expected else "none")
        print(
            f"| {hidden} | {seed} | {result.verdict} | {', '.join(result.effects) or '-'} | "
            f"{result.gap_before:.4g} | {result.gap_after:.4g} | {result.floor.total:.3g} | "
            f"{v_before:.4g} | {v_after:.4g} | {seconds:.0f} |",
            flush=True,
        )
    print(f"\n{correct} of {len(cases)} correct; {with_verdict} with the verdict as well")


if __name__ == "__main__":
    main()
