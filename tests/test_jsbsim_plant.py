"""Tests for sim.plants.jsbsim_plant against real JSBSim: trim, inner-loop step responses, telemetry, the closed loop."""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np
import pytest

from fcbridge.config import load_config
from sim.closed_loop import Variant, fly
from sim.plants.aircraft import AircraftState, AttitudeCommand
from sim.plants.jsbsim_aircraft import JsbsimAircraft
from sim.plants.jsbsim_config import JsbsimAircraftConfig, jsbsim_rate_for
from sim.plants.jsbsim_inner_loops import (
    JsbsimInnerLoopGains,
    LoopIntegrators,
    LoopMeasurement,
    PidGains,
    inner_loops,
    pid_step,
)
from sim.plants.jsbsim_plant import jsbsim_aircraft_from_config
from sim.plants.jsbsim_properties import Props

pytestmark = pytest.mark.jsbsim

SCENARIO = Path(__file__).resolve().parents[1] / "sim" / "plants" / "jsbsim.toml"
DT = 0.01
V = 25.0


def _fly(ac: JsbsimAircraft, command: AttitudeCommand, duration_s: float) -> tuple[np.ndarray, list[AircraftState]]:
    states = [ac.state()]
    for _ in range(int(round(duration_s / DT))):
        states.append(ac.step(command, DT))
    return np.array([s.time_s for s in states]), states


def _rise_overshoot(t: np.ndarray, y: np.ndarray, y0: float, y1: float) -> tuple[float, float]:
    """10–90 % rise time (s) and overshoot (% of the step)."""
    d = (y - y0) / (y1 - y0)
    assert d.max() >= 0.9, "the response never reached 90 % of the step"
    rise = float(t[np.argmax(d >= 0.9)] - t[np.argmax(d >= 0.1)])
    return rise, max(0.0, 100.0 * (float(d.max()) - 1.0))


@pytest.fixture(scope="module")
def level() -> JsbsimAircraft:
    """One aircraft trimmed wings level at 25 m/s, reset by each test (one JSBSim executive for the module)."""
    return JsbsimAircraft(JsbsimAircraftConfig(flight_path0_rad=0.0, roll0_rad=0.0, airspeed_m_s=V))


# ---- pure inner-loop math --------------------------------------------------------------------------------------


def test_pid_integral_held_while_saturated_and_released_when_error_reverses():
    g = PidGains(kp=1.0, ki=2.0, kd=0.0, u_min=-1.0, u_max=1.0)
    u, i = pid_step(g, 0.5, 2.0, 0.0, 0.01)  # 0.5 + 2 > 1: saturated, error pushing further out
    assert u == 1.0 and i == 0.5
    u, i = pid_step(g, 0.5, -0.1, 0.0, 0.01)  # error back inside: integrates again
    assert i == pytest.approx(0.5 - 0.002) and u == pytest.approx(0.5 - 0.1)
    u, i = pid_step(g, 0.3, 0.0, 0.0, 0.01)  # bumpless: zero error returns the stored integral
    assert u == 0.3 and i == 0.3


def test_inner_loop_signs_follow_jsbsim_conventions():
    gains = JsbsimInnerLoopGains()
    zero = LoopIntegrators(0.0, 0.0, 0.0, 0.5)
    m = LoopMeasurement(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, V)
    s, _ = inner_loops(gains, zero, AttitudeCommand(0.2, 1.0, V), m, 0.005)
    assert s.aileron > 0.0 and s.rudder < 0.0  # roll right; the interconnect yaws the nose right with it
    s, _ = inner_loops(gains, zero, AttitudeCommand(0.0, 1.2, V), m, 0.005)
    assert s.elevator < 0.0  # more g: trailing edge up (JSBSim's + elevator is nose down)
    s, _ = inner_loops(gains, zero, AttitudeCommand(0.0, 1.0, V), dataclasses.replace(m, sideslip_rad=0.05), 0.005)
    assert s.rudder < 0.0  # wind from the right: yaw the nose right (JSBSim's + rudder is nose left)
    s, _ = inner_loops(gains, zero, AttitudeCommand(0.0, 1.0, V + 2.0), m, 0.005)
    assert s.throttle > 0.5


# ---- configuration ---------------------------------------------------------------------------------------------


