"""Virtual crashes of a known truth shared by tests: identification problems on noise-free
crashes, and short coarse records that keep discover fast."""

from __future__ import annotations

import numpy as np

from lpm.fit.identify import IdentificationProblem
from lpm.fit.objective import Measurement
from lpm.model.parameters import PAPER_VALUES
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel, paper_model
from lpm.synth import SecondMass, SensorNoise, VirtualTestSpec, write_series, write_virtual_test

SPEEDS_KMH = (15.5, 32.4, 48.3)
# Recorded at 5 kHz for 0.15 s (0.02 s before impact), with the noise and ringing of a
# structural accelerometer: short, coarse records, so that discover runs in a test.
FAST_RECORDING = {
    "sample_rate_hz": 5000.0,
    "record_s": 0.15,
    "noise": SensorNoise(noise_g=0.15, ringing_g=2.0, ringing_hz=700.0),
}


# An engine that meets the barrier within the crushes of 15.5-48.3 km/h (not the library's
# start values: the refits start at the neutral limit and spread from there).
ENGINE = SecondMass(mass_fraction=0.2, mount_stiffness_npm=3e5, gap_m=0.12)


def paper_series(root, speeds_kmh, seed: int = 7, per_speed=None, **hidden) -> dict[float, str]:
    """The paper's car crashed at ``speeds_kmh`` with lpm.synth's default recording, each test
    with its own seed (``seed`` plus ten times its speed), the hidden effects ``hidden`` and a
    speed's own settings from ``per_speed``; the exports by speed."""
    series = {}
    for speed in speeds_kmh:
        spec = VirtualTestSpec(paper_model(), speed, **hidden, **(per_speed or {}).get(speed, {}))
        folder = write_virtual_test(spec, root / f"t{speed}", seed=seed + int(speed * 10))
        series[speed] = str(folder)
    return series


def fast_series(root, speeds_kmh, seed: int, **hidden) -> list[str]:
    """The paper's car crashed at ``speeds_kmh`` with :data:`FAST_RECORDING` and the hidden
    effects ``hidden`` (:func:`lpm.synth.write_series`)."""
    return write_series(root, speeds_kmh, seed, **FAST_RECORDING, **hidden)


def noise_free_problem(
    truth_theta: np.ndarray, start_around: np.ndarray, seed: int
) -> tuple[IdentificationProblem, VehicleModel, np.ndarray]:
    """Three noise-free crashes (15.5, 32.4 and 48.3 km/h, 0.2 s) of an averaged-scheme truth,
    the problem identifying them from the paper's model, the truth, and a start within 5 % of
    ``start_around`` (its spring heights sorted)."""
    truth = VehicleModel(truth_theta, integrator="averaged")
    measurements = [
        Measurement(f"t{s}", s, simulate(truth, s, duration_s=0.2).displacement_m)
        for s in SPEEDS_KMH
    ]
    problem = IdentificationProblem(VehicleModel(PAPER_VALUES, integrator="averaged"), measurements)
    start = start_around * np.random.default_rng(seed).uniform(0.95, 1.05, 18)
    start[0:4] = np.sort(start[0:4])
    return problem, truth, start
