"""Tests for the controller's clamp of the disturbance estimate d̂ to the design's d̄ (the certificate's second
ISS channel, |d̂_c| ≤ d̄ by construction)."""

import numpy as np
import pytest

from fcbridge.config import load_config
from fcbridge.control.disturbance_clamp import clamp_disturbance
from fcbridge.controller import build_controller
from fcbridge.gains import plant_from_config, resolve_gains

# a disturbance level whose two-channel ISS level is below c: the region makes a claim under |d|, |d̂| ≤ d̄
_INSIDE = ["scenario.disturbance_level=0.001", "certificate.d_bar_rad_s=[0.0009, 0.0009]"]


def test_the_clamp_holds_d_hat_to_d_bar_maps_nan_to_zero_and_leaves_what_is_inside_bit_for_bit():
    d_bar = np.array([0.25, 0.1])
    inside = np.array([0.1 + 1e-17, -0.0999999999])
    got, clamped = clamp_disturbance(inside, d_bar)
    assert got.tobytes() == inside.tobytes() and not clamped.any()
    got, clamped = clamp_disturbance(np.array([3.0, -0.5]), d_bar)
    assert np.array_equal(got, [0.25, -0.1]) and clamped.all()
    got, clamped = clamp_disturbance(np.array([np.nan, -np.inf]), d_bar)
    assert np.array_equal(got, [0.0, -0.1]) and clamped.all()
    assert np.all(np.abs(got) <= d_bar)


@pytest.fixture(scope="module")
def inside():
    cfg = load_config(None, _INSIDE)
    gains = resolve_gains(cfg)
    assert gains.region is not None and gains.region.iss_split_inside
    return cfg, plant_from_config(cfg), gains


def _tick(setup, d_hat):
    """One tick at trim with ẋ̂ = f(x̂, u) + d̂ (e ≠ 0 on both channels), from the same held command."""
    cfg, plant, gains = setup
    ctrl = build_controller(cfg, gains, plant, "off")
    x, u = plant.trim()
    x = x + np.array([0.02, -0.01])
    ctrl.reset(u)
    return ctrl.tick(x, plant.f(x, u) + np.asarray(d_hat, dtype=float), cfg.scenario.dt_s), gains, x, u, plant


def test_a_d_hat_beyond_d_bar_is_flown_as_d_bar(inside):
    d_bar = inside[2].region.d_bar
    far, farther, within = _tick(inside, 3 * d_bar), _tick(inside, [1.0, 50.0]), _tick(inside, 0.5 * d_bar)
    assert far[0].ok and farther[0].ok and within[0].ok
    # beyond d̄ the command no longer depends on how far: both are flown as d̂ = d̄
    assert np.array_equal(far[0].u_dot, farther[0].u_dot) and not np.array_equal(far[0].u_dot, within[0].u_dot)
    tk, gains, x, u, plant = far
    np.testing.assert_allclose(tk.e_dot, -(plant.f(x, u) + d_bar), rtol=1e-12)
    np.testing.assert_allclose(within[0].e_dot, -(plant.f(x, u) + 0.5 * d_bar), rtol=1e-12)
    # u̇ = Kp ė + Ki e with ė = −(f + d̄), built here from the plant equations, not from the controller
    n = x.shape[0]
    e_dot = -(plant.f(x, u) + d_bar)
    u_dot = gains.K[:, :n] @ e_dot + gains.K[:, n:] @ (np.array(inside[0].scenario.reference) - x)
    np.testing.assert_allclose(tk.u_dot, u_dot, rtol=1e-12, atol=1e-15)
    # the estimate itself contradicts |d| ≤ d̄: the tick is not `certified` (the recorded d̂ is the raw one)
    assert not tk.certified and np.allclose(tk.flags.d_hat, 3 * d_bar)


def test_without_a_claim_under_disturbance_the_measured_rate_is_flown_unclamped():
    cfg = load_config(None)  # L = 0.5: the two-channel ISS level exceeds c, nothing is claimed under d
    plant, gains = plant_from_config(cfg), resolve_gains(cfg)
    assert not gains.region.iss_split_inside
    a = _tick((cfg, plant, gains), 3 * gains.region.d_bar)[0]
    b = _tick((cfg, plant, gains), 6 * gains.region.d_bar)[0]
    assert a.ok and b.ok and not np.array_equal(a.e_dot, b.e_dot)


@pytest.mark.parametrize("bad", [[np.nan, 0.0], [0.0, np.inf], [np.nan, np.nan]])
def test_a_non_finite_d_hat_never_reaches_the_command(inside, bad):
    cfg, plant, gains = inside
    ctrl = build_controller(cfg, gains, plant, "off")
    x, u = plant.trim()
    ctrl.reset(u)
    tk = ctrl.tick(x, plant.f(x, u) + np.array(bad), cfg.scenario.dt_s)
    assert not tk.ok and not tk.certified and np.all(np.isfinite(tk.u)) and np.array_equal(tk.u, u)
    # the next valid tick flies on from the held command, finite
    tk = ctrl.tick(x, plant.f(x, u), cfg.scenario.dt_s)
    assert tk.ok and np.all(np.isfinite(tk.u))
