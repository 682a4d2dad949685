"""Tests for fcbridge.control.metrics against analytic responses."""

import math

import numpy as np
import pytest

from fcbridge.control.metrics import final_abs_error, itae, overshoot_and_peak_time


def test_itae_of_exponential_decay_is_one_over_a_squared():
    t = np.linspace(0, 40, 40001)
    assert itae(t, np.exp(-0.8 * t)) == pytest.approx(1 / 0.8**2, rel=1e-5)


@pytest.mark.parametrize("zeta", [0.2, 0.5, 0.7])
def test_second_order_overshoot_and_peak_time(zeta):
    wn = 2.0
    wd = wn * math.sqrt(1 - zeta**2)
    t = np.linspace(0, 20, 200001)
    # error of a unit step response: e = e^{−ζωt}(cos ωd t + ζ/√(1−ζ²) sin ωd t), from 1 to 0
    e = np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    os_pct, tp = overshoot_and_peak_time(t, e)
    assert os_pct == pytest.approx(100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)), rel=1e-4)
    assert tp == pytest.approx(math.pi / wd, abs=1e-3)


def test_monotone_response_has_no_overshoot():
    t = np.linspace(0, 10, 1001)
    assert overshoot_and_peak_time(t, 2 * np.exp(-t)) == (0.0, 0.0)


def test_pulse_response_peak_time_and_opposite_excursion():
    t = np.linspace(0, 10, 100001)
    y = t * np.exp(-t) - 0.2 * np.exp(-4 * (t - 6) ** 2)  # peak e⁻¹ at t = 1, then a dip near t = 6
    os_pct, tp = overshoot_and_peak_time(t, y)
    assert tp == pytest.approx(1.0, abs=1e-3)
    dip = 0.2 - 6 * math.exp(-6)  # t e^{−t} is almost flat near 6, so the dip is ≈ its value there
    assert os_pct == pytest.approx(100 * dip / math.exp(-1), rel=2e-2)


def test_final_abs_error_uses_last_window():
    t = np.linspace(0, 10, 1001)
    e = np.where(t >= 8, 0.5, 10.0)
    assert final_abs_error(t, e, 2.0) == pytest.approx(0.5)