def test_non_integer_rate_ratio_is_rejected():
    with pytest.raises(ValueError, match="whole number"):
        JsbsimAircraftConfig(rate_hz=120.0, control_dt_s=0.01)
    assert jsbsim_rate_for(0.01) == pytest.approx(200.0)
    assert jsbsim_rate_for(1.0 / 60.0) == pytest.approx(120.0)
    JsbsimAircraftConfig(rate_hz=120.0, control_dt_s=1.0 / 60.0)  # 2 steps per period: accepted


def test_step_rejects_a_period_that_is_not_whole_jsbsim_steps(level):
    level.reset()
    with pytest.raises(ValueError, match="whole number"):
        level.step(AttitudeCommand(0.0, 1.0, V), 0.0123)


@pytest.mark.parametrize(
    "command",
    [AttitudeCommand(math.nan, 1.0, V), AttitudeCommand(0.0, math.inf, V), AttitudeCommand(0.0, 1.0, -math.inf)],
)
def test_non_finite_command_is_rejected(level, command):
    level.reset()
    with pytest.raises(ValueError, match="non-finite"):
        level.step(command, DT)


def test_extreme_finite_command_is_clipped_and_never_raises(level):
    level.reset()
    _, states = _fly(level, AttitudeCommand(10.0, 50.0, 1e6), 2.0)
    c = level.config
    assert level.command == AttitudeCommand(c.roll_limit_rad, c.load_factor_max, c.airspeed_max_m_s)
    assert all(all(math.isfinite(v) for v in dataclasses.astuple(s)) for s in states)


def test_from_config_builds_the_documented_scenario():
    cfg = load_config(SCENARIO)
    ac = jsbsim_aircraft_from_config(cfg)
    s = ac.state()
    assert ac.config.rate_hz == pytest.approx(200.0) and ac.config.steps_per_control == 2
    assert ac.trim.steady and ac.trim.mode == 5
    assert math.degrees(s.course_rad) == pytest.approx(cfg.scenario.course0_deg, abs=1e-6)
    assert math.degrees(s.flight_path_rad) == pytest.approx(cfg.scenario.flight_path0_deg, abs=1e-6)
    assert math.degrees(s.roll_rad) == pytest.approx(cfg.scenario.roll0_deg, abs=1e-3)
    assert s.airspeed_m_s == pytest.approx(cfg.scenario.airspeed_m_s, abs=1e-6)
    assert s.load_factor == pytest.approx(cfg.scenario.load_factor0, abs=0.01)  # cos γ0 / cos φ0
    del ac
    with pytest.raises(ValueError, match="unknown"):
        jsbsim_aircraft_from_config(cfg, wingspan_m=3.0)
    with pytest.raises(ValueError, match="whole number"):
        jsbsim_aircraft_from_config(cfg, rate_hz=120.0)


# ---- trim ------------------------------------------------------------------------------------------------------


def test_trim_holds_steady_level_flight_at_the_scenario_airspeed(level):
    s0 = level.reset()
    assert level.trim.steady and level.trim.mode == 1
    t, states = _fly(level, AttitudeCommand(0.0, level.trim.load_factor, V), 5.0)
    gamma = np.array([s.flight_path_rad for s in states])
    assert np.max(np.abs(np.degrees(gamma))) < 0.1
    assert np.max(np.abs(np.degrees(np.diff(gamma) / DT))) < 0.1  # |γ̇| < 0.1 °/s
    assert max(abs(math.degrees(s.roll_rad)) for s in states) < 0.2
    assert max(abs(s.airspeed_m_s - V) for s in states) < 0.05
    assert max(abs(s.load_factor - 1.0) for s in states) < 0.005
    assert s0.down_m == pytest.approx(-level.config.altitude_m, abs=0.01)


