"""Tests for fcbridge.daemon.profiles: the n_z → pitch outer loop and what each profile puts on the wire."""

import math
import tomllib

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.config import ConfigError, config_from_dict, config_to_toml, load_config
from fcbridge.daemon.profiles import make_profile, profile_for_heartbeat
from fcbridge.daemon.profiles.base import AutopilotSettings, TargetInputs, autopilot_settings
from fcbridge.daemon.profiles.pitch_loop import (
    ARDUPLANE_FLIGHT_PATH_GAIN,
    ARDUPLANE_LEAD_S,
    FIRST_ORDER_FLIGHT_PATH_GAIN,
    FIRST_ORDER_LEAD_S,
    PitchLoop,
    PitchLoopConfig,
)
from fcbridge.daemon.profiles.px4 import main_mode
from fcbridge.link.framing import MavCodec
from fcbridge.link.geometry import euler_from_quaternion
from fcbridge.link.messages.targets import attitude_target_from_wire
from fcbridge.units import GRAVITY_M_S2


def _inputs(**kw) -> TargetInputs:
    base = {
        "time_boot_ms": 1234,
        "roll_cmd_rad": 0.3,
        "load_factor_cmd": 1.2,
        "roll_rad": 0.25,
        "pitch_rad": 0.08,
        "yaw_rad": 1.0,
        "flight_path_rad": 0.02,
        "airspeed_m_s": 25.0,
        "dt_s": 0.01,
        "target_system": 3,
        "target_component": 1,
    }
    base.update(kw)
    return TargetInputs(**base)


def test_the_pitch_loop_starts_bumpless_from_the_measured_pitch():
    loop = PitchLoop(PitchLoopConfig(), airspeed_m_s=25.0)
    loop.reset(pitch_rad=0.08, flight_path_rad=0.02)
    # the n_z that keeps γ where it is (n cos φ = cos γ) gives back the measured pitch
    n_hold = math.cos(0.02) / math.cos(0.25)
    assert loop.step(n_hold, 0.25, 0.08, 0.02, 0.01) == pytest.approx(0.08, abs=1e-9)


def test_more_load_factor_means_more_pitch_and_the_lead_is_bounded():
    cfg = PitchLoopConfig(max_lead_rad=math.radians(5))
    loop = PitchLoop(cfg, airspeed_m_s=25.0)
    loop.reset(0.05, 0.0)
    thetas = [loop.step(3.0, 0.0, 0.05, 0.0, 0.01) for _ in range(300)]  # the aircraft does not follow
    assert np.all(np.diff(thetas) >= -1e-12) and thetas[-1] > 0.05
    # γ_c − γ is clipped at max_lead: θ_cmd ≤ γ + α̂ + (1 + k_γ) max_lead + τ_p γ̇_cmd
    feed_forward = cfg.pitch_time_constant_s * GRAVITY_M_S2 * (3.0 - 1.0) / 25.0
    assert thetas[-1] <= 0.05 + (1 + cfg.flight_path_gain) * cfg.max_lead_rad + feed_forward + 1e-6
    # and without the feed-forward the bound is the lead alone
    loop = PitchLoop(PitchLoopConfig(max_lead_rad=math.radians(5), pitch_time_constant_s=0.0), airspeed_m_s=25.0)
    loop.reset(0.05, 0.0)
    last = [loop.step(3.0, 0.0, 0.05, 0.0, 0.01) for _ in range(300)][-1]
    assert last == pytest.approx(0.05 + (1 + cfg.flight_path_gain) * cfg.max_lead_rad)


def _fly_first_order_pitch_loop(cfg: PitchLoopConfig, n_cmd, seconds: float, tau_s: float = 0.5, d=None):
    """PitchLoop in front of θ̇ = (θ_cmd − θ)/τ with γ = θ (no incidence) and γ̇ += d(t): (t, γ, γ_c) per step."""
    loop, dt, v, g = PitchLoop(cfg, airspeed_m_s=25.0), 0.01, 25.0, GRAVITY_M_S2
    gamma, gamma_c, out = 0.0, 0.0, []
    loop.reset(0.0, 0.0)
    for k in range(round(seconds / dt)):
        t = k * dt
        n = n_cmd(t, gamma)
        theta_cmd = loop.step(n, 0.0, gamma, gamma, dt)
        gamma_c += dt * g * (n - math.cos(gamma)) / v
        gamma += dt * ((theta_cmd - gamma) / tau_s + (d(k) if d is not None else 0.0))
        out.append((t, gamma, gamma_c))
    return np.array(out)


