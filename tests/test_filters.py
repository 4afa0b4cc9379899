"""The CFC filter against its SAE J211 definition."""

from __future__ import annotations

import numpy as np
import pytest

from lpm.signal.filters import cfc_coefficients, cfc_filter


def test_coefficients_match_the_j211_check_values():
    b, a = cfc_coefficients(180, 1e-4)
    assert b[0] == pytest.approx(1.1796e-2, rel=1e-4)
    assert -a[1] == pytest.approx(1.670117, rel=1e-6)
    assert -a[2] == pytest.approx(-0.717303, rel=1e-6)
    assert b[1] == pytest.approx(2 * b[0]) and b[2] == pytest.approx(b[0])


def _difference_equation(x, b, a):
    """Y[i] = a0 X[i] + a1 X[i-1] + a2 X[i-2] + b1 Y[i-1] + b2 Y[i-2], written out."""
    y = np.zeros_like(x)
    b1, b2 = -a[1], -a[2]
    for i in range(len(x)):
        y[i] = b[0] * x[i]
        if i >= 1:
            y[i] += b[1] * x[i - 1] + b1 * y[i - 1]
        if i >= 2:
            y[i] += b[2] * x[i - 2] + b2 * y[i - 2]
    return y


def test_filter_is_the_difference_equation_run_forward_then_backward():
    rng = np.random.default_rng(0)
    dt = 1e-4
    # Start and end at zero so that end handling has nothing to add.
    x = np.concatenate([np.zeros(400), rng.normal(size=600), np.zeros(400)])
    b, a = cfc_coefficients(180, dt)
    expected = _difference_equation(_difference_equation(x, b, a)[::-1], b, a)[::-1]
    assert np.allclose(cfc_filter(x, dt, 180), expected, atol=1e-9)


@pytest.mark.parametrize("cfc", [60, 180, 600])
def test_gain_at_the_class_frequency(cfc):
    dt = 1e-4
    t = np.arange(40000) * dt
    x = np.sin(2 * np.pi * cfc * t)
    y = cfc_filter(x, dt, cfc)
    middle = slice(10000, 30000)
    gain = np.sqrt(np.mean(y[middle] ** 2) / np.mean(x[middle] ** 2))
    # Bilinear-transform Butterworth, squared by the forward-backward pass.
    ratio = np.tan(np.pi * cfc * dt) / np.tan(np.pi * 2.0775 * cfc * dt)
    assert gain == pytest.approx(1 / (1 + ratio**4), rel=2e-3)
    assert -1.0 < 20 * np.log10(gain) < 0.5  # J211 corridor at the class frequency


def test_ends_and_constants_are_preserved():
    dt = 1e-4
    x = np.full(500, 3.0) + np.linspace(0, 1, 500)
    y = cfc_filter(x, dt, 180)
    assert np.allclose(y, x, atol=1e-6)  # a ramp passes a zero-phase low-pass unchanged


def test_refuses_data_sampled_too_slowly():
    with pytest.raises(ValueError, match="below 10 x CFC180"):
        cfc_filter(np.zeros(100), 1e-3, 180)
