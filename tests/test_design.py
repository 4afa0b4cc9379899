"""lpm design: a variant that lowers the peak within the crush limit, reproduced by simulate."""

from __future__ import annotations

import json
import re
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import brentq

from lpm.analysis.design import (
    CRUSH_TOLERANCE_M,
    DESIGN_SMOOTHING_M,
    DURATION_MARGIN,
    PEAK_TOLERANCE_G,
    design,
)
from lpm.cli import _require_stable_design, main
from lpm.errors import LpmInputError
from lpm.model.dynamics import simulator
from lpm.model.simulate import simulate
from lpm.model.variant import apply_changes
from lpm.model.vehicle import load_model, paper_model
from lpm.signal.metrics import pulse_metrics
from tests.test_cli_input import assert_refused, run

VARY = ["k1_s", "k2_s", "k3_s", "k4_s", "c1_s", "c2_s"]
LIMIT_M = 0.46


def test_design_lowers_the_peak_within_the_crush_limit():
    model = paper_model()
    result = design(model, [40.0, 56.0], VARY, LIMIT_M)
    assert result.converged
    before = max(m.peak_deceleration_g for m in result.before)
    after = max(m.peak_deceleration_g for m in result.after)
    assert after < 0.8 * before
    # The exact epigraph: the smooth model's peak is s, and the exact model's is within 0.1 %.
    assert after == pytest.approx(result.smooth_objective_g, rel=1e-3)
    # The crush limit is active at 56 km/h (softening the structure is what lowers the peak)
    # and the exact model meets it within the stated tolerance.
    crushes = [m.max_crush_m for m in result.after]
    assert max(crushes) == pytest.approx(LIMIT_M, abs=CRUSH_TOLERANCE_M)
    assert max(crushes) <= LIMIT_M + CRUSH_TOLERANCE_M and not result.crush_violated
    # Nothing is better nearby that meets the limit: scaling any varied parameter by 2 %
    # either raises the peak or breaks the limit.
    for name in VARY:
        values = result.variant.values.copy()
        i = model.parameter_names.index(name)
        for factor in (0.98, 1.02):
            trial = values.copy()
            trial[i] *= factor
            variant = result.variant.with_values(trial)
            metrics = [pulse_metrics(simulate(variant, v)) for v in (40.0, 56.0)]
            peak = max(m.peak_deceleration_g for m in metrics)
            crush = max(m.max_crush_m for m in metrics)
            assert peak >= after - 1e-3 or crush > LIMIT_M - 1e-4, (name, factor)


def test_olc_design_is_the_olc_of_its_exact_crash():
    """The OLC as an epigraph (the least occupant deceleration that keeps the occupant within
    the restraint distance at every step) is the OLC of the exact crash of the design."""
    result = design(paper_model(), [40.0, 56.0], VARY, LIMIT_M, objective="olc")
    assert result.converged
    before = max(m.olc_g for m in result.before)
    after = max(m.olc_g for m in result.after)
    assert after < 0.8 * before
    assert after == pytest.approx(result.smooth_objective_g, rel=2e-3)
    assert max(m.max_crush_m for m in result.after) <= LIMIT_M + CRUSH_TOLERANCE_M
    # Minimising the OLC is not minimising the peak: the peak design has a higher OLC.
    peak_design = design(paper_model(), [40.0, 56.0], VARY, LIMIT_M, objective="peak")
    assert max(m.olc_g for m in peak_design.after) > after + 1


