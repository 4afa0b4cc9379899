"""How often the 95 % band of ``lpm predict`` covers a crash it was not identified from.

    python benchmarks/bench_coverage.py [--family development|held-out|held-out-2|held-out-3|
                                                  held-out-4|extrapolation-dev|
                                                  extrapolation-dev-sublinear|held-out-5|
                                                  held-out-5-sublinear]
                                        [--series 24] [--noise integrated|ar1|white]
                                        [--figure docs/img/x.png] [--cases]

For each series, a random in-family vehicle (the paper's values times U(1 - s, 1 + s), kept
inside the Table 1 bounds, spring kept non-decreasing) is crashed at three identification speeds
and at one held-out speed, as virtual EV5 exports with the default sensor noise and ringing; the
model is identified from the three (60 epochs, one extra start) and its metrics predicted at the
held-out speed with their bands, estimated from the three identification tests. Two families,
fixed before the band's rule was changed: ``development`` (generator seed 0, s = 0.2,
15.5/32.4/48.3 km/h, held out 29.9 km/h; the rule was chosen on it) and ``held-out`` (seed
20261215, s = 0.25, 20/40/56 km/h, held out 35 km/h; run once, with the final rule). Its
model's scaling passes through 20/40/56 km/h, the synthesiser's vehicles' through the paper's
15.5/32.4/48.3 km/h, so it is not in the model's family; ``held-out-2`` (seed 31415, s = 0.25,
the paper's speeds, held out 40 km/h) is, and was added after that run, the rule unchanged.
The band's step-error term was then chosen on ``development`` (``held-out-2`` looked at too),
and ``held-out-3`` (seed 27182818, s = 0.25, the paper's speeds, held out 24 km/h) defined in
``benchmarks/PREREGISTERED.md`` before it was run once. The band's Cest term and misfit floor
were chosen on ``development`` and ``held-out-2`` (both looked at), and ``held-out-4`` (seed
16180339, s = 0.3, 20/36/52 km/h with the true vehicles' scaling passing through them, held
out 44 km/h) defined in ``benchmarks/PREREGISTERED.md`` before it was run once. The
extrapolation families (issue 16) predict each series at two held-out speeds, below the lowest
and above the highest identification speed: ``extrapolation-dev`` (seed 7, in-family, 25/40/56
km/h with the true scaling through them, held out 12 and 70 km/h) and
``extrapolation-dev-sublinear`` (seed 8: the true scaling a power of v0 at every speed, a car
whose crush grows less than linearly) are development data; ``held-out-5`` and
``held-out-5-sublinear`` are defined in ``benchmarks/PREREGISTERED.md``. With several held-out
speeds the table is printed for all, for each speed, and for each speed with the band of the
rule before the extrapolation terms.
Counted per metric: whether the band holds the held-out crash's measured metric
(preprocessed as ``lpm preprocess`` does) and the true vehicle's noise-free metric, and the
band's half length relative to the prediction. Prints a Markdown table; with ``--figure``
writes the standardised errors, (measured - predicted) over the band's extent on that side,
per series. About 20 s a series. ``--cases`` runs instead two cases of an outside tester's
(:func:`outside_cases`): a heavy stiff vehicle and a half-sine CSV series.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from lpm.analysis.predict import Prediction, misfits, predict
from lpm.fit.identify import IdentificationResult, identify
from lpm.io.reader import ReadOptions, read_test
from lpm.model.parameters import (
    LOWER_BOUNDS,
    PAPER_SCALING_SPEEDS_KMH,
    PAPER_VALUES,
    UPPER_BOUNDS,
)
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel
from lpm.signal.metrics import METRIC_NAMES, PulseMetrics, pulse_metrics
from lpm.signal.preprocess import preprocess
from lpm.synth import VirtualTestSpec, write_virtual_test
from lpm.units import STANDARD_GRAVITY


@dataclass(frozen=True)
class Family:
    """Which vehicles and crashes a study draws.

    ``held_out_kmh`` is one speed, or several (each series' held-out crash at each).
    ``scaling_powers``: None for the true vehicles' piecewise-linear speed scaling through
    ``truth_scaling_kmh``; else the ranges (damper, spring) of exponents p drawn per vehicle
    for a scaling S(v0) = S(v_mid) (v0 / v_mid)^p at every speed (v_mid the middle
    identification speed): a car stiffening with speed, whose crush grows less than linearly.
    """

    seed: int
    spread: float
    speeds_kmh: tuple[float, float, float]
    held_out_kmh: float | tuple[float, ...]
    truth_scaling_kmh: tuple[float, float, float] = PAPER_SCALING_SPEEDS_KMH
    scaling_powers: tuple[tuple[float, float], tuple[float, float]] | None = None

    @property
    def held_out_speeds_kmh(self) -> tuple[float, ...]:
        """The held-out speeds as a tuple."""
        held = self.held_out_kmh
        return tuple(held) if isinstance(held, tuple) else (held,)


FAMILIES = {
    "development": Family(0, 0.2, (15.5, 32.4, 48.3), 29.9),
    "held-out": Family(20261215, 0.25, (20.0, 40.0, 56.0), 35.0),
    "held-out-2": Family(31415, 0.25, (15.5, 32.4, 48.3), 40.0),
    "held-out-3": Family(27182818, 0.25, (15.5, 32.4, 48.3), 24.0),
    "held-out-4": Family(16180339, 0.3, (20.0, 36.0, 52.0), 44.0, (20.0, 36.0, 52.0)),
    # extrapolation in speed (issue 16): development, then the held-out pair (PREREGISTERED.md)
    "extrapolation-dev": Family(7, 0.25, (25.0, 40.0, 56.0), (12.0, 70.0), (25.0, 40.0, 56.0)),
    "extrapolation-dev-sublinear": Family(
        8, 0.25, (25.0, 40.0, 56.0), (12.0, 70.0), scaling_powers=((0.2, 1.0), (0.6, 1.4))
    ),
    "held-out-5": Family(57721566, 0.25, (30.0, 42.0, 54.0), (15.0, 70.0), (30.0, 42.0, 54.0)),
    "held-out-5-sublinear": Family(
        66260701, 0.25, (30.0, 42.0, 54.0), (15.0, 70.0), scaling_powers=((0.2, 1.0), (0.6, 1.4))
    ),
}
STUDIED = tuple(name for name in METRIC_NAMES if name != "impact_speed_kmh")


@dataclass
class Coverage:
    """Per metric and held-out crash (series times held-out speeds): prediction, its band's
    ends, held-out and true values; and each crash's speed."""

    predicted: dict[str, np.ndarray]
    low: dict[str, np.ndarray]
    high: dict[str, np.ndarray]
    measured: dict[str, np.ndarray]
    true: dict[str, np.ndarray]
    impact_speed_kmh: np.ndarray

    def at_speed(self, speed_kmh: float) -> Coverage:
        """The crashes at one held-out speed."""
        keep = self.impact_speed_kmh == speed_kmh
        tables = ("predicted", "low", "high", "measured", "true")
        return Coverage(
            *({name: v[keep] for name, v in getattr(self, key).items()} for key in tables),
            self.impact_speed_kmh[keep],
        )

    def rate(self, name: str, against: str = "measured") -> float:
        """Share of series whose band holds the held-out (or true) value."""
        value = getattr(self, against)[name]
        return float(np.mean((self.low[name] <= value) & (value <= self.high[name])))

    def relative_width(self, name: str) -> float:
        """Median half width (half the band's length) over |prediction|."""
        half = (self.high[name] - self.low[name]) / 2
        return float(np.median(half / np.abs(self.predicted[name])))

    def standardised_error(self, name: str) -> np.ndarray:
        """(held-out - prediction) over the band's extent on that side: the band is [-1, 1]."""
        error = self.measured[name] - self.predicted[name]
        above, below = self.high[name] - self.predicted[name], self.predicted[name] - self.low[name]
        side = np.where(error >= 0, above, below)
        return error / side

    def median_normalised_error(self, name: str) -> float:
        """Median |held-out - prediction| over the band's extent on that side (0.34 for a
        calibrated normal band)."""
        return float(np.median(np.abs(self.standardised_error(name))))

    def pooled_rate(self, names: tuple[str, ...], against: str = "measured") -> float:
        """Share over every series and the given metrics."""
        return float(np.mean([self.rate(name, against) for name in names]))


def in_family_vehicle(
    rng: np.random.Generator,
    spread: float = 0.2,
    scaling_speeds_kmh: tuple[float, float, float] = PAPER_SCALING_SPEEDS_KMH,
) -> VehicleModel:
    """The paper's vehicle with every parameter scaled by U(1 - spread, 1 + spread), inside
    Table 1, its speed scaling passing through ``scaling_speeds_kmh``."""
    theta = PAPER_VALUES * rng.uniform(1 - spread, 1 + spread, PAPER_VALUES.size)
    theta = np.clip(theta, LOWER_BOUNDS, 0.98 * UPPER_BOUNDS)
    theta[0:4] = np.sort(theta[0:4])
    theta[8:10] = np.sort(theta[8:10])
    theta[10:12] = np.sort(theta[10:12])
    return VehicleModel(theta=theta, scaling_speeds_kmh=scaling_speeds_kmh, name="truth")


def truth_at(truth: VehicleModel, family: Family, powers: np.ndarray, speed_kmh: float):
    """The true vehicle of a family as it crashes at ``speed_kmh``: itself, or with a
    ``scaling_powers`` family its scaling (damper, spring) at the middle identification speed
    times (v0 / v_mid)^p at every knot (so at ``speed_kmh``)."""
    if family.scaling_powers is None:
        return truth
    middle = family.speeds_kmh[1]
    theta = truth.theta.copy()
    for group, power in zip((slice(12, 15), slice(15, 18)), powers, strict=True):
        theta[group] = truth.theta[group][1] * (speed_kmh / middle) ** power
    return truth.with_theta(theta)


@dataclass
class SeriesFit:
    """One series of a study: the identified model, its identification tests (as ``predict``
    takes them: the displacements and the measured metrics) and the held-out crashes, one per
    held-out speed (measured, and the true vehicle's noise-free metrics)."""

    model: VehicleModel
    measured: list[tuple[str, float, np.ndarray]]
    measured_metrics: list[PulseMetrics]
    held_out: list[PulseMetrics]
    true: list[PulseMetrics]


def series_fits(
    n_series: int, family: Family = FAMILIES["development"], epochs: int = 60
) -> list[SeriesFit]:
    """Draw ``n_series`` random vehicles of a family (one generator from its seed), crash each
    virtually and identify it from its three identification tests."""
    rng = np.random.default_rng(family.seed)
    fits = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(n_series):
            truth = in_family_vehicle(rng, family.spread, family.truth_scaling_kmh)
            powers = (
                np.array([rng.uniform(*bounds) for bounds in family.scaling_powers])
                if family.scaling_powers is not None
                else np.zeros(2)
            )
            series_seed = int(rng.integers(2**31))
            held = family.held_out_speeds_kmh
            paths = [
                str(
                    write_virtual_test(
                        VirtualTestSpec(truth_at(truth, family, powers, speed), speed),
                        Path(tmp) / f"s{k}_{speed}",
                        seed=series_seed + i,
                    )
                )
                for i, speed in enumerate((*family.speeds_kmh, *held))
            ]
            result = identify(paths[:3], seed=series_seed, epochs=epochs, starts=1)
            true = [
                pulse_metrics(simulate(truth_at(truth, family, powers, speed), speed))
                for speed in held
            ]
            fits.append(fit_of(result, paths[3:], true))
    return fits


def fit_of(
    result: IdentificationResult, held_out_paths: list[str], true: list[PulseMetrics]
) -> SeriesFit:
    """A series from its identification and the paths of its held-out crashes (in the order
    of ``true``)."""
    return SeriesFit(
        result.model,
        result.measured(),
        [pulse_metrics(d.done.native) for d in result.identification],
        [
            pulse_metrics(preprocess(read_test(path, ReadOptions())).native)
            for path in held_out_paths
        ],
        true,
    )


def without_extrapolation(prediction: Prediction, fit: SeriesFit) -> Prediction:
    """The prediction with the band of the rule before issue 16's extrapolation terms: no
    ``extrapolation_error``, and the misfit floor the largest |measured - model| at every
    speed."""
    tested = misfits(fit.model, fit.measured, fit.measured_metrics)
    return replace(
        prediction,
        extrapolation_error=dict.fromkeys(METRIC_NAMES, (0.0, 0.0)),
        misfit={
            name: max((g for t in tested if np.isfinite(g := t.gap[name])), default=0.0)
            for name in METRIC_NAMES
        },
    )


def coverage_of(
    fits: list[SeriesFit],
    held_out_kmh: tuple[float, ...],
    noise: str = "integrated",
    extrapolation: bool = True,
) -> Coverage:
    """Predict each series' metrics at the held-out speeds with their bands (estimated from
    its identification tests; ``noise`` is the covariance estimate of
    :func:`lpm.analysis.predict.predict`; without ``extrapolation``, the band of the rule
    before the extrapolation terms, :func:`without_extrapolation`) and collect them."""
    rows: dict[str, dict[str, list[float]]] = {
        key: {name: [] for name in STUDIED}
        for key in ("predicted", "low", "high", "measured", "true")
    }
    at = []
    for fit in fits:
        predictions = predict(
            fit.model,
            list(held_out_kmh),
            fit.measured,
            noise=noise,
            measured_metrics=fit.measured_metrics,
        ).predictions
        for prediction, measured, truth in zip(predictions, fit.held_out, fit.true, strict=True):
            if not extrapolation:
                prediction = without_extrapolation(prediction, fit)
            at.append(prediction.impact_speed_kmh)
            for name in STUDIED:
                rows["predicted"][name].append(getattr(prediction.metrics, name))
                rows["low"][name].append(prediction.low(name))
                rows["high"][name].append(prediction.high(name))
                rows["measured"][name].append(getattr(measured, name))
                rows["true"][name].append(getattr(truth, name))
    arrays = {
        key: {name: np.array(values) for name, values in table.items()}
        for key, table in rows.items()
    }
    return Coverage(**arrays, impact_speed_kmh=np.array(at))


def coverage_study(
    n_series: int,
    family: Family = FAMILIES["development"],
    epochs: int = 60,
    noise: str = "integrated",
) -> Coverage:
    """Run the study on ``n_series`` random vehicles of a family (:func:`series_fits`, then
    :func:`coverage_of`)."""
    return coverage_of(series_fits(n_series, family, epochs), family.held_out_speeds_kmh, noise)


def outside_cases(epochs: int = 60) -> dict[str, tuple[SeriesFit, float]]:
    """Two crash series from an outside tester's, identified at 25/40/56 km/h and predicted at
    48 km/h: a heavy stiff vehicle (2300 kg, the paper's springs times 2.5 and dampers times
    1.5; virtual EV5 exports, its scaling through the paper's speeds: not the model's family)
    and a noise-free half-sine CSV pulse (80 ms at every speed, 1500 kg: a shape outside the
    model's family, with no rebound). Each with the speed it is predicted at."""
    theta = PAPER_VALUES.copy()
    theta[0:4] *= 2.5
    theta[4:8] *= 1.5
    heavy = VehicleModel(theta=theta, mass_kg=2300.0, name="heavy")
    speeds = (25.0, 40.0, 56.0, 48.0)
    options = ReadOptions(assume_barrier=True)
    cases = {}
    with tempfile.TemporaryDirectory() as tmp:
        paths = [
            str(write_virtual_test(VirtualTestSpec(heavy, v), Path(tmp) / f"heavy_{v:g}", seed=i))
            for i, v in enumerate(speeds, start=1)
        ]
        cases["heavy stiff vehicle"] = paths, [pulse_metrics(simulate(heavy, speeds[3]))]
        paths = []
        period_s, rate_hz = 0.08, 10_000.0
        t = np.arange(-0.02, 0.2, 1 / rate_hz)
        for v in speeds:
            peak = v / 3.6 * np.pi / (2 * period_s)  # takes v to 0 in the period
            inside = (t >= 0) & (t <= period_s)
            a_g = np.where(inside, -peak * np.sin(np.pi * t / period_s), 0.0) / STANDARD_GRAVITY
            path = Path(tmp) / f"half_sine_{v:g}.csv"
            pd.DataFrame({"time [s]": t, "acceleration [g]": a_g}).to_csv(path, index=False)
            path.with_suffix(".json").write_text(
                json.dumps({"impact_speed_kmh": v, "mass_kg": 1500.0})
            )
            paths.append(str(path))
        half_sine = pulse_metrics(preprocess(read_test(paths[3], ReadOptions())).native)
        cases["half-sine CSV"] = paths, [half_sine]
        fits = {}
        for name, (paths, true) in cases.items():
            result = identify(paths[:3], seed=1, epochs=epochs, starts=1, read_options=options)
            fits[name] = (fit_of(result, paths[3:], true), speeds[3])
    return fits


def plot_coverage(coverage: Coverage, family: Family, path: Path) -> None:
    """Standardised errors of every series and metric, the band being [-1, 1]."""
    from lpm.reports.plots import plt, save_figure

    fig, ax = plt.subplots(figsize=(10, 4.5))
    for j, name in enumerate(STUDIED):
        z = coverage.standardised_error(name)
        jitter = np.linspace(-0.25, 0.25, z.size)
        ax.plot(j + jitter, z, "o", ms=4, alpha=0.7)
        ax.text(
            j,
            1.08,
            f"{100 * coverage.rate(name):.0f} %",
            ha="center",
            transform=ax.get_xaxis_transform(),
            fontsize=9,
        )
    ax.axhspan(-1, 1, color="C0", alpha=0.12, label="95 % band")
    ax.set_xticks(range(len(STUDIED)), STUDIED, rotation=20, fontsize=8)
    ax.set_ylabel("(held-out - predicted) / band on that side")
    ax.set_ylim(-4, 4)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(
        f"{coverage.predicted[STUDIED[0]].size} virtual "
        f"{'in-family' if family.scaling_powers is None else 'power-law scaling'} crashes, "
        "held out at "
        f"{'/'.join(f'{v:g}' for v in family.held_out_speeds_kmh)} km/h (coverage above each "
        "metric)",
        pad=30,
        fontsize=11,
    )
    fig.tight_layout()
    save_figure(fig, path)


def print_cases(cases: dict[str, tuple[SeriesFit, float]]) -> None:
    """For each case and metric: the held-out measurement, the prediction, its band and the
    band's Cest term and misfit floor."""
    print("| case | metric | measured | predicted [band] | Cest term | misfit | covered |")
    print("|---|---|---|---|---|---|---|")
    for case, (fit, speed) in cases.items():
        p = predict(
            fit.model, [speed], fit.measured, measured_metrics=fit.measured_metrics
        ).predictions[0]
        for name in STUDIED:
            value, low, high = getattr(fit.held_out[0], name), p.low(name), p.high(name)
            below, above = p.cest_error[name]
            print(
                f"| {case} | {name} | {value:.4g} | {getattr(p.metrics, name):.4g} "
                f"[{low:.4g}, {high:.4g}] | {below:.2g} / +{above:.2g} | {p.misfit[name]:.2g} "
                f"| {'yes' if low <= value <= high else 'no'} |"
            )


def main() -> None:
    """Run the study and print the table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--series", type=int, default=24)
    parser.add_argument("--family", choices=tuple(FAMILIES), default="development")
    parser.add_argument("--noise", choices=("integrated", "ar1", "white"), default="integrated")
    parser.add_argument("--figure", type=Path)
    parser.add_argument("--results", type=Path, help="also write the study as JSON (docs/)")
    parser.add_argument("--cases", action="store_true", help="the outside tester's two cases")
    args = parser.parse_args()
    if args.cases:
        print_cases(outside_cases())
        return
    family = FAMILIES[args.family]
    speeds = family.held_out_speeds_kmh
    fits = series_fits(args.series, family)
    coverage = coverage_of(fits, speeds, args.noise)
    print_table(coverage, "the band")
    if len(speeds) > 1:
        for speed in speeds:
            print_table(coverage.at_speed(speed), f"the band at {speed:g} km/h")
        before = coverage_of(fits, speeds, args.noise, extrapolation=False)
        for speed in speeds:
            print_table(before.at_speed(speed), f"without the extrapolation terms, {speed:g} km/h")
    if args.figure:
        plot_coverage(coverage, family, args.figure)
    if args.results:
        write_results(coverage, args, args.results)


def write_results(coverage: Coverage, args: argparse.Namespace, path: Path) -> None:
    """The study as JSON, what ``docs/figures.py`` draws the validation page's figure from."""
    metrics = {
        name: {
            "standardised_error": [float(z) for z in coverage.standardised_error(name)],
            "coverage": float(coverage.rate(name)),
            "coverage_of_true_value": float(coverage.rate(name, "true")),
            "median_abs_error_over_half_width": float(coverage.median_normalised_error(name)),
            "median_half_width_over_prediction": float(coverage.relative_width(name)),
        }
        for name in STUDIED
    }
    record = {
        "benchmark": "bench_coverage",
        "family": args.family,
        "series": args.series,
        "noise": args.noise,
        "held_out_speeds_kmh": [float(v) for v in FAMILIES[args.family].held_out_speeds_kmh],
        "pooled_coverage": float(coverage.pooled_rate(STUDIED)),
        "metrics": metrics,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")


def print_table(coverage: Coverage, title: str) -> None:
    """Coverage, error and width per metric, and pooled, as a Markdown table."""
    print(f"\n{title} ({coverage.impact_speed_kmh.size} held-out crashes)\n")
    print(
        "| metric | coverage of the held-out crash | median abs. error / half width (0.34) "
        "| coverage of the true value | median half width / prediction |"
    )
    print("|---|---|---|---|---|")
    for name in STUDIED:
        print(
            f"| {name} | {100 * coverage.rate(name):.0f} % | "
            f"{coverage.median_normalised_error(name):.2f} | "
            f"{100 * coverage.rate(name, 'true'):.0f} % | "
            f"{100 * coverage.relative_width(name):.1f} % |"
        )
    print(f"pooled: {100 * coverage.pooled_rate(STUDIED):.0f} %")


if __name__ == "__main__":
    main()
