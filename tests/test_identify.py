"""Two-stage identification on virtual tests with a known truth, and its outputs."""

from __future__ import annotations

import dataclasses
import json
import shutil
import signal
from dataclasses import replace

import numpy as np
import pytest

from lpm.analysis.sensitivity import analyse
from lpm.cli import main
from lpm.errors import LpmInputError
from lpm.fit import identify as identify_module
from lpm.fit import local_stage
from lpm.fit.global_stage import run_global
from lpm.fit.identify import (
    IdentificationResult,
    bound_warnings,
    build_problem,
    feasible,
    identify,
    load_tests,
    peak_warnings,
    simulate_like,
    verification_error,
)
from lpm.fit.local_stage import LocalOptions, LocalSolver, default_options, distinct_starts
from lpm.fit.objective import displacement_error
from lpm.fit.recorded import recorded_pulse
from lpm.io.data import DEFAULT_IDENTIFICATION, DEFAULT_VERIFICATION, default_tests
from lpm.io.reader import ReadOptions
from lpm.model.equations import constants_function
from lpm.model.parameters import LOWER_BOUNDS, PAPER_VALUES, PARAMETER_NAMES, UPPER_BOUNDS
from lpm.model.simulate import simulate
from lpm.model.vehicle import VehicleModel, load_model
from lpm.reports.identify import write_outputs
from lpm.signal.preprocess import PreprocessOptions
from lpm.synth import VirtualTestSpec, write_virtual_test

SPEEDS = (15.5, 32.4, 48.3)
VERIFY = 29.9


@pytest.fixture(scope="session")
def truth() -> VehicleModel:
    """An in-family truth inside the Table 1 bounds: the paper's values, perturbed."""
    rng = np.random.default_rng(42)
    theta = PAPER_VALUES * rng.uniform(0.85, 1.15, PAPER_VALUES.size)
    theta = np.clip(theta, LOWER_BOUNDS, 0.98 * UPPER_BOUNDS)
    theta[0:4] = np.sort(theta[0:4])
    return VehicleModel(theta=theta, name="truth")


@pytest.fixture(scope="session")
def series(tmp_path_factory, truth) -> dict[float, str]:
    root = tmp_path_factory.mktemp("family")
    return {
        speed: str(
            write_virtual_test(
                VirtualTestSpec(truth, speed), root / f"t{speed}", seed=int(speed * 10)
            )
        )
        for speed in (*SPEEDS, VERIFY)
    }


@pytest.fixture(scope="session")
def fitted(series):
    return identify([series[s] for s in SPEEDS], [series[VERIFY]], seed=3)


def _truth_error(truth: VehicleModel, data) -> float:
    measured = data.done.pulse.displacement_m
    simulated = simulate(
        truth, data.done.test.impact_speed_kmh, duration_s=(measured.size - 1) * truth.dt_s
    )
    return displacement_error(simulated.displacement_m, measured)


def test_two_stage_reaches_the_noise_floor(fitted, truth):
    truth_total = sum(_truth_error(truth, data) for data in fitted.identification)
    fit_total = float(np.sum(fitted.per_test_errors()))
    assert fit_total <= 1.5 * truth_total
    assert fitted.chosen_stage == "local"
    assert fit_total < fitted.global_result.objective


def test_two_stage_predicts_the_verification_test(fitted, truth):
    data = fitted.verification[0]
    assert verification_error(fitted.model, data) <= 1.5 * _truth_error(truth, data)


def test_constraints_hold_at_the_answer(fitted):
    theta = dict(zip(PARAMETER_NAMES, fitted.model.theta, strict=True))
    for lower, upper in fitted.problem.physics:
        assert theta[lower] <= theta[upper] + 1e-9 * max(1.0, abs(theta[upper]))
    assert np.all(fitted.model.theta >= fitted.problem.lower)
    assert np.all(fitted.model.theta <= fitted.problem.upper)
    assert theta["p2_s"] >= theta["p1_s"] and theta["p4_s"] >= theta["p3_s"]


def test_same_seed_same_result(series):
    paths = [series[s] for s in SPEEDS]
    a = identify(paths, seed=5, epochs=15, starts=0)
    b = identify(paths, seed=5, epochs=15, starts=0)
    c = identify(paths, seed=6, epochs=15, starts=0, stage="global")
    assert np.array_equal(a.model.theta, b.model.theta)
    assert not np.array_equal(a.global_result.values, c.global_result.values)


def test_a_failed_refinement_never_replaces_the_global_answer(series, monkeypatch):
    def broken(self, values, eps):
        r, jac = original(self, values, eps)
        return np.full_like(r, np.nan), jac

    original = local_stage.Residuals.__call__
    monkeypatch.setattr(local_stage.Residuals, "__call__", broken)
    monkeypatch.setattr(
        local_stage.Residuals, "residuals", lambda self, values, eps: np.full(10, np.nan)
    )
    result = identify([series[s] for s in SPEEDS], seed=1, epochs=20, starts=1)
    assert result.chosen_stage == "global"
    assert np.array_equal(result.model.theta, result.global_result.values)
    statuses = [s for run in result.local_result.runs for s in run.statuses]
    assert statuses and not any(run.succeeded for run in result.local_result.runs)
    assert any("beat" in note for note in result.notes)
    assert any("every Ipopt solve failed" in warning for warning in result.warnings)