def test_with_the_rate_feed_forward_a_first_order_pitch_loop_flies_the_commanded_climb_without_lag():
    # τ_p = τ of the 0.5 s first-order loop, k_γ = 2: the feed-forward removes the lag it causes
    climb = 1.0 + 0.1 * 25.0 / GRAVITY_M_S2  # n that asks γ̇ = 0.1 rad/s
    matched = PitchLoopConfig(flight_path_gain=2.0, pitch_time_constant_s=0.5)
    with_ff = _fly_first_order_pitch_loop(matched, lambda t, _g: climb if t < 1.0 else 1.0, 3.0)
    without = _fly_first_order_pitch_loop(
        PitchLoopConfig(flight_path_gain=2.0, pitch_time_constant_s=0.0), lambda t, _g: climb if t < 1.0 else 1.0, 3.0
    )
    # γ − γ_c over the climb: the lag τ γ̇ / (1 + k_γ) without the feed-forward, (almost) none with it
    lag_with = np.abs(with_ff[:, 1] - with_ff[:, 2]).max()
    lag_without = np.abs(without[:, 1] - without[:, 2]).max()
    assert lag_without == pytest.approx(0.5 * 0.1 / 3.0, rel=0.1)
    assert lag_with < 0.1 * lag_without


def test_the_feed_forward_rejects_a_disturbance_on_a_first_order_pitch_loop_better_than_k_gamma_1_alone():
    # the controller's γ channel as a PI on −γ (the stage-1 gains at 25 m/s) and white d ~ U(−0.25, 0.25) rad/s
    rng = np.random.default_rng(7)
    d = rng.uniform(-0.25, 0.25, size=6000)
    kp, ki = 3.7739, 2.4903

    def pi_controller():
        integral = [0.0]

        def n_cmd(_t, gamma):
            integral[0] += 0.01 * -gamma
            return 1.0 + kp * -gamma + ki * integral[0]

        return n_cmd

    spread = {}
    matched = PitchLoopConfig(flight_path_gain=2.0, pitch_time_constant_s=0.5)
    for name, cfg in (("defaults", matched), ("before", PitchLoopConfig(1.0, pitch_time_constant_s=0.0))):
        run = _fly_first_order_pitch_loop(cfg, pi_controller(), 60.0, d=lambda k: d[k])
        spread[name] = float(np.std(run[run[:, 0] > 10.0, 1]))
    # on a 0.5 s first-order loop without delay: σ_γ 0.24° against 0.33° (linear analysis)
    assert spread["defaults"] < 0.8 * spread["before"]


def test_the_pitch_target_stays_inside_the_limits():
    loop = PitchLoop(PitchLoopConfig(pitch_max_rad=math.radians(20)), airspeed_m_s=25.0)
    loop.set_pitch_limits(math.radians(-10), math.radians(12))  # the autopilot's own, narrower
    loop.reset(0.2, 0.0)
    assert max(loop.step(8.0, 0.0, 0.2, 0.0, 0.01) for _ in range(500)) <= math.radians(12) + 1e-12


def test_pitch_loop_config_is_validated():
    with pytest.raises(ValueError, match="flight_path_gain"):
        PitchLoopConfig(flight_path_gain=0.0)
    with pytest.raises(ValueError, match="pitch_min"):
        PitchLoopConfig(pitch_min_rad=0.3, pitch_max_rad=0.2)
    with pytest.raises(ValueError, match="pitch_time_constant_s"):
        PitchLoopConfig(pitch_time_constant_s=-0.1)
    PitchLoopConfig(pitch_time_constant_s=0.0)  # the feed-forward off


def _wire(msgs):
    codec, rx = MavCodec(3, 191), MavCodec(255, 190)
    return [m for f in msgs for m in rx.decode(codec.encode(f))]


def test_ardupilot_targets_force_roll_and_pitch_only_and_ignore_rates_and_thrust():
    p = make_profile("ardupilot", AutopilotSettings())
    p.reset(0.08, 0.02)
    (m,) = _wire(p.targets(_inputs()))
    # attitude-ignore with the roll and pitch rate bits clear: ArduPlane forces those two angles, not yaw
    assert m.get_type() == "SET_ATTITUDE_TARGET" and m.type_mask == 0b11000100
    roll, pitch, yaw = euler_from_quaternion(m.q)
    assert roll == pytest.approx(0.3, abs=1e-6) and yaw == pytest.approx(0.0, abs=1e-6)  # never the heading
    assert pitch > 0.08  # 1.2 g at 0.25 rad of bank climbs: the pitch target rises
    assert (m.target_system, m.target_component, m.time_boot_ms) == (3, 1, 1234)


def test_ardupilot_roll_is_clipped_to_the_autopilots_limit():
    p = make_profile("ardupilot", AutopilotSettings(roll_max_deg=60))
    p.set_limits(math.radians(30), None, None)
    (m,) = _wire(p.targets(_inputs(roll_cmd_rad=1.0)))
    assert euler_from_quaternion(m.q)[0] == pytest.approx(math.radians(30), abs=1e-6)


def test_px4_targets_are_attitude_and_the_configured_thrust():
    p = make_profile("px4", AutopilotSettings(thrust=0.65))
    (m,) = _wire(p.targets(_inputs()))
    assert m.type_mask == 7 and m.thrust == 0.0  # not reported in the air yet
    p.safety.on_landed_state(mavlink.MAV_LANDED_STATE_IN_AIR)
    (m,) = _wire(p.targets(_inputs()))
    assert m.thrust == pytest.approx(0.65)  # no airspeed measured yet: the trim thrust
    assert p.in_engaged_mode(6 << 16) and not p.in_engaged_mode(3 << 16)
    cmd = p.mode_command(3, 1)
    assert (cmd.command, cmd.param1, cmd.param2) == (mavlink.MAV_CMD_DO_SET_MODE, 1, 6)
    assert main_mode((4 << 24) | (4 << 16)) == 4 and p.streams_first_s == 1.0


