"""Tests for fcbridge.units: the one angle wrap (its −π case included) and the gravity constants."""

import math

import numpy as np
import pytest

from fcbridge import plant
from fcbridge.units import GRAVITY_M_S2, STANDARD_GRAVITY_M_S2, wrap_angle


def test_minus_pi_and_pi_both_wrap_to_plus_pi():
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == math.pi
    assert wrap_angle(-3 * math.pi) == math.pi


def test_just_inside_minus_pi_stays_negative():
    # (one ulp inside, π − a rounds to 2π and the result is π: the same direction within an ulp)
    a = -math.pi + 1e-9
    assert wrap_angle(a) == pytest.approx(a, abs=1e-15) and wrap_angle(a) < 0.0


@pytest.mark.parametrize(
    "a, expected",
    [
        (0.0, 0.0),
        (1.0, 1.0),
        (-1.0, -1.0),
        (2 * math.pi + 0.5, 0.5),
        (-2 * math.pi - 0.5, -0.5),
        (1.5 * math.pi, -0.5 * math.pi),
    ],
)
def test_wraps_known_angles(a, expected):
    assert wrap_angle(a) == pytest.approx(expected, abs=1e-12)


def test_arrays_wrap_elementwise_into_the_half_open_interval():
    rng = np.random.default_rng(3)
    a = np.concatenate([rng.uniform(-50.0, 50.0, 2000), [-math.pi, math.pi, 0.0]])
    w = wrap_angle(a)
    assert isinstance(w, np.ndarray) and w.shape == a.shape
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    # same direction: the wrapped angle differs from the input by a whole number of turns
    turns = (a - w) / (2 * math.pi)
    assert np.allclose(turns, np.round(turns), atol=1e-9)


def test_a_float_in_gives_a_float_out():
    assert isinstance(wrap_angle(0.25), float)


def test_model_gravity_is_the_papers_and_standard_gravity_is_jsbsims():
    # the paper's model (Sec. 4) uses g = 9.81; JSBSim's "g" unit is standard gravity
    assert GRAVITY_M_S2 == 9.81 and STANDARD_GRAVITY_M_S2 == 9.80665
    assert plant.GRAVITY_M_S2 is GRAVITY_M_S2
    assert plant.FixedWingKinematic().gravity_m_s2 == GRAVITY_M_S2


def test_scalar_wrap_equals_the_array_wrap_bit_for_bit():
    # the scalar fast path must give exactly what the elementwise (array) path gives
    rng = np.random.default_rng(7)
    angles = np.concatenate(
        [rng.normal(0.0, 4.0, 2000), rng.normal(0.0, 1e6, 500), [0.0, -0.0, math.pi, -math.pi, 3 * math.pi, 1e-300]]
    )
    wrapped = wrap_angle(angles)
    for a, w in zip(angles, wrapped):
        assert np.float64(wrap_angle(float(a))).tobytes() == np.float64(w).tobytes()
        assert np.float64(wrap_angle(np.float64(a))).tobytes() == np.float64(w).tobytes()