def test_cli_outputs_follow_the_schema(series, tmp_path, capsys):
    out = tmp_path / "out"
    code = main(
        [
            "identify",
            *[series[s] for s in SPEEDS],
            "--verify",
            series[VERIFY],
            "--out",
            str(out),
            "--epochs",
            "30",
            "--starts",
            "1",
            "--seed",
            "2",
        ]
    )
    assert code == 0
    doc = json.loads((out / "result.json").read_text())
    assert list(doc["parameters"]) == list(PARAMETER_NAMES)
    assert set(doc["objective"]) >= {"total", "per_test"}
    per_test = doc["objective"]["per_test"]
    assert [row["impact_speed_kmh"] for row in per_test] == list(SPEEDS)
    assert sum(row["E"] for row in per_test) == pytest.approx(doc["objective"]["total"])
    assert sum(row["share"] for row in per_test) == pytest.approx(1.0)
    assert doc["verification"][0]["impact_speed_kmh"] == VERIFY
    assert [s["name"] for s in doc["stages"]] == ["global", "local"]
    for stage in doc["stages"]:
        assert {"objective", "seconds", "status"} <= set(stage)
    assert doc["stages"][0]["evaluations"] > 0 and doc["stages"][1]["iterations"] > 0
    assert set(doc["cest"]) >= {"a", "b", "c", "r2"} and doc["cest"]["r2"] == pytest.approx(1)
    assert doc["mass_kg"] > 0 and doc["dt_s"] == 1.25e-3 and doc["seed"] == 2
    assert "casadi" in doc["versions"]
    model = load_model(out / "model.json")
    assert model.parameters == doc["parameters"]
    assert model.source_tests == [series[s] for s in SPEEDS]
    report = (out / "report.md").read_text()
    assert "Etot" in report and "k1_s" in report and "Verification" in report
    assert "Pulse metrics, measured against model" in report and "occupant load" in report
    assert "stiffness [kN/m]" in report and "damper at impact c(0) v0 / m" in report
    assert [e["impact_speed_kmh"] for e in doc["engineering"]] == sorted({*SPEEDS, VERIFY})
    metrics = doc["metrics"]
    assert [metrics[n]["role"] for n in metrics] == ["identification"] * 3 + ["verification"]
    for compared in metrics.values():  # the fit reproduces the crushes it was made from
        measured, modelled = compared["measured"], compared["model"]
        assert modelled["max_crush_m"] == pytest.approx(measured["max_crush_m"], rel=0.05)
        assert modelled["impact_speed_kmh"] == pytest.approx(measured["impact_speed_kmh"])
    for name in (
        "fig3_t15.5.png",
        "fig3_t29.9.png",
        "fig2b_characteristics.png",
        "fig2c_scaling.png",
        "barrier_t32.4.png",
    ):
        assert (out / name).stat().st_size > 5000, name
    stdout = capsys.readouterr().out
    assert "Etot" in stdout and "verification" in stdout
    # Edit a value in model.json: lpm simulate follows it.
    data = json.loads((out / "model.json").read_text())
    before = simulate(model, 40.0, duration_s=0.1).summary().max_crush_m
    data["parameters"]["k2_s"] *= 0.5
    (out / "model.json").write_text(json.dumps(data))
    after = simulate(load_model(out / "model.json"), 40.0, duration_s=0.1).summary().max_crush_m
    assert after != before


