"""The accelerometer's pre-impact zero level: estimated honestly, removed when significant."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from lpm.cli import main
from lpm.fit.identify import identify
from lpm.io.reader import ReadOptions, read_test
from lpm.model.vehicle import paper_model
from lpm.signal.preprocess import PreprocessOptions, ZeroOffset, preprocess, zero_offset
from lpm.synth import VirtualTestSpec, write_virtual_test
from lpm.units import STANDARD_GRAVITY

SPEEDS = (15.5, 32.4, 48.3)
VERIFY = 29.9
OFFSET_G = 0.5


def _series(root, offset_g: float) -> dict[float, str]:
    """The paper's vehicle at four speeds; the same seeds, so twins differ only by the offset."""
    return {
        speed: str(
            write_virtual_test(
                VirtualTestSpec(paper_model(), speed, offset_g=offset_g),
                root / f"off{offset_g:g}" / f"t{speed}",
                seed=int(speed * 10),
            )
        )
        for speed in (*SPEEDS, VERIFY)
    }


@pytest.fixture(scope="module")
def twins(tmp_path_factory) -> tuple[dict[float, str], dict[float, str]]:
    root = tmp_path_factory.mktemp("twins")
    return _series(root, 0.0), _series(root, OFFSET_G)


def test_the_standard_error_is_honest_for_correlated_noise():
    """Zero-mean correlated noise (AR(1), r = 0.6, like a prefiltered channel): the rule flags
    about 0.3 % of records, as three standard errors should; the naive i.i.d. standard error
    would flag a large share of these clean records."""
    rng = np.random.default_rng(5)
    n, records, r = 500, 2000, 0.6
    time_s = np.arange(-n, 1) * 1e-4
    flagged = naive = 0
    for _ in range(records):
        noise = np.empty(n + 1)
        noise[0] = rng.normal()
        for i in range(1, n + 1):
            noise[i] = r * noise[i - 1] + np.sqrt(1 - r**2) * rng.normal()
        accel = 0.1 * noise * STANDARD_GRAVITY
        offset = zero_offset(time_s, accel)
        flagged += offset.significant
        before = accel[:n] / STANDARD_GRAVITY
        naive += abs(before.mean()) > 3 * before.std(ddof=1) / np.sqrt(n)
    assert flagged / records < 0.01
    assert naive / records > 0.05


def test_a_mis_zeroed_sensor_is_found_and_removed(twins):
    clean, shifted = twins
    plain = preprocess(read_test(clean[32.4]))
    done = preprocess(read_test(shifted[32.4]))
    kept = preprocess(read_test(shifted[32.4]), PreprocessOptions(remove_offset=False))
    assert done.offset.removed and not plain.offset.removed
    assert done.offset.offset_g == pytest.approx(OFFSET_G, abs=4 * done.offset.standard_error_g)
    # Removed, the twins agree within the estimate's own noise; kept, 0.5 g is far off.
    same = plain.native.summary().max_crush_m
    assert done.native.summary().max_crush_m == pytest.approx(same, abs=0.002)
    assert kept.native.summary().max_crush_m > same + 0.005
    assert "removed" in done.offset.describe() and "+0.5" in done.offset.describe()
    assert done.offset.warning and not plain.offset.warning


def test_a_clean_record_is_left_unchanged(virtual_export):
    test = read_test(virtual_export)
    done = preprocess(test)
    untouched = preprocess(test, PreprocessOptions(remove_offset=False))
    assert not done.offset.removed
    assert np.array_equal(done.pulse.displacement_m, untouched.pulse.displacement_m)


def test_a_record_without_pre_impact_samples_says_so(tmp_path, virtual_export):
    test = read_test(virtual_export)
    after = test.time_s >= 0
    path = tmp_path / "pulse.csv"
    pd.DataFrame(
        {"time [s]": test.time_s[after], "acceleration [m/s^2]": test.acceleration_mps2[after]}
    ).to_csv(path, index=False)
    done = preprocess(read_test(path, ReadOptions(impact_speed_kmh=32.4, mass_kg=1591)))
    assert done.offset.n_samples == 0 and done.offset.offset_g is None
    assert "0 pre-impact samples" in done.offset.describe()


def test_v10146_channel_94_is_within_the_noise(nhtsa_dir):
    """-0.024 g before impact is 4.7 i.i.d. standard errors, but the channel's noise is
    correlated (lag-1 autocorrelation 0.5): 2.7 honest standard errors, so it stays."""
    done = preprocess(read_test(nhtsa_dir / "v10146", ReadOptions(channels=(94,))))
    assert done.offset.offset_g == pytest.approx(-0.0241, abs=5e-4)
    assert 2.0 < abs(done.offset.offset_g) / done.offset.standard_error_g < 3.0
    assert not done.offset.removed


