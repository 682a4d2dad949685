"""Tests for fcbridge.control.lqr and the "lqr" gain kind: the Riccati solution, the gain bound, the flown loop."""

import math

import numpy as np
import pytest

from fcbridge.cli import main
from fcbridge.config import ConfigError, load_config
from fcbridge.control.jacobian import closed_loop_blocks
from fcbridge.control.lqr import bryson_weights, lqr_gain, lqr_pi
from fcbridge.gains import lqr_design, plant_from_config, resolve_gains
from fcbridge.units import GRAVITY_M_S2
from sim.closed_loop import Variant, fly


def _blocks(cfg):
    plant = plant_from_config(cfg)
    x0, u0 = plant.trim()
    return closed_loop_blocks(plant.A(x0, u0), plant.B(x0, u0)), plant.B(x0, u0)


def _bryson_at_paper_limits():
    """Q, R₀ of the default [lqr] and [limits], spelled out: ė_max = (g tan 60° / V, 2 g / V), e_max = 30°."""
    k = GRAVITY_M_S2 / 25.0
    Q = bryson_weights(np.array([k * math.tan(math.radians(60.0)), 2 * k, math.radians(30.0), math.radians(30.0)]))
    R0 = bryson_weights(np.array([math.radians(60.0), 2.0]))
    return Q, R0


def test_default_weights_are_brysons_rule_from_the_limits():
    cfg = load_config(None)
    res = lqr_design(cfg, plant_from_config(cfg))
    Q, R0 = _bryson_at_paper_limits()
    np.testing.assert_allclose(res.Q, Q, rtol=1e-12)
    np.testing.assert_allclose(res.R, res.r_scale * R0, rtol=1e-12)
    explicit = lqr_design(c := load_config(None, ["lqr.error_rate_max_deg_s=45"]), plant_from_config(c))
    np.testing.assert_allclose(np.diag(explicit.Q)[:2], 1 / math.radians(45.0) ** 2)


