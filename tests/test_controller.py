"""Tests for fcbridge.controller: the tick never raises, never emits non-finite commands, wraps course."""

import math

import numpy as np
import pytest

from fcbridge.config import Config
from fcbridge.controller import build_controller
from fcbridge.gains import plant_from_config, resolve_gains
from fcbridge.units import wrap_angle


@pytest.fixture(scope="module")
def setup():
    cfg = Config()
    plant = plant_from_config(cfg)
    return cfg, plant, resolve_gains(cfg)


@pytest.mark.parametrize(
    "x, xdot",
    [
        ([np.nan, 0.0], [0.0, 0.0]),
        ([0.0, 0.0], [np.inf, 0.0]),
        ([0.0], [0.0, 0.0]),
        ([1e308, 1e308], [0, 0]),
    ],
)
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


def test_online_tick_stays_within_limits_over_random_states(setup):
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


@pytest.mark.parametrize("comp", ["online", "off", "paper_fixed"])
def test_an_online_tick_times_its_whole_stage_2_step_and_the_solve_within_it(setup, comp):
    cfg, plant, gains = setup
    c = build_controller(cfg, gains, plant, comp)
    rng = np.random.default_rng(5)
    c.reset(np.array([0.0, 1.0]))
    for _ in range(30):
        tk = c.tick(rng.uniform([-1.0, -0.3], [1.0, 0.3]), rng.uniform(-0.2, 0.2, 2), 0.01)
        assert tk.ok
        if comp == "online":  # objective and verification come on top of the solver's call
            assert 0.0 < tk.solve_time_s < tk.stage2_time_s < tk.tick_time_s
        else:
            assert tk.solve_time_s == tk.stage2_time_s == 0.0 < tk.tick_time_s


def _independent_flags(region, K_applied, x, u, e, tau_min, plant):
    """The strict flag recomputed from the region's arrays and the plant alone (brute-force 6×6 LMI)."""
    A, B = plant.A(x, u), plant.B(x, u)
    L2 = np.vstack([-B, np.zeros((2, 2))])
    J = np.block([[A - B @ K_applied[:, :2], -B @ K_applied[:, 2:]], [np.eye(2), np.zeros((2, 2))]])
    P, T, G = region.P, np.diag(region.T), region.G
    C = -P @ L2 + G.T @ T
    S = np.block([[J.T @ P + P @ J + tau_min * P, C], [C.T, -2 * T]])
    lmi = np.linalg.eigvalsh(0.5 * (S + S.T))[-1] <= 1e-12
    Pi = np.linalg.inv(P)
    for i in range(2):
        row = K_applied[i] - G[i]
        lmi &= math.sqrt(region.level * row @ Pi @ row) + np.abs(row[:2]) @ region.d_bar <= region.rate_limits[i]
    lmi &= np.linalg.norm(K_applied, 2) <= region.k_max
    xi = np.concatenate([-plant.f(x, u), e])
    return bool(lmi), bool(xi @ P @ xi <= region.level)


@pytest.mark.parametrize("comp", ["off", "online", "paper_fixed"])
def test_certified_means_the_sector_lmi_and_the_region_hold_for_the_applied_gain(setup, comp):
    cfg, plant, gains = setup
    assert gains.region is not None
    c = build_controller(cfg, gains, plant, comp)
    rng = np.random.default_rng(5)
    seen = {True: 0, False: 0}
    for _ in range(300):
        # states from inside E (tiny errors at trim) to far outside it
        scale = 10.0 ** rng.uniform(-4, 0)
        x = scale * rng.uniform([-1, -0.5], [1, 0.5])
        u = np.array([scale * rng.uniform(-0.5, 0.5), 1.0 + scale * rng.uniform(-0.3, 0.3)])
        c.reset(u)
        tk = c.tick(x, rng.uniform(-0.1, 0.1, 2) * scale, 0.01)
        lmi, inside = _independent_flags(gains.region, gains.K + tk.delta_k, x, u, tk.e, c.certificate_tau_min, plant)
        assert tk.flags.lmi_ok == lmi and tk.flags.in_region == inside
        # certified_nominal (d = 0): also the sampled-data LMI, which holds wherever the continuous one does here
        assert tk.flags.certified_nominal == (lmi and inside and tk.flags.sampled_ok)
        # certified (the disturbance bound): never at this d̄, whose two-channel ISS level exceeds c
        assert not gains.region.iss_split_inside and not tk.certified
        seen[tk.flags.certified_nominal] += 1
    if comp == "paper_fixed":
        # the paper's ΔK makes ‖K + ΔK‖₂ exceed k_max: never certified
        assert seen[True] == 0
    else:
        assert seen[True] > 30 and seen[False] > 30