def test_the_mis_zeroed_series_identifies_like_its_zeroed_twin(twins):
    clean, shifted = twins

    def run(series, keep_offset=False):
        result = identify(
            [series[s] for s in SPEEDS],
            [series[VERIFY]],
            seed=0,
            epochs=30,
            starts=1,
            read_options=ReadOptions(keep_offset=keep_offset),
        )
        return float(np.sum(result.per_test_errors())), result.verification_errors()[0], result

    etot_clean, e_clean, _ = run(clean)
    etot, e, result = run(shifted)
    etot_kept, e_kept, _ = run(shifted, keep_offset=True)
    assert etot_clean < 1e-3 and etot < 1e-3  # both at the noise floor
    assert e_clean < 0.01 and e < 0.01
    assert etot_kept > 100 * etot and e_kept > 5 * e  # what the offset did when kept
    assert any("removed" in note and "+0.5" in note for note in result.notes)


def test_preprocess_reports_the_offset_and_warns(twins, tmp_path, capsys):
    _, shifted = twins
    assert main(["preprocess", shifted[32.4], "--out", str(tmp_path / "a")]) == 0
    captured = capsys.readouterr()
    assert "zero offset +0.5" in captured.out and "removed" in captured.out
    assert captured.err.count("lpm: warning:") == 1 and "mis-zeroed" in captured.err
    assert main(["preprocess", shifted[32.4], "--keep-offset", "--out", str(tmp_path / "b")]) == 0
    assert "kept (--keep-offset)" in capsys.readouterr().out
    kept = pd.read_csv(tmp_path / "b" / "t32.4.csv")["displacement [m]"]
    removed = pd.read_csv(tmp_path / "a" / "t32.4.csv")["displacement [m]"]
    assert kept.max() > removed.max() + 0.005  # +0.5 g of spurious forward push


def test_the_offset_messages_agree():
    """v07292's numbers (mean -0.319 g, standard error 1.75 g): not distinguishable from 0, so
    no mis-zeroed warning, but a warning that the zero is unchecked (3 standard errors = 5.26 g);
    a significant 0.5 g is mis-zeroed; a significant 0.1 g is neither."""
    noisy = ZeroOffset(250, -0.319, 1.7539)
    assert "not distinguishable from 0" in noisy.describe()
    assert (
        "mis-zeroed" not in noisy.warning and "up to 5.26 g would pass unnoticed" in noisy.warning
    )
    shifted = ZeroOffset(500, 0.5, 0.01, removed=True)
    assert "mis-zeroed" in shifted.warning and "50.0 standard errors" in shifted.warning
    assert ZeroOffset(500, 0.1, 0.01).warning == ""


@pytest.mark.parametrize("offset_g", [0.0, 0.5])
def test_a_noise_free_record_before_impact_is_described_not_divided_by(tmp_path, capsys, offset_g):
    """A half-sine CSV pulse (50 km/h, 80 ms, 1500 kg) read by a sensor with a constant offset
    and no noise, 20 ms of it before impact: the level's standard error is 0 (it divided by 0,
    a traceback). A non-zero offset is removed and the crush is the closed form's, v0 T / 2."""
    v0, period, rate = 50 / 3.6, 0.08, 10_000.0
    t = np.arange(-0.02, 0.15, 1 / rate)
    peak = v0 * np.pi / (2 * period)  # the half-sine that takes v0 to 0 in the period
    inside = (t >= 0) & (t <= period)
    a_g = np.where(inside, -peak * np.sin(np.pi * t / period), 0.0) / STANDARD_GRAVITY
    a_g = a_g + offset_g
    path = tmp_path / "pulse.csv"
    pd.DataFrame({"time [s]": t, "acceleration [g]": a_g}).to_csv(path, index=False)
    out = tmp_path / "out"
    code = main(["preprocess", str(path), "--v0", "50", "--mass", "1500", "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "noise-free" in captured.out + captured.err
    metrics = pd.read_json(out / "pulse.json", typ="series")
    assert metrics["max_crush_m"] == pytest.approx(v0 * period / 2, rel=2e-3)


def test_with_onset_the_offset_is_read_before_the_impact_found(twins):
    """A record whose clock is 30 ms late (no sample lies before t = 0): with onset
    detection the zero level is read before the onset found and removed, and the crush is the
    offset-free twin's (onset detection on both)."""
    clean, offset = (read_test(series[SPEEDS[1]]) for series in twins)
    late = replace(offset, time_s=offset.time_s + 0.03)
    options = PreprocessOptions(detect_onset=True)
    done, reference = preprocess(late, options), preprocess(clean, options)
    found = done.offset
    assert found.removed and abs(found.offset_g - OFFSET_G) < 3 * found.standard_error_g
    crush = done.native.summary().max_crush_m
    assert crush == pytest.approx(reference.native.summary().max_crush_m, abs=5e-4)