def test_trim_holds_the_scenario_climbing_turn():
    """JSBSim's turn trim aligns heading with ground track and leaves β ≈ 0.6°; the yaw loop then
    coordinates the turn, and γ drifts ≈ 0.11° in 5 s (measured) with n_z and throttle near the trim."""
    ac = JsbsimAircraft(JsbsimAircraftConfig())  # defaults: χ0 60°, γ0 4°, φ0 30°, 25 m/s
    assert ac.trim.steady
    _, states = _fly(ac, AttitudeCommand(ac.config.roll0_rad, ac.trim.load_factor, V), 5.0)
    gamma = np.degrees([s.flight_path_rad for s in states])
    assert np.max(np.abs(gamma - 4.0)) < 0.2
    assert np.max(np.abs(np.diff(gamma) / DT)) < 0.1  # |γ̇| < 0.1 °/s
    assert max(abs(math.degrees(s.roll_rad) - 30.0) for s in states) < 0.2
    assert max(abs(s.airspeed_m_s - V) for s in states) < 0.1
    # a steady coordinated turn: χ̇ = g tan φ / V
    chi_rate = math.radians(math.degrees(states[-1].course_rad - states[0].course_rad)) / 5.0
    assert chi_rate == pytest.approx(9.80665 * math.tan(math.radians(30.0)) / V * math.cos(math.radians(4.0)), rel=0.02)