def test_the_fcbridge_profile_is_todays_mapping():
    p = make_profile("fcbridge", AutopilotSettings())
    nvf, att = _wire(p.targets(_inputs()))
    assert nvf.get_type() == "NAMED_VALUE_FLOAT" and nvf.name == "NZ_TGT" and nvf.value == pytest.approx(1.2)
    t = attitude_target_from_wire(att, flight_path_rad=0.02, airspeed_m_s=25.0)
    assert t.load_factor == pytest.approx(1.2, abs=1e-4) and t.pitch_rad == pytest.approx(0.02, abs=1e-6)
    assert p.lockstep and p.in_engaged_mode(15)


@pytest.mark.parametrize(
    ("autopilot", "name"),
    [
        (mavlink.MAV_AUTOPILOT_PX4, "px4"),
        (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, "ardupilot"),
        (mavlink.MAV_AUTOPILOT_GENERIC, "fcbridge"),
    ],
)
def test_the_profile_follows_the_heartbeats_autopilot_field(autopilot, name):
    assert profile_for_heartbeat(autopilot) == name


def test_an_unknown_profile_names_the_choices():
    with pytest.raises(ValueError, match="fcbridge, ardupilot, px4"):
        make_profile("betaflight", AutopilotSettings())


def _first_pitch_target(name: str, settings: AutopilotSettings) -> float:
    """θ_cmd of a profile's first target after a bumpless reset, with n_cmd 1.5 at φ = 0 (γ̇_cmd > 0)."""
    p = make_profile(name, settings)
    p.reset(0.08, 0.02)
    msgs = [
        m for m in _wire(p.targets(_inputs(roll_rad=0.0, load_factor_cmd=1.5))) if m.get_type() == "SET_ATTITUDE_TARGET"
    ]
    return euler_from_quaternion(tuple(msgs[-1].q))[1]


def _expected_pitch(k_gamma: float, tau_p: float) -> float:
    # θ_cmd = γ_c + α̂ + k_γ (γ_c − γ) + τ_p γ̇_cmd with γ_c = γ + dt γ̇_cmd, α̂ = θ − γ (pitch_loop)
    i = _inputs(roll_rad=0.0, load_factor_cmd=1.5)
    rate = GRAVITY_M_S2 * (1.5 - math.cos(i.flight_path_rad)) / 25.0
    return i.pitch_rad + i.dt_s * rate * (1.0 + k_gamma) + tau_p * rate


@pytest.mark.parametrize(
    ("name", "k_gamma", "tau_p"),
    [
        ("ardupilot", ARDUPLANE_FLIGHT_PATH_GAIN, ARDUPLANE_LEAD_S),
        ("px4", FIRST_ORDER_FLIGHT_PATH_GAIN, FIRST_ORDER_LEAD_S),
    ],
)
def test_each_profile_flies_its_own_pitch_design_unless_the_user_sets_one(name, k_gamma, tau_p):
    unset = _first_pitch_target(name, AutopilotSettings())
    assert unset == pytest.approx(_expected_pitch(k_gamma, tau_p), abs=1e-6)
    assert unset != pytest.approx(_expected_pitch(1.0, 0.3), abs=1e-4)
    user = _first_pitch_target(name, AutopilotSettings(flight_path_gain=1.0, pitch_time_constant_s=0.3))
    assert user == pytest.approx(_expected_pitch(1.0, 0.3), abs=1e-6)  # a value set wins


def test_the_pitch_design_keys_are_optional_in_the_config_and_validated_when_set():
    unset = load_config(None)
    assert unset.autopilot.flight_path_gain is None and unset.autopilot.pitch_time_constant_s is None
    assert autopilot_settings(unset).flight_path_gain is None
    text = config_to_toml(unset)
    assert "flight_path_gain =" not in text and config_from_dict(tomllib.loads(text)) == unset  # round trip
    both = ["autopilot.flight_path_gain=0.7", "autopilot.pitch_time_constant_s=0.2"]
    cfg = load_config(None, both)
    assert (cfg.autopilot.flight_path_gain, cfg.autopilot.pitch_time_constant_s) == (0.7, 0.2)
    assert config_from_dict(tomllib.loads(config_to_toml(cfg))) == cfg
    with pytest.raises(ConfigError, match="flight_path_gain"):
        load_config(None, ["autopilot.flight_path_gain=0"])
    with pytest.raises(ConfigError, match="pitch_time_constant_s"):
        load_config(None, ["autopilot.pitch_time_constant_s=-1"])
    with pytest.raises(ConfigError, match="flight_path_gain must be a number"):
        load_config(None, ['autopilot.flight_path_gain="fast"'])