@pytest.mark.parametrize("integrator", ["euler", "averaged"])
def test_cli_design_is_reproduced_by_simulate(tmp_path, capsys, integrator):
    out = tmp_path / "d"
    base_model = replace(paper_model(), integrator=integrator)
    base_model.save(tmp_path / "model.json")
    model_path = str(tmp_path / "model.json")
    args = ["design", model_path, "--v0", "40", "56", "--max-crush", str(LIMIT_M), "--vary", *VARY]
    assert main([*args, "--out", str(out)]) == 0
    document = json.loads((out / "design.json").read_text())
    assert document["converged"] and document["ipopt_status"] == "Solve_Succeeded"
    assert [c["name"] for c in document["after"]["parameters_changed"]] == VARY
    assert (out / "design.png").stat().st_size > 20000
    for k, speed in enumerate((40, 56)):
        target = tmp_path / f"s{speed}" / "a.csv"
        code = main(["simulate", str(out / "model.json"), "--v0", str(speed), "--out", str(target)])
        assert code == 0
        simulated = json.loads(target.with_suffix(".json").read_text())
        after, before = document["after"]["metrics"][k], document["before"]["metrics"][k]
        base = pulse_metrics(simulate(base_model, float(speed))).to_dict()
        for written in (simulated, after, before, base):
            assert written.pop("warnings") == []  # every crash stops: no metric undefined
        assert simulated == pytest.approx(after, rel=1e-9)
        assert before == pytest.approx(base, rel=1e-9)
    assert load_model(out / "model.json").values[:4] == pytest.approx(
        [c["after"] for c in document["after"]["parameters_changed"][:4]]
    )


def test_unknown_parameter_is_refused(tmp_path, capsys):
    code, _, err = run(
        capsys,
        "design", "paper", "--v0", "40", "--max-crush", "0.4", "--vary", "k9_s",
        "--out", tmp_path / "d",
    )  # fmt: skip
    assert_refused(code, err, "--vary k9_s: no such parameter")
    assert not (tmp_path / "d").exists()


def test_olc_design_under_a_peak_cap_meets_it_on_the_exact_model(tmp_path, capsys):
    """Without a cap the OLC design reaches its OLC through a spike; with --max-peak the
    exact crash of DIR/model.json (lpm simulate) stays under the cap at every speed."""
    free = design(paper_model(), [40.0, 56.0], VARY, LIMIT_M, objective="olc")
    cap_g = 40.0
    assert max(m.peak_deceleration_g for m in free.after) > cap_g + 10  # the cap will bind
    out = tmp_path / "d"
    args = ["design", "paper", "--v0", "40", "56", "--minimize", "olc"]
    args += ["--max-crush", str(LIMIT_M), "--max-peak", str(cap_g), "--vary", *VARY]
    assert main([*args, "--out", str(out)]) == 0
    document = json.loads((out / "design.json").read_text())
    assert document["converged"] and document["max_peak_g"] == cap_g
    assert document["exact_peak_violated_at_kmh"] == []
    peaks = []
    for speed in (40, 56):
        target = tmp_path / f"s{speed}" / "a.csv"
        code = main(["simulate", str(out / "model.json"), "--v0", str(speed), "--out", str(target)])
        assert code == 0
        simulated = json.loads(target.with_suffix(".json").read_text())
        assert simulated["max_crush_m"] <= LIMIT_M + CRUSH_TOLERANCE_M
        peaks.append(simulated["peak_deceleration_g"])
    assert max(peaks) <= cap_g + PEAK_TOLERANCE_G
    assert max(peaks) == pytest.approx(cap_g, abs=0.5)  # the cap is what limits the design
    # The cap costs OLC: the capped design's worst OLC is above the free one's.
    capped_olc = max(m["olc_g"] for m in document["after"]["metrics"])
    assert capped_olc > max(m.olc_g for m in free.after)


def test_a_broken_peak_cap_is_reported():
    """Below the exact design's peak, the cap is named as broken at every speed above it."""
    result = design(paper_model(), [40.0, 56.0], VARY, LIMIT_M, max_peak_g=35.0)
    assert result.peak_violated == []
    # The base breaks the cap: the notes say so with its peak (an outside tester saw only the
    # crush named).
    base_peak = max(m.peak_deceleration_g for m in result.before)
    assert base_peak > 35.0
    assert any(f"already {base_peak:.4g} g, beyond the cap 35 g" in n for n in result.notes)
    result.max_peak_g = min(m.peak_deceleration_g for m in result.after) - 1.0
    assert result.peak_violated == [40.0, 56.0]
    assert result.to_dict()["exact_peak_violated_at_kmh"] == [40.0, 56.0]