def test_untrimmable_climb_falls_back_imposes_gamma0_and_prints_nothing(capfd, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    ac = JsbsimAircraft(JsbsimAircraftConfig(flight_path0_rad=math.radians(10.0)))  # J3Cub holds ≈ 4.5° here
    s = ac.state()
    assert not ac.trim.steady and "not steady" in ac.trim.note
    assert math.degrees(s.flight_path_rad) == pytest.approx(10.0, abs=1e-6)
    assert math.degrees(s.course_rad) == pytest.approx(60.0, abs=1e-6)
    _fly(ac, AttitudeCommand(0.0, 1.0, V), 0.5)
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # JSBSim's trim chatter went to the log, not to the process's stdout
    assert list(tmp_path.iterdir()) == []  # and no output files in the working directory


def test_reset_returns_the_same_initial_state(level):
    a = level.reset()
    _fly(level, AttitudeCommand(0.3, 1.2, V + 3.0), 2.0)
    b = level.reset()
    np.testing.assert_allclose(dataclasses.astuple(a), dataclasses.astuple(b), rtol=0, atol=1e-9)


# ---- inner-loop step responses (documented bounds, measured at 25 m/s in the comments) ---------------------------


@pytest.mark.parametrize("roll_deg", [30.0, -30.0])
def test_roll_step_meets_bounds(level, roll_deg):
    """0 → ±30° with n_z = 1/cos φ: measured rise 0.53 s, overshoot 2.9 %, inside ±2° after 0.71 s, |β| ≤ 2.4°."""
    level.reset()
    phi = math.radians(roll_deg)
    t, states = _fly(level, AttitudeCommand(phi, 1.0 / math.cos(phi), V), 5.0)
    roll = np.degrees([s.roll_rad for s in states])
    rise, overshoot = _rise_overshoot(t, roll, 0.0, roll_deg)
    assert rise < 0.8
    assert overshoot < 10.0
    assert np.all(np.abs(roll[t >= 1.5] - roll_deg) < 2.0)
    assert abs(roll[-1] - roll_deg) < 0.5
    assert max(abs(s.airspeed_m_s - V) for s in states) < 1.0


def test_roll_step_keeps_sideslip_small(level):
    level.reset()
    phi = math.radians(30.0)
    beta_max = 0.0
    for _ in range(300):
        level.step(AttitudeCommand(phi, 1.0 / math.cos(phi), V), DT)
        beta_max = max(beta_max, abs(level.get(Props.BETA)))
    assert math.degrees(beta_max) < 4.0


def test_load_factor_step_tracks(level):
    """n_z 1 → 1.3 wings level: measured rise 0.28 s, overshoot 5.2 %, within ±0.03 g after 0.35 s."""
    level.reset()
    t, states = _fly(level, AttitudeCommand(0.0, 1.3, V), 1.5)
    nz = np.array([s.load_factor for s in states])
    rise, overshoot = _rise_overshoot(t, nz, 1.0, 1.3)
    assert rise < 0.5
    assert overshoot < 10.0
    assert np.all(np.abs(nz[t >= 0.6] - 1.3) < 0.03)
    assert max(abs(math.degrees(s.roll_rad)) for s in states) < 1.0


def test_airspeed_held_in_a_turn_and_tracks_a_step(level):
    """Measured: |V − 25| ≤ 0.4 m/s entering and holding a 30° level turn; 25 → 28 m/s: rise 2.9 s (full
    throttle), overshoot 7.5 %, inside ±1 m/s after 3.1 s and ±0.3 m/s after 4.0 s."""
    level.reset()
    phi = math.radians(30.0)
    _, states = _fly(level, AttitudeCommand(phi, 1.0 / math.cos(phi), V), 10.0)
    assert max(abs(s.airspeed_m_s - V) for s in states) < 1.0
    level.reset()
    t, states = _fly(level, AttitudeCommand(0.0, 1.0, 28.0), 15.0)
    speed = np.array([s.airspeed_m_s for s in states])
    assert np.all(np.abs(speed[t >= 6.0] - 28.0) < 1.0)
    assert abs(speed[-1] - 28.0) < 0.2


# ---- telemetry -------------------------------------------------------------------------------------------------


def test_course_flight_path_and_ned_velocity_are_consistent(level):
    level.reset()
    phi = math.radians(30.0)
    _, states = _fly(level, AttitudeCommand(phi, 1.25, V), 4.0)
    pos = np.array([[s.north_m, s.east_m, s.down_m] for s in states])
    vel = np.array([[s.v_north_m_s, s.v_east_m_s, s.v_down_m_s] for s in states])
    for s in states:
        assert s.course_rad == pytest.approx(math.atan2(s.v_east_m_s, s.v_north_m_s), abs=1e-12)
        assert s.flight_path_rad == pytest.approx(
            math.atan2(-s.v_down_m_s, math.hypot(s.v_north_m_s, s.v_east_m_s)), abs=1e-12
        )
        assert math.sqrt(s.v_north_m_s**2 + s.v_east_m_s**2 + s.v_down_m_s**2) == pytest.approx(
            s.airspeed_m_s, rel=1e-6
        )  # no wind: ground and air velocity agree
        assert -math.pi < s.yaw_rad <= math.pi
    # the start-relative position is the integral of the NED velocity (trapezoid at the control period)
    integrated = pos[0] + np.concatenate([[np.zeros(3)], np.cumsum(0.5 * DT * (vel[1:] + vel[:-1]), axis=0)])
    assert np.max(np.abs(integrated - pos)) < 0.1
    assert states[-1].flight_path_rad > 0.0 and states[-1].course_rad > states[0].course_rad  # climbing right turn


# ---- the project's controller flying it -------------------------------------------------------------------------


@pytest.mark.parametrize("compensation", ["online", "off"])
@pytest.mark.loopback
def test_controller_converges_from_the_documented_scenario(compensation):
    """Measured: online ΔK |χ| < 2° from 5.2 s, |γ| < 1° from 6.3 s, |V − 25| ≤ 0.62 m/s; fixed K 5.7 s, 7.2 s,
    0.82 m/s. The assertion leaves margin: both must hold from 12 s to the end of the 20 s run."""
    cfg = load_config(SCENARIO)
    rec = fly(cfg, Variant(compensation, cfg.controller.gains, compensation), plant="jsbsim").record
    assert np.all(np.isfinite(rec.u))
    t, chi, gamma, speed = rec.t[1:], np.degrees(rec.x[1:, 0]), np.degrees(rec.x[1:, 1]), rec.airspeed_m_s[1:]
    t_a, chi_a, gamma_a = np.array(t), np.abs(chi), np.abs(gamma)
    assert t_a[-1] == pytest.approx(20.0)
    assert np.all(chi_a[t_a >= 12.0] < 2.0) and np.all(gamma_a[t_a >= 12.0] < 1.0)
    assert chi_a[-1] < 0.5 and gamma_a[-1] < 0.25
    assert max(abs(v - cfg.scenario.airspeed_m_s) for v in speed) < 2.0


@pytest.mark.parametrize("before", [None, "1"])
def test_building_an_aircraft_leaves_the_process_environment_as_it_was(monkeypatch, before):
    # the plant used to set JSBSIM_DEBUG=0 for the whole process
    if before is None:
        monkeypatch.delenv("JSBSIM_DEBUG", raising=False)
    else:
        monkeypatch.setenv("JSBSIM_DEBUG", before)
    JsbsimAircraft(JsbsimAircraftConfig(flight_path0_rad=0.0, roll0_rad=0.0, airspeed_m_s=V))
    assert os.environ.get("JSBSIM_DEBUG") == before