def test_the_region_flag_flips_just_past_the_level(setup):
    cfg, plant, gains = setup
    c = build_controller(cfg, gains, plant, "off")
    P, level = gains.region.P, gains.region.level
    # ξ = (0, 0, e): x on the e_γ axis scaled to V = (1 ± 1e-6) c
    direction = np.array([0.0, 1.0])
    unit = np.concatenate([np.zeros(2), -direction])
    for factor, expect in ((1 - 1e-6, True), (1 + 1e-6, False)):
        s = math.sqrt(factor * level / (unit @ P @ unit))
        # −f(x, u) = 0 needs γ̇ = 0: n_z cos φ = cos γ at φ = 0
        x = s * direction
        c.reset(np.array([0.0, math.cos(x[1])]))
        tk = c.tick(x, np.zeros(2), 0.01)
        assert tk.flags.in_region == expect and tk.flags.certified_nominal == expect


def test_without_a_region_nothing_is_ever_certified(setup):
    import dataclasses

    cfg, plant, gains = setup
    c = build_controller(cfg, dataclasses.replace(gains, region=None, region_vertices=None), plant, "off")
    c.reset(np.array([0.0, 1.0]))
    x, x_dot = np.array([1e-5, 0.0]), np.array([0.01, -0.02])
    tk = c.tick(x, x_dot, 0.01)
    assert tk.ok and not tk.certified and not tk.flags.lmi_ok and not tk.flags.in_region
    # the estimate's disturbance d̂ = ẋ̂ − f(x̂, u) is the tick's all the same, for record.csv's dhat_*
    np.testing.assert_array_equal(tk.flags.d_hat, x_dot - plant.f(x, np.array([0.0, 1.0])))


def test_a_region_designed_for_looser_limits_is_dropped(setup):
    cfg, plant, gains = setup
    tighter = cfg.replace(limits=type(cfg.limits)(roll_max_deg=30.0))
    c = build_controller(tighter, gains, plant, "off")
    assert c.region is None


def test_fixed_compensation_applies_the_configured_delta_k_within_the_gain_bound(setup):
    from fcbridge.config import ConfigError, apply_overrides, config_from_dict

    cfg, plant, gains = setup
    dk = [[0.1, -0.2, 0.05, 0.0], [0.0, 0.3, 0.0, -0.1]]
    fixed = config_from_dict(apply_overrides({}, [f"controller.delta_k_fixed={dk}"]))
    c = build_controller(fixed, gains, plant, "fixed")
    c.reset(np.array([0.1, 1.0]))
    tk = c.tick(np.array([0.2, 0.05]), np.array([0.01, 0.0]), 0.01)
    assert tk.ok and tk.source == "fixed"
    np.testing.assert_array_equal(tk.delta_k, dk)
    # ‖ΔK‖₂ just past design.k_max is refused where the controller is built, naming the key
    big = np.array(dk) / np.linalg.norm(dk, 2) * cfg.design.k_max * (1 + 1e-9)
    over = config_from_dict(apply_overrides({}, [f"controller.delta_k_fixed={big.tolist()}"]))
    with pytest.raises(ConfigError, match="controller.delta_k_fixed must have ‖ΔK‖₂ ≤ design.k_max"):
        build_controller(over, gains, plant, "fixed")
    at = config_from_dict(apply_overrides({}, [f"controller.delta_k_fixed={(big / (1 + 2e-9)).tolist()}"]))
    assert build_controller(at, gains, plant, "fixed").compensation == "fixed"
    # "fixed" without a ΔK is a config error, not a silent ΔK = 0
    with pytest.raises(ConfigError, match="controller.delta_k_fixed"):
        build_controller(cfg, gains, plant, "fixed")