def test_a_peak_cap_that_is_not_positive_is_refused(tmp_path, capsys):
    code, _, err = run(
        capsys,
        "design", "paper", "--v0", "40", "--max-crush", "0.4", "--max-peak", "0",
        "--vary", "k1_s", "--out", tmp_path / "d",
    )  # fmt: skip
    assert_refused(code, err, "--max-peak", "must be positive")
    assert not (tmp_path / "d").exists()


def test_a_limit_no_design_can_meet_is_refused_with_the_closest_crush(capsys, tmp_path):
    """Varying k1_s alone cannot hold the paper's car to 0.1 m at 40 km/h: even at its largest
    allowed value (k2_s, by the non-decreasing spring) it crushes more. No variant is
    written; one line says why and how close the feasibility search came: that least crush."""
    model = paper_model()
    names = model.parameter_names
    stiffest = model.values.copy()
    stiffest[names.index("k1_s")] = stiffest[names.index("k2_s")]
    least_crush_m = pulse_metrics(simulate(model.with_values(stiffest), 40.0)).max_crush_m
    assert least_crush_m > 0.1
    out = tmp_path / "design"
    code, _, err = run(
        capsys,
        "design", "paper", "--v0", "40", "--minimize", "peak", "--max-crush", "0.1",
        "--vary", "k1_s", "--out", out,
    )  # fmt: skip
    assert_refused(code, err, "--vary", "no values of k1_s", "feasibility search")
    closest = re.search(r"the largest crush ([0-9.]+) m", err)
    assert closest and float(closest[1]) == pytest.approx(least_crush_m, abs=1e-4), err
    assert not out.exists()


@pytest.mark.parametrize("objective", ["peak", "olc"])
def test_a_design_whose_start_breaks_the_limit_is_found(tmp_path, capsys, objective):
    """The paper's car crushes 0.4457 m at 56 km/h; a larger spring height h3_k crushes less
    (0.39 m at twice it) and raises the peak and the OLC, so the design with --max-crush 0.42
    is the h3_k at which the exact crush is 0.42 m (found here by bisection on lpm simulate's
    model). The start breaks the limit, and the smooth model's velocity at the end of the
    design's horizon is positive (it swings on after x returns to 0): Ipopt once called this
    infeasible."""
    model = paper_model()
    i = model.parameter_names.index("h3_k")
    limit_m = 0.42

    def crush_at(h3_k: float) -> float:
        values = model.values.copy()
        values[i] = h3_k
        return pulse_metrics(simulate(model.with_values(values), 56.0)).max_crush_m

    assert crush_at(model.values[i]) > limit_m + 0.02 and crush_at(model.upper[i]) < limit_m
    truth = brentq(lambda h: crush_at(h) - limit_m, model.values[i], model.upper[i], xtol=1e-9)
    horizon = int(DURATION_MARGIN * simulate(model, 56.0).time_s.size) + 2
    sim = simulator(horizon, model.effects, "smooth", model.integrator)
    _, v, _ = sim(model.theta, model.effect_vector, *model.crash_inputs(56.0), DESIGN_SMOOTHING_M)
    assert float(v[-1]) > 0.3  # the condition the old stop row (v at the end <= 0) broke
    out = tmp_path / "d"
    args = ["design", "paper", "--v0", "56", "--minimize", objective, "--max-crush", "0.42"]
    assert main([*args, "--vary", "h3_k", "--out", str(out)]) == 0
    document = json.loads((out / "design.json").read_text())
    assert document["converged"] and document["ipopt_status"] == "Solve_Succeeded"
    [changed] = document["after"]["parameters_changed"]
    assert changed["after"] == pytest.approx(truth, rel=1e-4)
    assert any("feasibility phase" in note for note in document["notes"])
    target = tmp_path / "s" / "a.csv"
    assert main(["simulate", str(out / "model.json"), "--v0", "56", "--out", str(target)]) == 0
    simulated = json.loads(target.with_suffix(".json").read_text())
    [after] = document["after"]["metrics"]
    assert simulated.pop("warnings") == after.pop("warnings") == []
    assert simulated == pytest.approx(after, rel=1e-9)
    assert simulated["max_crush_m"] == pytest.approx(limit_m, abs=CRUSH_TOLERANCE_M)