@pytest.mark.parametrize("k_max", [0.5, 2.0, 5.0, 50.0])
def test_riccati_solution_satisfies_the_care_and_is_positive_definite(k_max):
    cfg = load_config(None, [f"design.k_max={k_max}"])
    res = lqr_design(cfg, plant_from_config(cfg))
    (L1, L2), _ = _blocks(cfg)
    S, R = res.S, res.R
    terms = (L1.T @ S, S @ L1, S @ L2 @ np.linalg.inv(R) @ L2.T @ S, res.Q)
    residual = terms[0] + terms[1] - terms[2] + terms[3]
    # relative to the terms' size: at k_max = 0.5 they reach ~700 and a 1e-9 absolute bound is round-off
    assert np.max(np.abs(residual)) <= 1e-11 * max(np.max(np.abs(t)) for t in terms)
    assert np.allclose(S, S.T) and np.linalg.eigvalsh(S)[0] > 0
    # K = −R⁻¹ L2ᵀ S, the layout (Kp | Ki)
    np.testing.assert_allclose(res.K, -np.linalg.solve(R, L2.T @ S), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("overrides", [[], ["design.k_max=50"], ["scenario.airspeed_m_s=18"], ["lqr.error_max_deg=5"]])
def test_closed_loop_of_the_linearisation_is_hurwitz(overrides):
    cfg = load_config(None, overrides)
    res = lqr_design(cfg, plant_from_config(cfg))
    (L1, L2), _ = _blocks(cfg)
    ev = np.linalg.eigvals(L1 + L2 @ res.K)
    assert np.max(ev.real) < -0.05
    np.testing.assert_allclose(np.sort_complex(ev), np.sort_complex(res.eigenvalues))


def test_unconstrained_gain_is_the_double_integrator_closed_form_with_the_projects_signs():
    # at trim A = 0, B = b I and diagonal weights: per channel ë = −b u̇, whose LQR gain is known in closed form
    cfg = load_config(None, ["design.k_max=50"])
    res = lqr_design(cfg, plant_from_config(cfg))
    _, B = _blocks(cfg)
    b = np.diag(B)
    q_rate, q_err, r = np.diag(res.Q)[:2], np.diag(res.Q)[2:], np.diag(res.R)
    ki = np.sqrt(q_err / r)
    kp = np.sqrt(q_rate / r + 2 * ki / b)
    np.testing.assert_allclose(res.K, np.hstack([np.diag(kp), np.diag(ki)]), rtol=1e-9, atol=1e-12)
    # positive gains, like decoupled_gains: u̇ = Kp ė + Ki e pushes φ toward a positive course error
    assert np.all(kp > 0) and np.all(ki > 0)


def test_gain_bound_is_inactive_when_the_unconstrained_gain_meets_it():
    cfg = load_config(None, ["design.k_max=50"])
    res = lqr_design(cfg, plant_from_config(cfg))
    (L1, L2), _ = _blocks(cfg)
    K_free, _ = lqr_gain(L1, L2, *_bryson_at_paper_limits())
    assert not res.bound_active and res.r_scale == 1.0
    np.testing.assert_array_equal(res.K, K_free)
    assert res.k_norm == pytest.approx(np.linalg.norm(K_free, 2)) and res.k_norm < 50


@pytest.mark.parametrize("k_max", [0.5, 2.0, 5.0])
def test_gain_bound_holds_is_tight_and_keeps_k_an_lqr_optimum_when_needed(k_max):
    cfg = load_config(None, [f"design.k_max={k_max}"])
    res = lqr_design(cfg, plant_from_config(cfg))
    (L1, L2), _ = _blocks(cfg)
    Q, R0 = _bryson_at_paper_limits()
    assert np.linalg.norm(lqr_gain(L1, L2, Q, R0)[0], 2) > k_max  # the unconstrained gain breaks it ...
    assert res.bound_active and res.r_scale > 1.0
    norm = np.linalg.norm(res.K, 2)
    assert k_max * (1 - 1e-9) <= norm <= k_max  # ... so it is active, and tight
    # K is the exact LQR gain of the raised effort weight (not a clipped or scaled-down gain) ...
    np.testing.assert_allclose(res.K, lqr_gain(L1, L2, Q, res.R)[0], rtol=1e-12, atol=1e-14)
    # ... and a slightly smaller weight would break the bound: ρ is the smallest that meets it
    assert np.linalg.norm(lqr_gain(L1, L2, Q, res.R * (1 - 1e-6))[0], 2) > k_max


def test_unreachable_bound_and_missing_integral_action_raise():
    # open-loop unstable modes need a minimum gain however large R is
    L1, L2 = closed_loop_blocks(np.diag([2.0, 2.0]), np.eye(2))
    with pytest.raises(ValueError, match="k_max = 0.5"):
        lqr_pi(L1, L2, np.eye(4), np.eye(2), 0.5)
    assert np.linalg.norm(lqr_pi(L1, L2, np.eye(4), np.eye(2), 50.0).K, 2) < 50.0
    # a rank-deficient B has a transmission zero at s = 0: no PI can integrate that channel's error away
    L1, L2 = closed_loop_blocks(np.zeros((2, 2)), np.array([[1.0, 0.0], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="no stabilising solution"):
        lqr_pi(L1, L2, np.eye(4), np.eye(2), 5.0)
    with pytest.raises(ValueError, match="positive"):
        bryson_weights(np.array([1.0, 0.0]))


def test_controller_gains_lqr_resolves_to_a_lyapunov_judged_gain_set():
    cfg = load_config(None, ["controller.gains=lqr"])
    assert cfg.controller.gains == "lqr"
    gs = resolve_gains(cfg)
    assert gs.source == "lqr" and gs.certificate_ok and gs.alpha > 0
    np.testing.assert_array_equal(gs.K, lqr_design(cfg, plant_from_config(cfg)).K)
    # P from the Lyapunov equation of J_K (like decoupled), normalised to λ_max = 1; not the Riccati S
    assert np.linalg.eigvalsh(gs.P)[-1] == pytest.approx(1.0)
    assert np.linalg.norm(gs.K, 2) <= cfg.design.k_max


@pytest.mark.loopback
def test_paper_scenario_flown_with_lqr_gains_converges():
    cfg = load_config(None)
    flown = fly(cfg, Variant("lqr_PI", "lqr", "off"))
    assert flown.gains.source == "lqr"
    e = flown.record.e
    last = flown.record.t >= flown.record.t[-1] - 2.0
    # from χ₀ = 60°, γ₀ = 45° with the paper's disturbance L = 0.5 rad/s: within 1° at the end on both channels
    assert np.all(np.mean(np.abs(e[last]), axis=0) < math.radians(1.0))
    assert np.all(np.abs(e[0]) > math.radians(40.0))  # it did have somewhere to go
    assert not np.any(flown.record.fallback)


@pytest.mark.parametrize(
    "override, key",
    [
        ("lqr.error_max_deg=0", "lqr.error_max_deg"),
        ("lqr.error_max_deg=181", "lqr.error_max_deg"),
        ("lqr.error_max_deg=nan", "lqr.error_max_deg"),
        ('lqr.error_max_deg="big"', "lqr.error_max_deg"),
        ("lqr.error_rate_max_deg_s=-1", "lqr.error_rate_max_deg_s"),
        ("lqr.error_rate_max_deg_s=0.05", "lqr.error_rate_max_deg_s"),
        ("lqr.q_error=1", "lqr.q_error"),
        ("controller.gains=lqi", "controller.gains"),
    ],
)
def test_a_bad_lqr_value_is_a_config_error_naming_the_key(override, key, capsys):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_config(None, [override])
    assert main(["config", "show", "--set", override]) == 2
    assert key in capsys.readouterr().err


@pytest.mark.parametrize(
    "overrides",
    [
        [],
        ["lqr.error_max_deg=0.5"],
        ["lqr.error_max_deg=180"],
        ["lqr.error_rate_max_deg_s=0.1"],
        ["lqr.error_rate_max_deg_s=1000"],
        ["design.k_max=0.5"],
    ],
)
def test_the_daemon_flies_lqr_gains_at_the_ends_of_the_lqr_bounds(overrides):
    from fcbridge.daemon.loop import ControllerDaemon
    from fcbridge.daemon.options import DaemonOptions
    from support.fakes import CaptureLink

    cfg = load_config(None, ["controller.gains=lqr", *overrides])
    daemon = ControllerDaemon(cfg, DaemonOptions(enforce_solve_budget=False), link=CaptureLink())
    try:
        K = daemon.controller.gains.K
        assert daemon.controller.gains.source == "lqr" and np.linalg.norm(K, 2) <= cfg.design.k_max
        # the parameter table carries this K (float32 on the wire)
        assert np.float32(daemon.params.value("FCB_KP11")) == np.float32(K[0, 0])
        x0, u0 = daemon.plant.trim()
        daemon.controller.reset(u0)
        tick = daemon.controller.tick(x0 + 0.1, np.zeros(2), cfg.scenario.dt_s)
        assert tick.ok and np.all(np.isfinite(tick.u))
    finally:
        daemon.close()