def test_vehicle_to_vehicle_test_is_refused(nhtsa_dir, tmp_path, capsys):
    code = main(["identify", str(nhtsa_dir / "v07292"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "VTV" in err and "not a rigid-barrier test" in err
    assert not (tmp_path / "o").exists()


def test_single_speed_real_test(nhtsa_dir, tmp_path):
    result = identify([str(nhtsa_dir / "v10146")], seed=0, epochs=60, starts=0)
    assert result.problem.free_names == list(PARAMETER_NAMES[:12])
    assert np.all(result.model.theta[12:] == 1.0)
    assert result.model.cest.c == pytest.approx(0.747, abs=0.002) and result.model.cest.a == 0
    assert float(np.sum(result.per_test_errors())) < 1e-3
    assert any("single impact speed" in note for note in result.notes)
    # What was fixed, and why, travels with the model.
    info = {i.name: i for i in result.model.parameter_info}
    assert not info["h2_k"].free and "single impact speed" in info["h2_k"].why
    assert info["k1_s"].upper == pytest.approx(1e5 * 13.41)
    write_outputs(result, tmp_path)
    report = (tmp_path / "report.md").read_text()
    assert "R^2 = None" not in report and "exp(0 v0)" not in report
    assert "at every speed" in report and "1000 times the mean squared" in report
    loaded = load_model(tmp_path / "model.json")
    assert loaded.parameter_info == result.model.parameter_info
    assert "57.09 km/h only" in loaded.extrapolation_warning(30.0)


def _best_of_its_runs(result) -> float:
    """Etot of an identification, checked to be the best its local stage's usable runs reached
    (they are ranked by Etot plus the weak end prior, hence 0.1 %)."""
    etot = float(np.sum(result.per_test_errors()))
    runs = result.local_result.runs
    ends = [float(result.problem.total_error(run.values)[0]) for run in runs if run.usable]
    assert etot <= 1.001 * min(ends)
    return etot


def test_a_single_real_pulse_gives_the_same_answer_whatever_the_seed(nhtsa_dir):
    """v10146 has several basins (measured: Etot 1.805e-4 and 3.038e-4 among them) and the
    global stage's population converges into one, so from its starts alone seeds 0-4 ended
    68 % apart. With starts spread over the box, seeds 0, 1 and 2 (1 and 2 ended at 3.038e-4)
    reach one answer within 5 %, the best of the runs, and the basins the runs ended in are
    reported."""
    answers = []
    for seed in (0, 1, 2):
        result = identify([str(nhtsa_dir / "v10146")], seed=seed)
        assert any("basins" in w and "the best is kept" in w for w in result.warnings)
        answers.append(_best_of_its_runs(result))
    assert max(answers) <= 1.05 * min(answers), answers


def test_the_real_accent_gives_the_same_answer_whatever_the_seed(accent_csv):
    """NHTSA 7504 (Accent, one 10 kHz crossmember channel, read as exported): seeds 0-4 end
    within 5 % of each other in Etot (measured 2.956e-5 each, 0.002 % apart), each the best of
    its own runs, and the fit is good: its maximum crush within 2 mm of the measured one."""
    options = ReadOptions(impact_speed_kmh=56.2, mass_kg=1330, assume_barrier=True)
    answers = []
    for seed in range(5):
        result = identify([str(accent_csv)], seed=seed, read_options=options)
        (data,) = result.identification
        crush = simulate_like(result.model, data).displacement_m.max()
        assert crush == pytest.approx(data.done.pulse.displacement_m.max(), abs=2e-3)
        answers.append(_best_of_its_runs(result))
    assert max(answers) <= 1.05 * min(answers), answers


@pytest.mark.slow
@pytest.mark.parametrize("seed", [11, 12, 13])
def test_noise_floor_on_random_in_family_vehicles(tmp_path, seed):
    rng = np.random.default_rng(seed)
    theta = PAPER_VALUES * rng.uniform(0.8, 1.2, PAPER_VALUES.size)
    theta = np.clip(theta, LOWER_BOUNDS, 0.98 * UPPER_BOUNDS)
    theta[0:4] = np.sort(theta[0:4])
    model = VehicleModel(theta=theta, name="truth")
    paths = [
        str(write_virtual_test(VirtualTestSpec(model, s), tmp_path / f"t{s}", seed=seed))
        for s in SPEEDS
    ]
    result = identify(paths, seed=seed)
    truth_total = sum(_truth_error(model, data) for data in result.identification)
    assert float(np.sum(result.per_test_errors())) <= 1.5 * truth_total


def test_starts_solved_in_threads_are_the_runs_of_one_thread(series):
    """Each thread has a solver of its own: the runs, and so the answer, do not depend on how
    many threads solved them, nor on the order in which they finished."""
    paths = [series[s] for s in SPEEDS]
    found = {
        threads: identify(
            paths,
            seed=2,
            epochs=5,
            starts=2,
            local_options=replace(default_options("averaged"), threads=threads),
        ).local_result.runs
        for threads in (1, 2)
    }
    assert len(found[1]) == len(found[2]) == 4  # three starts and the restart
    for alone, threaded in zip(found[1], found[2], strict=True):
        assert np.array_equal(alone.values, threaded.values)
        assert alone.objective == threaded.objective
        assert (alone.statuses, alone.iterations) == (threaded.statuses, threaded.iterations)


@pytest.mark.parametrize("threads", [1, 2])
def test_ctrl_c_inside_an_ipopt_solve_stops_the_identification(series, monkeypatch, threads):
    """Ipopt turns an exception in a callback into a failed step and carries on; the local
    stage must re-raise a Ctrl-C instead of counting it as a failed run, and stop the solve of
    every thread."""
    original = local_stage.Residuals.__call__
    calls = []

    def interrupted(self, values, eps):
        calls.append(eps)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return original(self, values, eps)

    monkeypatch.setattr(local_stage.Residuals, "__call__", interrupted)
    options = replace(default_options("averaged"), threads=threads)
    with pytest.raises(KeyboardInterrupt):
        identify([series[s] for s in SPEEDS], seed=1, epochs=5, starts=1, local_options=options)
    # Stopped at once: no further evaluation, no further start (another thread may have had
    # one evaluation under way).
    assert 3 <= len(calls) <= 3 + threads - 1


def test_ctrl_c_while_a_solver_is_built_is_not_lost(fitted, monkeypatch):
    """SIGINT while CasADi builds the NLP (inside a callback's method it calls) is held until
    the solver is built, then raised; the next solver is built and solves as if nothing had
    happened."""
    original = local_stage._Callback.get_n_in
    sent = []

    def signalled(self):  # CasADi asks while it builds the callbacks
        if not sent:
            sent.append(1)
            signal.raise_signal(signal.SIGINT)
        return original(self)

    monkeypatch.setattr(local_stage._Callback, "get_n_in", signalled)
    with pytest.raises(KeyboardInterrupt):
        LocalSolver(fitted.problem)
    monkeypatch.setattr(local_stage._Callback, "get_n_in", original)
    run = LocalSolver(fitted.problem).solve(fitted.model.values)
    assert run.usable and run.objective <= fitted.local_result.best.objective * (1 + 1e-6)


def test_ctrl_c_after_the_last_evaluation_of_threaded_solves_is_not_lost(fitted, monkeypatch):
    """SIGINT that lands once every thread's solves have evaluated for the last time (here:
    as each solve returns) still stops the stage."""
    original = local_stage.LocalSolver.solve

    def signalled(self, start, smoothing_steps_m=None):
        run = original(self, start, smoothing_steps_m)
        signal.raise_signal(signal.SIGINT)
        return run

    monkeypatch.setattr(local_stage.LocalSolver, "solve", signalled)
    starts = [fitted.global_result.values, fitted.model.values]
    options = replace(default_options("averaged"), threads=2, restart_best=False)
    with pytest.raises(KeyboardInterrupt):
        local_stage.run_local(fitted.problem, starts, options)


def test_global_stage_penalises_every_local_constraint(fitted):
    global_best = fitted.global_result.values
    assert np.all(fitted.problem.violations(global_best, fitted.problem.physics) <= 1e-9)
    assert fitted.stage_choice["global"]["feasible"]
    assert fitted.stage_choice["local"]["used"] and not fitted.stage_choice["global"]["used"]


def test_an_infeasible_stage1_best_is_refused_and_never_beats_a_feasible_point(series, monkeypatch):
    """Stage 1's best breaks the non-decreasing spring: it is refused with a warning, and the
    answer is no worse than any feasible point stage 1 handed on."""
    paths = [series[s] for s in SPEEDS]
    seen = {}

    def infeasible_best(problem, **kwargs):
        found = run_global(problem, **kwargs)
        broken = found.values.copy()
        broken[0] = 1.5 * broken[1]  # k1_s > k2_s
        population = np.vstack([broken, found.population])
        seen["problem"], seen["population"] = problem, population
        return replace(
            found,
            values=broken,
            objective=float(problem.total_error(broken)[0]),
            population=population,
        )

    monkeypatch.setattr(identify_module, "run_global", infeasible_best)
    result = identify(paths, seed=4, epochs=20, starts=2)
    problem = seen["problem"]
    assert not feasible(problem, seen["population"][0])
    choice = result.stage_choice["global"]
    assert not choice["feasible"] and not choice["used"]
    assert any("global stage's best point" in w and "refused" in w for w in result.warnings)
    answer = float(np.sum(result.per_test_errors()))
    handed_on = distinct_starts(seen["population"], 3)
    feasible_errors = [float(problem.total_error(v)[0]) for v in handed_on if feasible(problem, v)]
    assert feasible_errors and answer <= min(feasible_errors)
    assert feasible(problem, result.model.values)


def test_the_local_stage_never_ends_worse_than_its_start(fitted, truth):
    """From the truth, one iteration at the widest smoothing width only would end worse on
    the exact model: the start is kept."""
    problem = fitted.problem
    start = problem.full(problem.template.with_theta(truth.theta).values[problem.free])[0]
    solver = LocalSolver(problem, LocalOptions(smoothing_steps_m=(3e-2,), max_iter=1))
    run = solver.solve(start)
    moved = solver.evaluator.full(solver.to_unit(start))
    assert run.kept_start and run.objective == problem.total_error(moved)[0]
    assert run.objective <= run.start_objective


def test_refining_the_answer_is_a_fixed_point(fitted, series, tmp_path, capsys):
    """``lpm identify --stage local --start model.json`` from the answer improves Etot by at
    most 0.1 %."""
    fitted.model.save(tmp_path / "model.json")
    out = tmp_path / "refined"
    paths = [series[s] for s in SPEEDS]
    code = main(
        [
            "identify",
            *paths,
            "--stage",
            "local",
            "--start",
            str(tmp_path / "model.json"),
            "--out",
            str(out),
        ]
    )
    assert code == 0
    doc = json.loads((out / "result.json").read_text())
    before = float(np.sum(fitted.per_test_errors()))
    assert before * (1 - 1e-3) <= doc["objective"]["total"] <= before
    local = doc["stages"][0]
    assert local["name"] == "local" and {"converged", "optimality"} <= set(local)
    assert "warnings" in doc and any("did not converge" in w for w in doc["warnings"]) == (
        not local["converged"]
    )
    assert (
        main(
            [
                "identify",
                *paths,
                "--start",
                str(tmp_path / "model.json"),
                "--out",
                str(tmp_path / "x"),
            ]
        )
        == 2
    )
    assert "--stage local" in capsys.readouterr().err


def test_most_ipopt_solves_converge(fitted):
    """With the averaged scheme (the default) the objective is continuously differentiable
    and the solves meet Ipopt's strict tolerance (with the paper's Euler none did)."""
    assert fitted.model.integrator == "averaged"
    runs = fitted.local_result.runs
    assert sum(run.converged for run in runs) >= 0.9 * len(runs)


def test_two_speeds_follow_the_stated_rule(series):
    """Two identification speeds: the scaling is linear between them and flat outside, and a
    warning says so."""
    result = identify([series[15.5], series[48.3]], [series[VERIFY]], seed=0, epochs=60)
    assert any("two identification speeds" in w for w in result.warnings)
    model = result.model

    def heights(speed):
        q = constants_function("smooth")(
            model.theta, speed, model.cest.as_array(), np.array(model.scaling_speeds_kmh)
        )
        return np.asarray(q).ravel()[:8]

    share = (VERIFY - 15.5) / (48.3 - 15.5)
    expected = heights(15.5) + share * (heights(48.3) - heights(15.5))
    assert heights(VERIFY) == pytest.approx(expected, rel=1e-12)
    assert heights(60.0) == pytest.approx(heights(48.3), rel=1e-12)
    assert heights(10.0) == pytest.approx(heights(15.5), rel=1e-12)


def test_a_stiff_vehicle_beyond_table1_identifies_to_its_floor(tmp_path):
    """Spring heights three times the paper's: the box from the energy balance holds it, and
    the fit and its prediction of the verification crash reach the truth's own errors;
    Table 1's box does not."""
    theta = PAPER_VALUES.copy()
    theta[0:4] *= 3.0
    stiff = VehicleModel(theta=theta, name="stiff")
    paths = {
        s: str(write_virtual_test(VirtualTestSpec(stiff, s), tmp_path / f"s{s}", seed=int(s)))
        for s in (*SPEEDS, VERIFY)
    }
    result = identify([paths[s] for s in SPEEDS], [paths[VERIFY]], seed=0)
    floor = sum(_truth_error(stiff, data) for data in result.identification)
    assert float(np.sum(result.per_test_errors())) <= 1.5 * floor
    assert result.verification_errors()[0] <= 1.5 * _truth_error(stiff, result.verification[0])
    k4, h2 = PARAMETER_NAMES.index("k4_s"), PARAMETER_NAMES.index("h2_k")
    assert result.problem.upper[k4] * result.problem.upper[h2] > theta[k4] * theta[h2]
    paper = identify([paths[s] for s in SPEEDS], seed=0, bounds="paper")
    assert float(np.sum(paper.per_test_errors())) > 5 * floor
    # Table 1's box holds the spring back, and the answer says which bounds do.
    held_back = [w for w in paper.warnings if "bound" in w]
    assert any(w.startswith(("k4_s", "h3_k", "h2_k")) for w in held_back), paper.warnings
    # The box from the energy balance holds back no upper bound. (k1_s = 39 N/m sits at its
    # physical lower bound 0: measured, 1 % of the range below it Etot falls by 0.05 %.)
    assert not [w for w in result.warnings if "upper bound" in w], result.warnings


def test_a_car_with_flat_speed_scaling_tested_at_other_speeds_identifies_to_its_floor(
    tmp_path,
):
    """Table 1's scaling bounds are the paper car's speeds in m/s (4.3 at 15.5 km/h); a car
    whose stiffness scaling is 6 at every speed, tested at 28.5, 42.8 and 57.1 km/h, needs more
    at its lowest knot. The data box bounds each knot by its own speed in m/s (7.92 at
    28.5 km/h): the fit and its prediction of a 35 km/h crash reach the truth's own errors
    (Table 1's 4.3: Etot 0.44, 2000 times worse)."""
    theta = PAPER_VALUES.copy()
    for name, value in (("h1_k", 6.0), ("h2_k", 6.0), ("h3_k", 6.0)):
        theta[PARAMETER_NAMES.index(name)] = value
    for name in ("h1_d", "h2_d", "h3_d"):
        theta[PARAMETER_NAMES.index(name)] = 1.5
    flat = VehicleModel(theta=theta, name="flat")
    speeds = (28.5, 42.8, 57.1)
    paths = {
        s: str(write_virtual_test(VirtualTestSpec(flat, s), tmp_path / f"t{s}", seed=int(s)))
        for s in (*speeds, 35.0)
    }
    result = identify([paths[s] for s in speeds], [paths[35.0]], seed=0)
    floor = sum(_truth_error(flat, data) for data in result.identification)
    assert float(np.sum(result.per_test_errors())) <= 1.5 * floor
    assert result.verification_errors()[0] <= 1.5 * _truth_error(flat, result.verification[0])
    assert result.problem.upper[PARAMETER_NAMES.index("h1_k")] == pytest.approx(28.5 / 3.6)


def test_the_box_is_decided_by_the_tests_content_not_their_folder(tmp_path):
    """The embedded series copied to another folder gets the same box as in place, and the
    box from its energy balance and speeds fits and predicts its verification crash as well as
    Table 1's (within 5 %): a wider box that fits better and predicts worse is not chosen.
    (Every knot bounded by 13.41: Etot 0.00111, verification E 0.158 against Table 1's
    0.0023.)"""
    copy = tmp_path / "elsewhere"
    shutil.copytree(default_tests(DEFAULT_IDENTIFICATION)[0].parent, copy)
    names = [*DEFAULT_IDENTIFICATION, *DEFAULT_VERIFICATION]
    in_place = [str(p) for p in default_tests(tuple(names))]
    copied = [str(copy / name) for name in names]

    def problem(paths):
        tests = load_tests(paths, PreprocessOptions(), "identification", ReadOptions())
        return build_problem(tests, 1.25e-3)[0]

    here, there = problem(in_place[:3]), problem(copied[:3])
    assert np.array_equal(here.upper, there.upper)
    assert [n for n in here.notes if n.startswith("bounds")] == [
        n for n in there.notes if n.startswith("bounds")
    ]
    found = identify(copied[:3], copied[3:], seed=0)
    paper = identify(in_place[:3], in_place[3:], seed=0, bounds="paper")
    assert float(np.sum(found.per_test_errors())) <= 1.05 * float(np.sum(paper.per_test_errors()))
    assert found.verification_errors()[0] <= 1.05 * paper.verification_errors()[0]


def test_bound_warnings_name_the_parameters_on_a_bound(fitted):
    problem = fitted.problem
    values = 0.5 * (problem.lower + problem.upper)
    names = problem.names
    values[names.index("k3_s")] = problem.upper[names.index("k3_s")]
    values[names.index("c1_s")] = problem.lower[names.index("c1_s")]
    warnings = bound_warnings(problem, values)
    assert len(warnings) == 2
    assert "k3_s" in warnings[0] and "upper" in warnings[0]
    assert "c1_s" in warnings[1] and "lower" in warnings[1]


def test_a_bound_that_holds_the_fit_back_is_named(fitted):
    """Near a bound (within 1 % of the range) a parameter is named when the fit improves
    beyond the bound, and not when the bound is not what holds it there."""
    problem, values = fitted.problem, fitted.model.values
    k2 = problem.names.index("k2_s")
    span = problem.upper[k2] - problem.lower[k2]
    # Away from its fitted value towards the upper bound: beyond the bound the fit is worse.
    pushed = values.copy()
    pushed[k2] = problem.upper[k2] - 0.005 * span
    assert not any(w.startswith("k2_s") for w in bound_warnings(problem, pushed))
    # A box whose upper bound cuts below the fitted value: the bound holds k2 back.
    info = list(problem.template.parameter_info)
    info[k2] = replace(info[k2], upper=values[k2] - 0.006 * span)
    cut = problem.for_model(replace(problem.template, parameter_info=tuple(info)))
    held = values.copy()
    held[k2] = cut.upper[k2] - 0.005 * (cut.upper[k2] - cut.lower[k2])
    warnings = [w for w in bound_warnings(cut, held) if w.startswith("k2_s")]
    assert len(warnings) == 1 and "held back by its upper bound" in warnings[0]


def test_same_seed_same_result_json(series, tmp_path):
    paths = [series[s] for s in SPEEDS]
    docs = []
    for run in ("a", "b"):
        result = identify(paths, [series[VERIFY]], seed=7, epochs=15, starts=1)
        doc = write_outputs(result, tmp_path / run)
        docs.append(json.loads(json.dumps(_without_timings(doc))))
    assert docs[0] == docs[1]
    assert {"casadi", "ipopt", "numpy"} <= set(docs[0]["versions"])
    assert docs[0]["versions"]["ipopt"][0].isdigit()


def _same(a, b) -> bool:
    """Equal values: arrays element by element (NaN equal to NaN), dataclasses field by field,
    containers item by item."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        fields = dataclasses.fields(a)
        return type(a) is type(b) and all(
            _same(getattr(a, f.name), getattr(b, f.name)) for f in fields
        )
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and np.array_equal(a, b, equal_nan=True)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return isinstance(b, list | tuple) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, float) and np.isnan(a):
        return isinstance(b, float) and np.isnan(b)
    return a == b


def test_a_result_reads_back_from_its_dict_and_from_result_json(fitted, tmp_path):
    """from_dict(to_dict(r)) holds every field of r but the data's (problem, tests): the model,
    both stages with their points and runs, the choice, seed, time, notes and warnings; so does
    result.json as identify's outputs write it. Malformed content is refused naming the file."""
    write_outputs(fitted, tmp_path)
    written = json.loads((tmp_path / "result.json").read_text())
    data_fields = {"problem", "identification", "verification"}
    for data in (fitted.to_dict(), written):
        back = IdentificationResult.from_dict(data)
        for field in dataclasses.fields(fitted):
            if field.name not in data_fields:
                assert _same(getattr(back, field.name), getattr(fitted, field.name)), field.name
        assert back.problem is None and back.identification == back.verification == []
    assert back.local_result.best.converged == fitted.local_result.best.converged
    assert len(fitted.local_result.runs) > 1 and fitted.global_result.population.shape[0] > 1
    with pytest.raises(LpmInputError, match="^result.json: not a valid result file"):
        IdentificationResult.from_dict({**written, "stages": [{"name": "local"}]})


def _without_timings(value):
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if k != "seconds"}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


def test_sensitivity_gets_a_standard_error_for_every_identified_parameter(fitted):
    """The answer records the middle scaling knots as a convention (only products with the
    heights enter the model): every other parameter then gets a standard error but a first
    height the answer leaves at its lower bound 0 (measured: c1_s 0.09 N s/m, 4e-7 of its
    span, which the analysis counts as on the bound), where the Table 1 description leaves the
    heights and scalings without one."""
    measured = [
        (d.name, d.done.test.impact_speed_kmh, d.done.pulse.displacement_m)
        for d in fitted.identification
    ]
    model = fitted.model
    fixed = [name for name, free in zip(model.parameter_names, model.free, strict=True) if not free]
    assert fixed == ["h2_d", "h2_k"]
    std = analyse(model, measured, []).std_error()
    missing = {name for name in model.parameter_names if name not in fixed and std[name] is None}
    assert missing <= {"k1_s", "c1_s"}
    for name in missing:
        i = model.parameter_names.index(name)
        assert model.values[i] <= model.lower[i] + 1e-6 * (model.upper[i] - model.lower[i])
    table1 = replace(model, parameter_info=fitted.problem.template.parameter_info)
    std_table1 = analyse(table1, measured, []).std_error()
    # The products' null directions (spring heights with h_k, damper heights with h_d) leave only
    # heights and scalings without one, at least one height and one scaling of each curve.
    none = {name for name, value in std_table1.items() if value is None}
    assert none <= {*PARAMETER_NAMES[0:8], *PARAMETER_NAMES[12:18]}
    for group in (slice(0, 4), slice(15, 18), slice(4, 8), slice(12, 15)):
        assert none & set(PARAMETER_NAMES[group])


@pytest.mark.slow  # compiling the exact Hessian takes about a minute
def test_the_exact_hessian_is_the_derivative_of_the_gradient(series):
    """``hessian="exact"``: the Hessian Ipopt is given equals central differences of the exact
    gradient 2 J^T r (unit-scaled variables), and differs from Gauss-Newton's 2 J^T J by the
    residuals' second-order term."""
    problem, _ = identify_module.build_problem(
        identify_module.load_tests(
            [series[15.5]], identify_module.PreprocessOptions(), "identified", ReadOptions()
        ),
        1.25e-3,
    )
    solver = LocalSolver(problem, LocalOptions(hessian="exact"))
    evaluator = solver.evaluator
    z = solver.to_unit(0.5 * (problem.lower + problem.upper))
    eps, step = 3e-3, 1e-6
    exact = evaluator.hessian(z, eps)

    def gradient(at):
        r, jac = evaluator(at, eps)
        return 2.0 * jac.T @ r

    columns = [
        (gradient(z + step * e) - gradient(z - step * e)) / (2 * step) for e in np.eye(z.size)
    ]
    differences = np.array(columns).T
    assert np.allclose(exact, differences, rtol=1e-4, atol=1e-6 * np.abs(exact).max())
    r, jac = evaluator(z, eps)
    gauss_newton = 2.0 * jac.T @ jac
    assert np.abs(exact - gauss_newton).max() > 1e-3 * np.abs(exact).max()


def test_the_averaged_scheme_identifies_a_model_that_restarts_in_place(series, tmp_path):
    """``--integrator averaged`` from the paper's values: the model keeps its scheme, a
    restart from it (the scheme taken from the start) changes Etot by at most 0.1 %, and the
    model simulates."""
    paths = [series[s] for s in SPEEDS]
    first, again = tmp_path / "first", tmp_path / "again"
    common = ["identify", *paths, "--stage", "local"]
    assert main([*common, "--start", "paper", "--integrator", "averaged", "--out", str(first)]) == 0
    model = load_model(first / "model.json")
    assert model.integrator == "averaged"
    assert main([*common, "--start", str(first / "model.json"), "--out", str(again)]) == 0
    before = json.loads((first / "result.json").read_text())
    after = json.loads((again / "result.json").read_text())
    assert load_model(again / "model.json").integrator == "averaged"
    total = before["objective"]["total"]
    assert total * (1 - 1e-3) <= after["objective"]["total"] <= total
    assert after["stages"][0]["converged"]
    x = simulate(model, VERIFY, duration_s=0.15).displacement_m
    reference = simulate(replace(model, integrator="euler"), VERIFY, duration_s=0.15)
    assert 0 < np.max(np.abs(x - reference.displacement_m)) < 0.02


def test_a_bound_that_barely_matters_is_not_named():
    """On the embedded series the answer's k1_s lies within 1 % of its range from its lower
    bound (0), and beyond it Etot falls by far less than the 0.1 % a restart may gain: no
    warning (it said 'Etot falls from 0.006396 to 0.006396')."""
    result = identify([str(p) for p in default_tests(DEFAULT_IDENTIFICATION)], seed=0)
    problem, values = result.problem, result.model.values
    k1 = problem.names.index("k1_s")
    assert values[k1] - problem.lower[k1] < 0.01 * (problem.upper[k1] - problem.lower[k1])
    assert not any(w.startswith("k1_s") for w in result.warnings)


def test_masses_that_differ_and_a_test_given_twice_are_warned(series, truth, tmp_path):
    """The model has one mass: a test of a heavier car is fitted as a crash of the first
    test's mass, and a test copied under another name counts twice; both go to warnings."""
    copy = tmp_path / "copy"
    shutil.copytree(series[SPEEDS[1]], copy / "twin")
    heavy = write_virtual_test(
        VirtualTestSpec(replace(truth, mass_kg=2000.0), SPEEDS[2]), tmp_path / "heavy", seed=1
    )
    paths = [series[SPEEDS[0]], series[SPEEDS[1]], str(copy / "twin"), str(heavy)]
    options = PreprocessOptions(dt_s=0.00125)
    tests = load_tests(paths, options, "identified", ReadOptions())
    warnings = _warnings(tests)
    masses = [w for w in warnings if w.startswith("test masses differ")]
    assert len(masses) == 1 and "2000 kg" in masses[0] and f"{truth.mass_kg:g} kg" in masses[0]
    twins = [w for w in warnings if "are the same measurement" in w]
    assert len(twins) == 1 and "twin" in twins[0]
    assert not any("test masses" in w or "same measurement" in w for w in _warnings(tests[:2]))


def _warnings(tests) -> list[str]:
    warnings: list[str] = []
    build_problem(tests, 0.00125, warnings=warnings)
    return warnings


def test_a_peak_the_model_misses_by_more_than_a_quarter_is_warned(series, truth):
    """The truth's own peaks are within a quarter of the measured ones; a damper at zero crush
    three times the truth's largest (a peak at the impact instant) is warned of, test by
    test."""
    options = PreprocessOptions(dt_s=truth.dt_s)
    tests = load_tests([series[s] for s in SPEEDS], options, "identified", ReadOptions())
    assert peak_warnings(truth, tests) == []
    stiff_start = truth.theta.copy()
    stiff_start[4] = 3.0 * stiff_start[4:8].max()  # c1_s
    warned = peak_warnings(replace(truth, theta=stiff_start), tests)
    assert len(warned) == len(SPEEDS) and all("does not determine the peak" in w for w in warned)


def test_the_truth_recorded_as_its_test_was_is_its_measurement(series, truth):
    """The peak warning compares the model's crash recorded as the test was: for the car the
    synthesiser recorded (its own continuous crash, sensor noise, filter), that recording
    matches the measured pulse to the noise: peak within 1 %, acceleration within 0.1 g rms,
    displacement within 1 mm rms."""
    options = PreprocessOptions(dt_s=truth.dt_s)
    for data in load_tests([series[s] for s in SPEEDS], options, "identified", ReadOptions()):
        native = data.done.native
        recorded = recorded_pulse(truth, data.done, float(native.time_s[-1]))
        n = min(recorded.time_s.size, native.time_s.size)
        assert n >= native.time_s.size - 1
        peak = native.summary().peak_deceleration_g
        assert recorded.summary().peak_deceleration_g == pytest.approx(peak, rel=0.01)
        gap_g = recorded.acceleration_g[:n] - native.acceleration_g[:n]
        gap_m = recorded.displacement_m[:n] - native.displacement_m[:n]
        assert np.sqrt(np.mean(gap_g**2)) < 0.1 and np.sqrt(np.mean(gap_m**2)) < 1e-3


def test_a_kept_start_is_converged_only_at_ipopts_optimum():
    """A run that kept its start is certified by Ipopt's converged answer only when the start
    is that optimum (better by at most KEPT_START_GAIN); a start better by more is another
    point, which Ipopt's certificate does not cover, and so is an answer Ipopt did not
    converge to."""
    from lpm.fit.local_stage import KEPT_START_GAIN, LocalRun

    def run(gain: float, status: str = "Solve_Succeeded") -> LocalRun:
        return LocalRun(1.0, np.zeros(3), 1.0, 10, [status], 0.1, 1e-9, True, 0.0, gain)

    assert run(0.5 * KEPT_START_GAIN).converged
    assert not run(1e-3).converged
    assert not run(0.0, "Maximum_Iterations_Exceeded").converged


def test_engineering_quantities_are_the_parameters_products():
    """At the middle scaling speed the scaling functions are their knots h2_k and h2_d, so the
    stiffness at zero crush is k1_s h2_k, the first breakpoint p1_s Cest (in mm), its force
    the stiffness there times that crush, and the damper at impact c1_s h2_d v0 / m (in g):
    the report's kN/m, kN, mm and g recomputed from the named parameters by hand."""
    from lpm.reports.identify import engineering_quantities

    model = load_model("paper")
    p = model.parameters
    speed = model.scaling_speeds_kmh[1]
    e = engineering_quantities(model, speed)
    cest_m = float(model.cest(speed))
    assert e["impact_speed_kmh"] == speed
    assert e["spring_crush_mm"] == pytest.approx(
        [0, 1e3 * p["p1_s"] * cest_m, 1e3 * p["p2_s"] * cest_m, 1e3 * cest_m]
    )
    stiffness = [p[f"k{i}_s"] * p["h2_k"] / 1e3 for i in range(1, 5)]
    assert e["stiffness_kn_per_m"] == pytest.approx(stiffness)
    crush_m = np.array(e["spring_crush_mm"]) / 1e3
    assert e["spring_force_kn"] == pytest.approx(np.array(stiffness) * crush_m)
    assert e["damping_kn_s_per_m"][0] == pytest.approx(p["c1_s"] * p["h2_d"] / 1e3)
    assert e["impact_deceleration_g"] == pytest.approx(
        p["c1_s"] * p["h2_d"] * speed / 3.6 / (model.mass_kg * 9.80665)
    )
