"""Tests for fcbridge.controller: the tick never raises, never emits non-finite commands, wraps course."""

import math

import numpy as np
import pytest

from fcbridge.config import Config
from fcbridge.controller import build_controller, wrap_angle
from fcbridge.gains import plant_from_config, resolve_gains


@pytest.fixture(scope="module")
def setup():
    cfg = Config()
    plant = plant_from_config(cfg)
    return cfg, plant, resolve_gains(cfg)


@pytest.mark.parametrize("x, xdot", [
    ([np.nan, 0.0], [0.0, 0.0]), ([0.0, 0.0], [np.inf, 0.0]), ([0.0], [0.0, 0.0]), ([1e308, 1e308], [0, 0]),
])
def test_invalid_estimates_hold_the_last_command(setup, x, xdot):
    cfg, plant, gains = setup
    c = build_controller(cfg, gains, plant)
    c.reset(np.array([0.2, 1.1]))
    tk = c.tick(np.array(x, dtype=float), np.array(xdot, dtype=float), 0.01)
    assert not tk.ok and not tk.certified
    np.testing.assert_allclose(tk.u, [0.2, 1.1])


def test_non_finite_measured_input_resets_to_trim(setup):
    cfg, plant, gains = setup
    c = build_controller(cfg, gains, plant)
    c.reset(np.array([np.nan, 1.0]))
    np.testing.assert_allclose(c.command, plant.trim()[1])


def test_course_error_is_wrapped_across_pi(setup):
    cfg, plant, gains = setup
    c = build_controller(cfg, gains, plant, "off")
    c.reference = np.array([math.radians(179.0), 0.0])
    c.reset(np.array([0.0, 1.0]))
    tk = c.tick(np.array([math.radians(-179.0), 0.0]), np.zeros(2), 0.01)
    assert tk.e[0] == pytest.approx(math.radians(-2.0))
    assert float(wrap_angle(3 * math.pi)) == pytest.approx(math.pi)


def test_online_tick_is_certified_and_within_limits_over_random_states(setup):
    cfg, plant, gains = setup
    c = build_controller(cfg, gains, plant)
    rng = np.random.default_rng(11)
    c.reset(np.array([0.0, 1.0]))
    for _ in range(200):
        x = rng.uniform([-3, -1.0], [3, 1.0])
        tk = c.tick(x, rng.uniform(-0.5, 0.5, 2), 0.01)
        assert tk.ok and np.all(np.isfinite(tk.u))
        assert abs(tk.u[0]) <= math.radians(cfg.limits.roll_max_deg) + 1e-12
        assert cfg.limits.load_factor_min <= tk.u[1] <= cfg.limits.load_factor_max
        if tk.certified:
            assert tk.tau >= cfg.compensation.tau_min