def test_a_generous_crush_limit_still_stops_the_car():
    """With a crush limit the structure cannot reach in the base crash's horizon, softening
    everything would lower the peak without end, the car still moving when the horizon ends.
    The design must stop the car (its exact crash has a maximum crush, within the limit)."""
    model = paper_model()
    heights = ["k1_s", "k2_s", "k3_s", "k4_s", "c1_s", "c2_s", "c3_s", "c4_s"]
    result = design(model, [40.0], heights, 2.0)
    [after] = result.after
    assert np.isfinite(after.max_crush_m) and after.max_crush_m <= 2.0 + CRUSH_TOLERANCE_M
    assert not result.crush_violated
    # The variant, simulated on its own, stops and rebounds: it is a crash, not a car at speed.
    assert pulse_metrics(simulate(result.variant, 40.0)).rebound_speed_kmh >= 0


def test_a_designed_peak_at_the_impact_instant_is_noted():
    """On the paper's car (peak inside the crash) no note; with a damper of 1e5 N s/m at zero
    crush, held, the designed peak is the first sample's c1 v0 and the note says so."""
    inside = design(paper_model(), [40.0], ["k1_s", "k2_s"], LIMIT_M)
    assert not any("impact instant" in note for note in inside.notes)
    stiff = paper_model().with_theta(np.where(np.arange(18) == 4, 1e5, paper_model().theta))
    at_impact = design(stiff, [40.0], ["k1_s", "k2_s"], LIMIT_M)
    assert int(np.argmin(at_impact.pulses_after[0].acceleration_g)) == 0
    assert any("impact instant at 40 km/h" in note for note in at_impact.notes)


def test_a_failed_optimisation_from_a_feasible_start_returns_that_start(monkeypatch):
    """If Ipopt's optimisation ended at a point of local infeasibility after the feasibility
    phase found a point within the limit, the design is that point (within the limit on the
    exact model, not converged, noted), never a refusal."""
    import lpm.analysis.design as module

    real_solve, calls = module._solve, []

    def failing_optimisation(*args, **kwargs):
        found, stats = real_solve(*args, **kwargs)
        calls.append(found)
        if len(calls) == 2:  # the optimisation after the feasibility phase
            found = found + 0.3  # Ipopt's last iterate, elsewhere
            stats = {**stats, "return_status": "Restoration_Failed", "success": False}
        return found, stats

    monkeypatch.setattr(module, "_solve", failing_optimisation)
    result = design(paper_model(), [56.0], ["h3_k"], 0.42, objective="olc")
    assert len(calls) == 2 and not result.converged
    model = paper_model()
    i = model.parameter_names.index("h3_k")
    start = model.lower[i] + (model.upper[i] - model.lower[i]) * calls[0][0]
    assert result.variant.values[i] == pytest.approx(start, rel=1e-12)
    assert result.after[0].max_crush_m <= 0.42
    assert any("the design is that start" in note for note in result.notes)


def test_a_design_too_stiff_for_its_step_is_refused():
    """A variant whose stability limit lies below the model's step (an outside tester's
    design put p1_s = p2_s: limit 5.1e-5 s) is refused in one line naming --vary; the base
    model passes."""
    _require_stable_design(paper_model(), [40.0, 56.0], ["k4_s"])
    stiff, _ = apply_changes(paper_model(), [], [("k4_s", 4000.0)])
    with pytest.raises(LpmInputError, match="too stiff for the model's step") as raised:
        _require_stable_design(stiff, [40.0, 56.0], ["k4_s"])
    assert str(raised.value).count("\n") == 0 and "--vary k4_s" in str(raised.value)


