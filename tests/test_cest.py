"""Cest through measured crushes: recovered exactly from three crushes of a known curve."""

from __future__ import annotations

import numpy as np
import pytest

from lpm.fit.cest import fit_cest
from lpm.model.parameters import PAPER_CEST, Cest

SPEEDS_KMH = np.array([15.5, 32.4, 48.3])


@pytest.mark.parametrize(
    "truth",
    [
        PAPER_CEST,  # crush growing faster than linearly (b > 0)
        Cest(-1.25, -0.0304, 1.2304),  # less than linearly (b < 0): an outside tester's car
    ],
)
def test_three_crushes_of_an_exponential_recover_it(truth):
    cest, note = fit_cest(SPEEDS_KMH, truth(SPEEDS_KMH))
    assert note.endswith("exactly")
    assert np.allclose(cest.as_array(), truth.as_array(), rtol=1e-6)
    assert np.allclose(cest(np.array([10.0, 29.9, 56.0])), truth(np.array([10.0, 29.9, 56.0])))


def test_crushes_on_a_straight_line_are_fitted_exactly():
    crushes = 0.01 * SPEEDS_KMH
    cest, note = fit_cest(SPEEDS_KMH, crushes)
    assert note.endswith("exactly")
    assert np.allclose(cest(np.array([20.0, 40.0])), [0.2, 0.4], atol=1e-6)


def test_a_speed_repeated_is_counted_once():
    """Three tests at two speeds take the two-speed rule (the paper's b), the mean of the
    repeated speed's crushes in the fit."""
    cest, note = fit_cest([35.0, 35.0, 50.0], [0.29, 0.31, 0.41])
    assert cest.b == PAPER_CEST.b and "at 2 speeds" in note
    assert np.allclose(cest(np.array([35.0, 50.0])), [0.30, 0.41])


def test_crushes_not_monotonic_in_speed_are_not_called_exact():
    cest, note = fit_cest(SPEEDS_KMH, [0.17, 0.10, 0.41])
    assert "largest miss" in note
    miss_mm = 1e3 * np.max(np.abs(cest(SPEEDS_KMH) - [0.17, 0.10, 0.41]))
    assert f"{miss_mm:.3g} mm" in note and miss_mm > 10
