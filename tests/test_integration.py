"""The integration of the filtered acceleration to velocity and displacement against closed
forms: a constant deceleration and a half-sine pulse."""

from __future__ import annotations

import math

import numpy as np

from lpm.signal.preprocess import integrate_trapezoid

DT_S = 1.25e-4  # 8 kHz, the virtual tests' and the paper's sampling


def test_a_constant_deceleration_is_integrated_exactly():
    """a = -A from impact: v = v0 - A t, x = v0 t - A t^2 / 2, to round-off (forward Euler
    leaves x too large by A h t, a one-sample lag)."""
    t = np.arange(2000) * DT_S
    v0, deceleration = 13.4, 200.0
    v, x = integrate_trapezoid(np.full(t.size, -deceleration), DT_S, v0)
    assert np.max(np.abs(v - (v0 - deceleration * t))) < 1e-11
    assert np.max(np.abs(x - (v0 * t - deceleration * t**2 / 2))) < 1e-11


def test_a_half_sine_pulse_is_integrated_to_second_order():
    """a = -A sin(pi t / T) for t < T: v = v0 - (A T / pi)(1 - cos(pi t / T)) and
    x = v0 t - (A T / pi)(t - (T / pi) sin(pi t / T)). The trapezoidal rule's error bound,
    t h^2 max|f''| / 12 for the integral of f over [0, t], holds for v (f = a) and, adding
    v's error integrated, for x (f = v); a one-sample lag (forward Euler) is h (v0 - v(t)),
    hundreds of times more."""
    duration, peak, v0 = 0.1, 300.0, 13.4
    t = np.arange(int(round(duration / DT_S)) + 1) * DT_S
    w = math.pi / duration
    a = -peak * np.sin(w * t)
    v_exact = v0 - peak / w * (1 - np.cos(w * t))
    x_exact = v0 * t - peak / w * (t - np.sin(w * t) / w)
    v, x = integrate_trapezoid(a, DT_S, v0)
    v_bound = t * DT_S**2 * peak * w**2 / 12
    assert np.all(np.abs(v - v_exact) <= v_bound + 1e-12)
    x_bound = t**2 / 2 * DT_S**2 * peak * w**2 / 12 + t * DT_S**2 * peak * w / 12
    assert np.all(np.abs(x - x_exact) <= x_bound + 1e-12)
    lag = DT_S * (v0 - v_exact[-1])
    assert np.max(np.abs(x - x_exact)) < 0.01 * lag
