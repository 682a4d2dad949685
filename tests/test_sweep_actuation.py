"""The autopilot studies' pitch loop is not the daemon's model: actuation.pitch_delay_s delays the pitch target by
whole control periods, actuation.pitch_rate_max_deg_s bounds the pitch rate it commands, and with neither the loop is
the first-order one it always was."""

import pytest

from fcbridge.config import apply_overrides, config_from_dict
from sim.plants.aircraft import AttitudeCommand
from sim.plants.registry import build_aircraft
from sim.vehicle.pitch_loop import load_factor_for_pitch

DT = 0.01


def _fly(*overrides, ticks=40, load_factor=1.6):
    level = ["scenario.flight_path0_deg=0.0", "scenario.roll0_deg=0.0", "scenario.load_factor0=1.0"]
    config = config_from_dict(apply_overrides({}, ['actuation.mode="ardupilot"', *level, *overrides]))
    ac = build_aircraft("kinematic", config)
    targets, nz, pitch = [], [], []
    for _ in range(ticks):
        state = ac.state()
        ac.step(AttitudeCommand(0.0, load_factor, config.scenario.airspeed_m_s), DT)
        targets.append(ac.pitch_target_rad)
        nz.append(ac.load_factor_target)
        pitch.append(state.pitch_rad)
    return targets, nz, pitch, config


def test_zero_delay_and_no_rate_limit_fly_the_first_order_loop_unchanged():
    plain = _fly()
    explicit = _fly("actuation.pitch_delay_s=0.0", "actuation.pitch_rate_max_deg_s=0.0")
    assert plain[:3] == explicit[:3]


def test_a_delay_of_three_periods_acts_on_the_start_pitch_at_first_then_responds():
    plain, delayed = _fly(), _fly("actuation.pitch_delay_s=0.03")
    config = delayed[3]
    hold = load_factor_for_pitch(
        delayed[2][0], delayed[2][0], 0.0, 0.0, config.scenario.airspeed_m_s, config.actuation.pitch_time_constant_s
    )
    # the first three periods act on the start pitch (no pitch change commanded), the undelayed loop at once
    assert all(abs(x - hold) < 0.01 for x in delayed[1][:3])
    assert abs(plain[1][0] - hold) > 0.3 and abs(delayed[1][3] - hold) > 0.3


def test_the_rate_limit_bounds_the_commanded_pitch_rate():
    _, nz_limited, _, _ = _fly("actuation.pitch_rate_max_deg_s=2.0", load_factor=2.5)
    _, nz_free, _, _ = _fly(load_factor=2.5)
    # a pull-up's load factor excess is bounded by the pitch rate it commands: a slower rate, a smaller excess
    assert 1.0 < max(nz_limited) < max(nz_free)
    with pytest.raises(ValueError, match="pitch_rate_max_deg_s"):
        config_from_dict(apply_overrides({}, ["actuation.pitch_rate_max_deg_s=-1.0"]))
