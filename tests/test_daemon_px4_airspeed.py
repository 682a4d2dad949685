"""Tests for fcbridge.daemon.profiles.airspeed_loop: PX4's thrust from the VFR_HUD airspeed (PI, anti-windup, limits),
alone and flown against the simulated PX4's energy model (V̇ from thrust, drag and the climb)."""

import math

import numpy as np
import pytest

from fcbridge.config import ConfigError, load_config
from fcbridge.daemon.profiles.airspeed_loop import AirspeedLoopConfig, AirspeedThrustLoop
from fcbridge.link.framing import MavCodec
from support.core_pair import fly_cores


def test_a_slow_aircraft_gets_more_thrust_and_the_integral_winds_no_further_than_the_limit():
    loop = AirspeedThrustLoop(AirspeedLoopConfig(trim_thrust=0.5, gain=0.1, integral_gain=0.03, thrust_max=0.9))
    assert loop.step(25.0, 0.1) == 0.5  # no airspeed yet: the trim thrust
    loop.measure(20.0)
    first = loop.step(25.0, 0.1)
    assert first > 0.5
    for _ in range(2000):  # 200 s 3 m/s slow: the integral pushes the thrust to the ceiling, then stops
        loop.measure(22.0)
        assert loop.step(25.0, 0.1) <= 0.9
    assert loop.thrust == 0.9 and loop.integral == pytest.approx(0.9 - 0.5 - 0.3, abs=0.01)  # not wound up
    loop.measure(5.0)  # far too slow: saturated, the integral does not move
    integral = loop.integral
    assert loop.step(25.0, 0.1) == 0.9 and loop.integral == integral
    loop.measure(30.0)  # too fast: the thrust comes off the ceiling at once
    assert loop.step(25.0, 0.1) < 0.9


def test_a_stale_or_garbage_airspeed_freezes_the_loop():
    loop = AirspeedThrustLoop(AirspeedLoopConfig())
    assert not loop.measure(math.nan) and not loop.measure(-3.0) and not loop.measure(1e6)
    loop.measure(20.0)
    loop.step(25.0, 0.5)
    integral = loop.integral
    assert loop.step(25.0, 0.6) == pytest.approx(0.5 + integral)  # 1.1 s old: proportional off, I frozen
    assert loop.integral == integral


@pytest.mark.parametrize(
    "sets",
    [
        ["autopilot.thrust_min=0.6"],
        ["autopilot.thrust_max=0.4"],
        ["autopilot.airspeed_gain=-0.1"],
        ["autopilot.airspeed_integral_gain=2"],
        ["autopilot.airspeed_trim_m_s=nan"],
    ],
)
def test_the_airspeed_loop_settings_refuse_garbage(sets):
    with pytest.raises(ConfigError):
        load_config(None, sets)


def _airspeeds(received):
    codec = MavCodec(255, 190)
    return np.array([(t, m.airspeed) for t, d in received for m in codec.decode(d) if m.get_type() == "VFR_HUD"])


@pytest.mark.loopback
@pytest.mark.timeout(240)
def test_a_climb_holds_the_airspeed_better_than_a_constant_thrust():
    # γ reference +6° at the trim airspeed: constant thrust 0.5 settles near 14 m/s in the energy model
    climb = ["scenario.flight_path_ref_deg=6", "scenario.course0_deg=0", "scenario.flight_path0_deg=0"]
    worst = {}
    for name, extra in (
        ("loop", []),
        ("constant", ["autopilot.airspeed_gain=0", "autopilot.airspeed_integral_gain=0"]),
    ):
        received: list = []
        flight = fly_cores("px4", [*climb, *extra], duration_s=30.0, received=received)
        assert flight.engaged
        v = _airspeeds(received)
        tail = v[v[:, 0] > v[-1, 0] - 10.0, 1]  # the last 10 s
        worst[name] = float(np.abs(tail - 25.0).max())
        assert np.degrees(flight.flight_path_rad[-100:]).mean() > 3.0  # it did climb
    assert worst["loop"] < 3.0 and worst["constant"] > 2.0 * worst["loop"], worst