DAMPER = ["c1_s", "c2_s", "c3_s", "c4_s"]


def test_a_side_effect_the_design_does_not_optimise_is_warned_of(tmp_path, capsys):
    """Lowering the paper's 56 km/h peak through the damper alone makes the car bouncier: its
    restitution and rebound rise (their exact metrics before and after say by how much), and
    design warns of both on stderr and in design.json, naming --max-restitution; the OLC,
    which falls, is not named."""
    out = tmp_path / "d"
    args = ["design", "paper", "--v0", "56", "--max-crush", "0.6", "--vary", *DAMPER]
    code, _, err = run(capsys, *args, "--out", out)
    assert code == 0, err
    document = json.loads((out / "design.json").read_text())
    (before,), (after,) = document["before"]["metrics"], document["after"]["metrics"]
    assert after["restitution"] > 1.5 * before["restitution"]
    assert after["olc_g"] < before["olc_g"]
    rebound = f"{before['rebound_speed_kmh']:.4g} -> {after['rebound_speed_kmh']:.4g} km/h"
    restitution = f"{before['restitution']:.4g} -> {after['restitution']:.4g} at 56 km/h"
    for words, change in (("coefficient of restitution", restitution), ("rebound speed", rebound)):
        (said,) = [w for w in document["warnings"] if f"makes the {words} worse" in w]
        assert change in said and "--max-restitution" in said
        assert f"lpm: warning: {said}" in err
    assert not any("occupant load" in w for w in document["warnings"])


def test_a_restitution_cap_holds_on_the_exact_model_and_costs_peak():
    """With --max-restitution 0.25 the same design rebounds at most at a quarter of the
    impact speed on the exact crash (restitution = rebound / impact speed, measured on the
    simulated pulse), pays for it with a higher peak, and warns of no rebound any more."""
    free = design(paper_model(), [56.0], DAMPER, 0.6)
    capped = design(paper_model(), [56.0], DAMPER, 0.6, max_restitution=0.25)
    (metrics,) = capped.after
    exact = simulate(capped.variant, 56.0).summary()
    assert exact.rebound_speed_kmh / 56.0 == pytest.approx(metrics.restitution)
    assert metrics.restitution <= 0.25 + 1e-3 and metrics.restitution == pytest.approx(
        0.25, abs=0.01
    )
    assert metrics.peak_deceleration_g > free.after[0].peak_deceleration_g + 1
    assert capped.violated("restitution") == [] and capped.warnings == []
    assert capped.to_dict()["max_restitution"] == 0.25


def test_an_olc_cap_holds_on_the_exact_model():
    """Minimising the peak at 40 and 56 km/h gives an OLC of about 31 g at 56 km/h; capped at
    30 g, the exact crash's OLC (the Kuebler definition of pulse_metrics, not the design's
    rows) is at most 30 g at both speeds, and the cap binds."""
    free = design(paper_model(), [40.0, 56.0], VARY, LIMIT_M)
    assert max(m.olc_g for m in free.after) > 30.5
    capped = design(paper_model(), [40.0, 56.0], VARY, LIMIT_M, max_olc_g=30.0)
    olc = [m.olc_g for m in capped.after]
    assert max(olc) <= 30.0 + PEAK_TOLERANCE_G and max(olc) == pytest.approx(30.0, abs=0.3)
    assert capped.violated("olc_g") == []
    assert max(m.peak_deceleration_g for m in capped.after) >= max(
        m.peak_deceleration_g for m in free.after
    )


def test_an_olc_cap_on_the_olc_design_is_refused(tmp_path, capsys):
    code, _, err = run(
        capsys,
        "design", "paper", "--v0", "40", "--max-crush", "0.4", "--minimize", "olc",
        "--max-olc", "30", "--vary", "c1_s", "--out", tmp_path / "d",
    )  # fmt: skip
    assert_refused(code, err, "--max-olc: caps the OLC that --minimize olc minimises")
    assert not (tmp_path / "d").exists()
