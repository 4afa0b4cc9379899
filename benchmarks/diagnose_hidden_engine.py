"""Why a hidden engine in contact is not found: the scheme at the model step, not the starts.

    python benchmarks/diagnose_hidden_engine.py

For the hidden engine of ``tests/test_discover.py`` (fraction 0.2, mount 3e5 N/m and 2e3 N s/m,
gap 0.12 m, contact 3e6 N/m, on the paper's car at 15.5, 32.4 and 48.3 km/h) it prints Etot
(Eq. 8) of the library's ``second_mass`` at the synthesiser's own values, converted to its
parameters per unit engine mass, against the exact continuous truth of
:func:`lpm.synth.simulate_truth` on the model grid (no noise, no filter, no integration), with
RK4 and with the paper's forward Euler at 1.25 ms; then Ipopt (300 iterations a width, the two
narrower widths) from those values with forward Euler, and the same for the paper's model on its
own clean truth; last, the same from the synthesiser's values on the recorded series of the
test (written by :func:`lpm.synth.write_virtual_test` with the test's seeds, preprocessed, with
the identification's bounds and the paper's Cest). A diagnosis, not a fit: the synthesiser's
values are a start here only to show which basin holds.

First it prints what the recording pipeline does to the paper's car at 48.3 km/h (no noise):
E (Eq. 9, at the export's 8 kHz over 0.2 s) of the exact acceleration integrated by forward
Euler and by the trapezoidal rule, and of the J211-filtered one integrated by the trapezoidal
rule (quiet before impact, cropped at t = 0 as preprocessing does), against the exact crush.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from lpm.fit.identify import identify
from lpm.fit.local_stage import LocalOptions, LocalSolver
from lpm.fit.objective import Measurement
from lpm.fit.problem import IdentificationProblem
from lpm.model.effects import EFFECTS
from lpm.model.vehicle import paper_model
from lpm.signal.filters import cfc_filter
from lpm.signal.preprocess import integrate_trapezoid
from lpm.synth import SecondMass, VirtualTestSpec, simulate_truth, write_virtual_test

SPEEDS_KMH = (15.5, 32.4, 48.3)
ENGINE = SecondMass(mass_fraction=0.2, mount_stiffness_npm=3e5, gap_m=0.12)
DURATION_S = 0.16
WIDTHS_M = (3e-3, 3e-4)


def per_unit_engine_mass(engine: SecondMass, mass_kg: float) -> dict[str, float]:
    """The synthesiser's engine as the library's parameters (natural frequencies, ratio)."""
    engine_kg = engine.mass_fraction * mass_kg
    mount_w = math.sqrt(engine.mount_stiffness_npm / engine_kg)
    return {
        "engine_fraction": engine.mass_fraction,
        "mount_frequency_hz": mount_w / (2 * math.pi),
        "mount_damping_ratio": engine.mount_damping_nspm / (2 * engine_kg * mount_w),
        "gap_m": engine.gap_m,
        "contact_frequency_hz": math.sqrt(engine.contact_stiffness_npm / engine_kg) / (2 * math.pi),
    }


def exact_truth(model, hidden: dict) -> list[Measurement]:
    """The continuous truth's displacement on the model grid, per speed."""
    grid = np.arange(round(DURATION_S / model.dt_s) + 1) * model.dt_s
    found = []
    for speed in SPEEDS_KMH:
        truth = simulate_truth(VirtualTestSpec(paper_model(), speed, **hidden))
        x = np.interp(grid, truth["time_s"], truth["displacement_m"])
        found.append(Measurement(f"{speed:g} km/h", speed, x))
    return found


def report(label: str, model, measurements: list[Measurement], problem=None) -> None:
    """Etot at the truth with both schemes, and forward Euler refitted from it (``problem``:
    bounds and fixed parameters, default the model's own)."""
    problem = problem or IdentificationProblem(model, measurements)
    for integrator in ("rk4", "euler"):
        scheme = replace(problem, template=replace(model, integrator=integrator))
        total = scheme.total_error(scheme.template.values)[0]
        print(f"{label}, {integrator} at 1.25 ms, at the truth: Etot {total:.3g}")
    run = LocalSolver(problem, LocalOptions(max_iter=300)).solve(model.values, WIDTHS_M)
    effect = dict(zip(model.parameter_names[18:], np.round(run.values[18:], 3), strict=True))
    print(f"{label}, euler refitted from the truth: Etot {run.objective:.3g} {effect or ''}")


def forward_euler(acceleration_mps2: np.ndarray, dt_s: float, impact_speed_mps: float):
    """The paper's integration: v[i+1] = v[i] + dt a[i], x[i+1] = x[i] + dt v[i]."""
    a = np.asarray(acceleration_mps2)
    velocity = impact_speed_mps + dt_s * np.concatenate([[0.0], np.cumsum(a[:-1])])
    return velocity, dt_s * np.concatenate([[0.0], np.cumsum(velocity[:-1])])


def pipeline_errors(speed_kmh: float = 48.3, rate_hz: float = 8000.0) -> None:
    """E of the integration schemes and of the filter against the exact crush (no noise)."""
    truth = simulate_truth(VirtualTestSpec(paper_model(), speed_kmh))
    dt = 1.0 / rate_hz
    grid = np.arange(0.0, 0.2, dt)
    exact = np.interp(grid, truth["time_s"], truth["displacement_m"])
    acceleration = np.interp(grid, truth["time_s"], truth["acceleration_mps2"])
    before = round(0.02 * rate_hz)
    filtered = cfc_filter(np.concatenate([np.zeros(before), acceleration]), dt, 180)[before:]
    peak = int(np.argmax(exact))
    for label, (integrate, signal) in {
        "forward Euler": (forward_euler, acceleration),
        "trapezoidal rule": (integrate_trapezoid, acceleration),
        "J211 filter, trapezoidal rule": (integrate_trapezoid, filtered),
    }.items():
        x = integrate(signal, dt, speed_kmh / 3.6)[1]
        print(
            f"recording at {speed_kmh:g} km/h, {label}: E {np.mean((x - exact) ** 2) * 1e3:.3g}, "
            f"{(x[peak] - exact[peak]) * 1e3:+.2f} mm at the maximum crush"
        )


def main() -> None:
    """Print the diagnosis."""
    pipeline_errors()
    base = paper_model()
    engine = base.with_effects(
        (EFFECTS["second_mass"],), per_unit_engine_mass(ENGINE, base.mass_kg)
    )
    report("engine", engine, exact_truth(engine, {"second_mass": ENGINE}))
    report("paper's model", base, exact_truth(base, {}))
    with tempfile.TemporaryDirectory() as root:
        paths = [
            str(
                write_virtual_test(
                    VirtualTestSpec(base, speed, second_mass=ENGINE),
                    Path(root) / f"t{speed}",
                    seed=7 + int(speed * 10),
                )
            )
            for speed in SPEEDS_KMH
        ]
        problem = identify(paths, seed=0, stage="local", integrator="euler").problem
    recorded = replace(
        problem.template.with_effects(engine.effects, engine.effect_parameters),
        theta=base.theta,
        cest=base.cest,
    )
    template = replace(problem, template=recorded)
    report("engine, recorded series", recorded, problem.measurements, template)


if __name__ == "__main__":
    main()
