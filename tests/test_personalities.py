"""Tests for sim.vehicle.personalities: each autopilot's streams, stamps, modes, targets and timeouts, on the core (no sockets)."""

from __future__ import annotations

import math
from typing import Any

import pytest

from fcbridge.config import ConfigError
from fcbridge.link.constants import mavlink
from fcbridge.link.framing import MavCodec
from fcbridge.link.geometry import quaternion_from_euler
from fcbridge.link.params import Int32Encoding, ParamType, int32_to_wire
from fcbridge.orchestrate.defaults import AUTOPILOTS
from fcbridge.units import GRAVITY_M_S2
from sim.plants.kinematic import KinematicAircraft, KinematicAircraftConfig
from sim.vehicle.config import VehicleConfig
from sim.vehicle.core import VehicleCore
from sim.vehicle.links import Link
from sim.vehicle.personalities import get_personality, personality_for, personality_names
from sim.vehicle.personalities.px4 import Px4Mode, px4_custom_mode
from sim.vehicle.pitch_loop import ARDUPLANE_41_SITL, PitchResponse, load_factor_for_pitch, loiter_bank_rad
from sim.vehicle.telemetry import vehicle_uid

ATT_IGNORE, THR_IGNORE = 128, 64
# a level start, so pitch and flight path begin at 0
LEVEL = KinematicAircraftConfig(course0_rad=0.0, flight_path0_rad=0.0, roll0_rad=0.0, disturbance_level=0.0)


class Core:
    """A VehicleCore of one personality with a GCS and a companion codec, clocks driven by hand."""

    def __init__(self, autopilot: str, aircraft: KinematicAircraftConfig = LEVEL, **cfg: Any) -> None:
        cfg.setdefault("companion_url", "udpin:127.0.0.1:0")
        cfg.setdefault("gcs_url", "udpout:127.0.0.1:9")
        self.config = VehicleConfig(autopilot=autopilot, **cfg)
        self.aircraft = KinematicAircraft(aircraft)
        self.core = VehicleCore(self.config, self.aircraft, wall_clock_unix=lambda: 1_700_000_000.0)
        self.gcs = MavCodec(255, 190)
        self.daemon = MavCodec(1, 191)
        self.rx = {Link.GCS: MavCodec(255, 190), Link.COMPANION: MavCodec(1, 191)}
        self.t = 100.0  # wall and boot time move together (real time)

    def decode(self, out) -> list[tuple[Link, Any]]:
        return [(o.link, m) for o in out for m in self.rx[o.link].decode(o.frame)]

    def send(self, link: Link, msg) -> list[tuple[Link, Any]]:
        codec = self.gcs if link is Link.GCS else self.daemon
        return self.decode(self.core.receive(link, codec.encode(msg), boot_s=self.t, wall_s=self.t))

    def command(self, cmd: int, *params: float, link: Link = Link.COMPANION) -> list[tuple[Link, Any]]:
        p = list(params) + [0.0] * (7 - len(params))
        codec = self.gcs if link is Link.GCS else self.daemon
        return self.send(link, codec.mav.command_long_encode(1, 1, cmd, 0, *p))

    def ack(self, cmd: int, *params: float, link: Link = Link.COMPANION) -> int:
        return [m.result for _, m in self.command(cmd, *params, link=link) if m.get_type() == "COMMAND_ACK"][0]

    def service(self) -> list[tuple[Link, Any]]:
        return self.decode(self.core.service(boot_s=self.t, wall_s=self.t))

    def run(self, seconds: float, step_s: float = 0.001, every=None) -> list[tuple[float, Link, Any]]:
        """Advance in steps: physics at 100 Hz once armed, service every step; returns (t, link, msg)."""
        out = []
        end = self.t + seconds
        next_phys = self.t
        while self.t < end - 1e-12:
            if every is not None:
                every(self)
            if self.core.armed and self.t >= next_phys - 1e-12:
                out += [
                    (self.t, lk, m) for lk, m in self.decode(self.core.step_physics(0.01, boot_s=self.t, wall_s=self.t))
                ]
                next_phys += 0.01
            out += [(self.t, lk, m) for lk, m in self.service()]
            self.t += step_s
        return out

    def target(self, roll: float, pitch: float, mask: int = 0, thrust: float = 0.5):
        q = quaternion_from_euler(roll, pitch, 0.0)
        return self.daemon.mav.set_attitude_target_encode(int(self.t * 1000), 1, 1, mask, q, 0.0, 0.0, 0.0, thrust)


def of(msgs, kind: str, link: Link | None = None) -> list:
    return [m for *_, lk, m in msgs if m.get_type() == kind and (link is None or lk is link)]


# -------------------------------------------------------------------------------- registry and config


def test_the_cli_choices_are_the_registered_personalities():
    assert personality_names() == AUTOPILOTS
    with pytest.raises(ValueError, match="ardupilot"):
        get_personality("apm")


def test_only_the_fcbridge_personality_may_run_lockstep():
    personality_for(VehicleConfig(autopilot="fcbridge", lockstep=True))
    for name in ("ardupilot", "px4"):
        with pytest.raises(ConfigError, match="real time only"):
            personality_for(VehicleConfig(autopilot=name, lockstep=True))
    with pytest.raises(ConfigError, match="autopilot"):
        personality_for(VehicleConfig(autopilot="inav"))


# -------------------------------------------------------------------------------- the pitch loop


def test_pitch_loop_holds_level_flight_and_turns_a_pitch_error_into_load_factor():
    assert load_factor_for_pitch(0.0, 0.0, 0.0, 0.0, 25.0, 0.5) == pytest.approx(1.0)
    # level bank φ: n_z = 1 / cos φ holds the path
    assert load_factor_for_pitch(0.0, 0.0, 0.0, math.radians(60), 25.0, 0.5) == pytest.approx(2.0)
    up = load_factor_for_pitch(math.radians(5), 0.0, 0.0, 0.0, 25.0, 0.5)
    assert up == pytest.approx(1.0 + 25.0 * math.radians(5) / (GRAVITY_M_S2 * 0.5))
    assert load_factor_for_pitch(math.radians(-5), 0.0, 0.0, 0.0, 25.0, 0.5) < 1.0


@pytest.mark.parametrize("tau", [0.3, 0.5, 0.8])
def test_px4_pitch_follows_a_first_order_response_with_the_configured_time_constant(tau):
    c = Core("px4", pitch_time_constant_s=tau, load_factor_max=8.0, load_factor_min=-2.0)
    c.ack(400, 1)
    theta_c = math.radians(10)
    for _ in range(3):  # the offboard signal before OFFBOARD
        c.send(Link.COMPANION, c.target(0.0, 0.0, thrust=0.6))
        c.t += 0.1
    assert c.ack(176, 1, 6) == 0

    def feed(core: Core) -> None:
        if round(core.t * 1000) % 50 == 0:  # 20 Hz targets
            core.send(Link.COMPANION, core.target(0.0, theta_c, thrust=0.6))

    c.run(tau, every=feed)
    # after one time constant a first-order loop has covered 1 − 1/e of the step
    frac = c.aircraft.state().pitch_rad / theta_c
    assert frac == pytest.approx(1.0 - math.exp(-1.0), abs=0.04)


@pytest.mark.parametrize("theta_deg", [5.0, -5.0, 10.0])
def test_ardupilot_pitch_follows_the_response_identified_on_its_sitl(theta_deg):
    # the flight path with it (kinematic: θ = γ), whatever PTCH2SRV_TCONST says
    c = Core("ardupilot", pitch_time_constant_s=0.5, load_factor_max=8.0, load_factor_min=-2.0)
    c.ack(400, 1)
    c.ack(176, 1, 15)
    theta_c, model, trace = math.radians(theta_deg), PitchResponse(ARDUPLANE_41_SITL), []
    model.push(0.0, 0.0)  # level before the step

    def feed(core: Core) -> None:
        if round(core.t * 1000) % 10 == 0:
            core.send(Link.COMPANION, core.target(0.0, theta_c, THR_IGNORE))
            trace.append((core.aircraft.state().pitch_rad, model.step(theta_c, 0.01)))

    c.run(2.0, every=feed)
    flown, expected = zip(*trace)
    # the delay: nothing moves for 0.28 s; then the rate limit, then 0.81 of the step (ArduPlane's steady error)
    assert max(abs(x) for x in flown[:25]) < math.radians(0.05)
    # the two apart by at most two physics steps at the rate limit (the delay line is fed after each step, and
    # the trace is sampled before it)
    assert max(abs(a - b) for a, b in zip(flown, expected)) <= 2 * 0.01 * ARDUPLANE_41_SITL.rate_max_rad_s + 1e-6
    assert flown[-1] == pytest.approx(ARDUPLANE_41_SITL.gain * theta_c, abs=math.radians(0.1))
    assert c.aircraft.state().flight_path_rad == pytest.approx(flown[-1], abs=1e-9)
    # |θ̇| ≤ 27 °/s: over 0.1 s (ten samples, ± one physics step) no more than 0.11 s of it
    assert max(abs(b - a) for a, b in zip(flown, flown[10:])) <= 0.11 * ARDUPLANE_41_SITL.rate_max_rad_s


# -------------------------------------------------------------------------------- streams and stamps


def test_ardupilot_streams_each_group_at_1_hz_until_asked_and_raw_imu_in_milli_g():
    c = Core("ardupilot")
    out = c.run(3.0, step_s=0.002)
    for kind in ("ATTITUDE", "GLOBAL_POSITION_INT", "RAW_IMU", "SYS_STATUS", "VFR_HUD"):
        n = len(of(out, kind, Link.COMPANION))
        assert 3 <= n <= 4, (kind, n)
    assert not of(out, "SCALED_IMU") and not of(out, "ATTITUDE_TARGET")
    imu = of(out, "RAW_IMU")[-1]
    assert imu.zacc == -1000 and imu.xacc == 0  # parked: 1 g, in milli-g
    assert c.ack(511, 30, 20_000) == 0  # ATTITUDE at 50 Hz: ACCEPTED
    out = c.run(1.0, step_s=0.002)
    assert 49 <= len(of(out, "ATTITUDE", Link.COMPANION)) <= 51
    assert c.ack(511, 9999, 20_000) == 4  # FAILED, never DENIED, for a message it cannot send


def test_ardupilot_honours_request_data_stream_per_group():
    c = Core("ardupilot")
    c.send(Link.COMPANION, c.daemon.mav.request_data_stream_encode(1, 1, 10, 25, 1))  # EXTRA1 = ATTITUDE
    out = c.run(1.0, step_s=0.002)
    assert 24 <= len(of(out, "ATTITUDE", Link.COMPANION)) <= 26
    assert len(of(out, "GLOBAL_POSITION_INT", Link.COMPANION)) <= 2


def test_ardupilot_stamps_each_message_when_it_is_sent_never_a_shared_stamp():
    c = Core("ardupilot")
    for mid in (30, 33, 27):  # ATTITUDE, GLOBAL_POSITION_INT, RAW_IMU at 20 Hz
        assert c.ack(511, mid, 50_000) == 0
    out = c.run(2.0, step_s=0.001)
    att = {m.time_boot_ms for m in of(out, "ATTITUDE", Link.COMPANION)}
    pos = {m.time_boot_ms for m in of(out, "GLOBAL_POSITION_INT", Link.COMPANION)}
    imu = {m.time_usec // 1000 for m in of(out, "RAW_IMU", Link.COMPANION)}
    assert len(att) >= 38 and not att & pos and not att & imu and not pos & imu
    # stamps are the send time
    t_att = [
        (round(t * 1000), m.time_boot_ms) for t, lk, m in out if m.get_type() == "ATTITUDE" and lk is Link.COMPANION
    ]
    assert all(a == b for a, b in t_att)


def test_fcbridge_keeps_the_shared_stamp_of_the_lockstep_set():
    c = Core("fcbridge", companion_rates=None)
    out = c.run(0.5, step_s=0.01)
    att = {m.time_boot_ms for m in of(out, "ATTITUDE", Link.COMPANION)}
    imu = {m.time_boot_ms for m in of(out, "SCALED_IMU", Link.COMPANION)}
    assert att and att == imu
    # the ground-station extras are not on the companion link until asked for
    assert not of(out, "GPS_RAW_INT", Link.COMPANION) and of(c.run(1.2, step_s=0.01), "GPS_RAW_INT", Link.GCS)


def test_px4_ignores_request_data_stream_and_sends_highres_imu_in_m_s2():
    c = Core("px4")
    before = len(of(c.run(1.0, step_s=0.002), "ATTITUDE", Link.COMPANION))
    c.send(Link.COMPANION, c.daemon.mav.request_data_stream_encode(1, 1, 0, 50, 1))
    out = c.run(1.0, step_s=0.002)
    assert before <= 3 and len(of(out, "ATTITUDE", Link.COMPANION)) <= 3  # 2 Hz, as before the request
    imu = of(out, "HIGHRES_IMU")[-1]
    assert imu.zacc == pytest.approx(-9.80665) and imu.time_usec > 0
    assert c.ack(511, 105, 10_000) == 0  # HIGHRES_IMU at 100 Hz by interval
    assert 95 <= len(of(c.run(1.0, step_s=0.001), "HIGHRES_IMU", Link.COMPANION)) <= 101


# -------------------------------------------------------------------------------- ardupilot: modes and targets


def test_ardupilot_heartbeat_and_mode_results():
    c = Core("ardupilot")
    hb = of(c.service(), "HEARTBEAT")[0]
    assert (hb.autopilot, hb.custom_mode) == (3, 0) and hb.base_mode & 1
    assert c.ack(176, 1, 12) == 0  # LOITER exists in this ArduPlane
    assert c.ack(176, 1, 42) == 4  # an unknown mode: FAILED
    assert c.ack(176, 1, 15) == 0
    c.t += 1.0
    hb = of(c.service(), "HEARTBEAT")[0]
    assert hb.custom_mode == 15 and hb.base_mode & 8  # GUIDED_ENABLED


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_heartbeat_says_active_while_flying_by_each_autopilots_rule(autopilot):
    # ArduPlane: ACTIVE exactly while is_flying(), armed or not (the air start flies; SIM_LANDED 1 stands on the
    # ground); PX4 and fcbridge: ACTIVE while armed
    c = Core(autopilot)
    status = lambda: of(c.service(), "HEARTBEAT")[0].system_status  # noqa: E731
    active, standby = mavlink.MAV_STATE_ACTIVE, mavlink.MAV_STATE_STANDBY
    assert status() == (active if autopilot == "ardupilot" else standby)
    if autopilot == "ardupilot":
        c.send(Link.COMPANION, c.gcs.mav.param_set_encode(1, 1, b"SIM_LANDED", 1, ParamType.INT32))
        c.t += 1.0
        assert status() == standby
        c.send(Link.COMPANION, c.gcs.mav.param_set_encode(1, 1, b"SIM_LANDED", 0, ParamType.INT32))
    assert c.ack(400, 1) == 0
    c.t += 1.0
    assert status() == active


def test_ardupilot_takes_roll_and_pitch_from_q_ignores_rates_and_drops_targets_outside_guided_silently():
    c = Core("ardupilot")
    c.ack(400, 1)
    out = c.send(Link.COMPANION, c.target(0.3, 0.1, 5 | THR_IGNORE))  # MANUAL: dropped, no STATUSTEXT
    assert not of([(0, *x) for x in out], "STATUSTEXT") and c.core.counters().targets_ignored == 1
    c.ack(176, 1, 15)
    c.send(Link.COMPANION, c.target(0.3, 0.1, 5 | THR_IGNORE))
    cmd = c.core.current_command()
    assert cmd.roll_rad == pytest.approx(0.3, abs=1e-6)
    assert cmd.load_factor > 1.0 / math.cos(0.3)  # pitching up from level
    # attitude ignored, only the roll-rate bit clear: roll still comes from q, pitch does not
    c.send(Link.COMPANION, c.target(-0.2, 0.3, ATT_IGNORE | 2 | 4 | THR_IGNORE))
    assert c.core.current_command().roll_rad == pytest.approx(-0.2, abs=1e-6)


def test_ardupilot_answers_its_current_parameter_names_and_not_the_retired_ones():
    c = Core("ardupilot")
    read = lambda name: [
        m.param_value
        for _, m in c.send(Link.COMPANION, c.daemon.mav.param_request_read_encode(1, 1, name.encode(), -1))
        if m.get_type() == "PARAM_VALUE"
    ]
    assert read("ROLL_LIMIT_DEG") == [60.0] and read("PTCH_LIM_MAX_DEG") == [20.0]
    assert read("LIM_ROLL_CD") == [] and read("LIM_PITCH_MAX") == []  # ArduPilot does not answer an unknown name


def test_ardupilot_clips_to_its_limits():
    c = Core("ardupilot", roll_limit_deg=45.0)
    c.ack(400, 1)
    c.ack(176, 1, 15)
    c.send(Link.COMPANION, c.target(math.radians(70), math.radians(40), THR_IGNORE))
    cmd = c.core.current_command()
    assert cmd.roll_rad == pytest.approx(math.radians(45))
    assert c.core.params.value("PTCH_LIM_MIN_DEG") == -25.0

    def feed(core: Core) -> None:
        if round(core.t * 1000) % 50 == 0:
            core.send(Link.COMPANION, core.target(math.radians(70), math.radians(40), THR_IGNORE))

    c.run(2.5, every=feed)  # the pitch settles at the identified response's gain × PTCH_LIM_MAX_DEG (20°)
    assert c.aircraft.state().pitch_rad == pytest.approx(
        ARDUPLANE_41_SITL.gain * math.radians(20), abs=math.radians(0.5)
    )


def test_ardupilot_drops_forced_attitude_after_3_s_and_circles():
    c = Core("ardupilot")
    c.ack(400, 1)
    c.ack(176, 1, 15)
    c.send(Link.COMPANION, c.target(-0.4, 0.0, THR_IGNORE))
    out = c.run(2.9, step_s=0.01)
    assert c.core.current_command().roll_rad == pytest.approx(-0.4, abs=1e-6)
    out += c.run(0.2, step_s=0.01)
    loiter = min(loiter_bank_rad(25.0, 60.0), math.radians(60.0))
    assert c.core.current_command().roll_rad == pytest.approx(loiter)
    assert c.core.counters().target_timeouts >= 1
    assert [m.text for m in of(out, "STATUSTEXT") if "ompanion" not in m.text] == []  # silent, as ArduPlane


# -------------------------------------------------------------------------------- px4: offboard rules


def test_px4_heartbeat_packs_the_main_mode_in_bits_16_to_23():
    c = Core("px4")
    hb = of(c.service(), "HEARTBEAT")[0]
    assert hb.autopilot == 12 and hb.custom_mode == px4_custom_mode(1) == 1 << 16
    assert c.ack(176, 1, 4, 3) == 0  # AUTO.LOITER (Hold)
    assert c.core.mode is Px4Mode.AUTO_LOITER


def test_px4_refuses_offboard_until_setpoints_stream_faster_than_2_hz():
    c = Core("px4")
    c.ack(400, 1)
    out = c.command(176, 1, 6)
    assert [m.result for _, m in out if m.get_type() == "COMMAND_ACK"] == [1]  # TEMPORARILY_REJECTED
    assert any("No offboard signal" in m.text for _, m in out if m.get_type() == "STATUSTEXT")
    for _ in range(3):  # 1 Hz is not enough
        c.send(Link.COMPANION, c.target(0.0, 0.0))
        c.t += 1.0
    c.t -= 0.9
    assert c.ack(176, 1, 6) == 1
    for _ in range(3):  # 5 Hz is
        c.send(Link.COMPANION, c.target(0.0, 0.0))
        c.t += 0.2
    assert c.ack(176, 1, 6) == 0 and c.core.engaged


def test_px4_flies_attitude_and_thrust_and_a_thrust_ignore_bit_means_zero_thrust():
    c = Core("px4")
    c.ack(400, 1)
    for _ in range(3):
        c.send(Link.COMPANION, c.target(0.2, 0.05, thrust=0.6))
        c.t += 0.1
    c.ack(176, 1, 6)
    c.send(Link.COMPANION, c.target(0.2, 0.05, thrust=0.6))
    assert c.core.current_command().roll_rad == pytest.approx(0.2, abs=1e-6)
    hud = lambda: [m.throttle for _, m in c.command(512, 74) if m.get_type() == "VFR_HUD"][0]
    assert hud() == 60
    c.send(Link.COMPANION, c.target(0.2, 0.05, THR_IGNORE))
    assert hud() == 0
    # a body-rate setpoint is not modelled: refused, counted invalid
    c.send(Link.COMPANION, c.target(0.2, 0.05, ATT_IGNORE))
    assert c.core.counters().targets_invalid == 1


def test_px4_loses_offboard_after_com_of_loss_t_and_enters_position_mode():
    c = Core("px4")
    c.ack(400, 1)

    def stream(core: Core) -> None:
        if round(core.t * 1000) % 100 == 0:
            core.send(Link.COMPANION, core.target(0.3, 0.0))

    c.run(0.5, every=stream)
    assert c.ack(176, 1, 6) == 0
    c.run(1.0, every=stream)
    assert c.core.mode is Px4Mode.OFFBOARD
    out = c.run(1.2, step_s=0.01)  # the stream stops
    assert c.core.mode is Px4Mode.POSCTL and not c.core.engaged
    assert any("offboard lost" in m.text for m in of(out, "STATUSTEXT"))
    assert c.core.current_command().roll_rad == 0.0  # Position mode without a pilot: wings level


def test_px4_offboard_loss_action_hold_circles():
    c = Core("px4")
    c.ack(400, 1)
    hold = int32_to_wire(5, Int32Encoding.BYTEWISE)  # PX4's integers travel bytewise
    c.send(Link.COMPANION, c.gcs.mav.param_set_encode(1, 1, b"COM_OBL_RC_ACT", hold, ParamType.INT32))
    for _ in range(3):
        c.send(Link.COMPANION, c.target(0.0, 0.0))
        c.t += 0.1
    c.ack(176, 1, 6)
    c.run(1.5, step_s=0.01)
    assert c.core.mode is Px4Mode.AUTO_LOITER
    assert c.core.current_command().roll_rad == pytest.approx(loiter_bank_rad(25.0, 80.0))


# -------------------------------------------------------------------------------- what MAVSDK needs (every personality)


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_autopilot_version_advertises_mission_int_and_a_uid_from_the_system_id(autopilot):
    c = Core(autopilot)
    av = [m for _, m in c.command(512, 148) if m.get_type() == "AUTOPILOT_VERSION"][0]
    assert av.capabilities & 4 and av.capabilities & 8192  # MISSION_INT, MAVLINK2
    assert av.uid == vehicle_uid(1)[0] != 0 and list(av.uid2) == vehicle_uid(1)[1]
    other = Core(autopilot, system_id=2)
    av2 = [
        m
        for _, m in other.send(Link.GCS, other.gcs.mav.command_long_encode(2, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0))
        if m.get_type() == "AUTOPILOT_VERSION"
    ][0]
    assert av2.uid != av.uid


@pytest.mark.parametrize(
    "autopilot, encoding, flag",
    [
        ("fcbridge", Int32Encoding.C_CAST, mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST),
        ("ardupilot", Int32Encoding.C_CAST, mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST),
        ("px4", Int32Encoding.BYTEWISE, mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE),
    ],
)
def test_integer_parameters_travel_as_the_autopilot_sends_them_and_autopilot_version_says_how(
    autopilot, encoding, flag
):
    # ArduPilot sends (float)v, PX4 the integer's bytes (mavlink_parameters.cpp): MAVSDK and MAVProxy decode a
    # PX4's NAV_RCL_ACT 2 as 1073741824 if it comes as the float 2.0
    c = Core(autopilot)
    both = mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    av = [m for _, m in c.command(512, 148) if m.get_type() == "AUTOPILOT_VERSION"][0]
    assert av.capabilities & both == flag
    name = "SR0_EXTRA1" if autopilot != "px4" else "NAV_RCL_ACT"
    req = c.gcs.mav.param_request_read_encode(1, 1, name.encode(), -1)
    pv = next(m for _, m in c.send(Link.GCS, req) if m.get_type() == "PARAM_VALUE")
    assert pv.param_type == ParamType.INT32 and pv.param_value == int32_to_wire(
        int(c.core.params.value(name)), encoding
    )
    set_ = c.gcs.mav.param_set_encode(1, 1, name.encode(), int32_to_wire(3, encoding), ParamType.INT32)
    c.send(Link.GCS, set_)
    assert c.core.params.value(name) == 3


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_missions_download_empty_and_an_upload_is_refused(autopilot):
    c = Core(autopilot)
    out = c.send(Link.GCS, c.gcs.mav.mission_request_list_encode(1, 1, 0))
    assert [m.count for _, m in out if m.get_type() == "MISSION_COUNT"] == [0]
    assert c.send(Link.GCS, c.gcs.mav.mission_ack_encode(1, 1, 0, 0)) == []  # taken quietly
    out = c.send(Link.GCS, c.gcs.mav.mission_count_encode(1, 1, 3, 0))
    assert [(lk, m.type) for lk, m in out if m.get_type() == "MISSION_ACK"] == [(Link.GCS, 3)]  # UNSUPPORTED


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_ground_station_messages_are_streamed_and_grantable(autopilot):
    c = Core(autopilot)
    for mid in (24, 32, 147, 245, 242):  # GPS_RAW_INT, LOCAL_POSITION_NED, BATTERY_STATUS, EXTENDED_SYS_STATE, HOME
        assert c.ack(511, mid, 200_000, link=Link.GCS) == 0, mid
    out = c.run(1.0, step_s=0.005)
    for kind in ("GPS_RAW_INT", "LOCAL_POSITION_NED", "BATTERY_STATUS", "EXTENDED_SYS_STATE", "HOME_POSITION"):
        assert len(of(out, kind, Link.GCS)) >= 4, kind
    sys_status = of(out, "SYS_STATUS", Link.GCS)[-1]
    mag = 4
    assert sys_status.onboard_control_sensors_present & mag and sys_status.onboard_control_sensors_health & mag
    assert 0 < sys_status.voltage_battery < 60_000 and 0 <= sys_status.battery_remaining <= 100
    # before arming: ON_GROUND, except PX4's air start (SIM_LANDED 0: in the air armed or not, so the
    # daemon's --engage may arm it)
    assert of(out, "EXTENDED_SYS_STATE")[-1].landed_state == (2 if autopilot == "px4" else 1)


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_parked_before_arming_then_in_the_air_with_the_scenario_state(autopilot):
    start = KinematicAircraftConfig()  # the paper's 25 m/s, 45° climb, 60° bank
    c = Core(autopilot, aircraft=start)
    c.ack(511, 245, 100_000, link=Link.GCS)
    out = c.run(1.0, step_s=0.005)
    gpi = of(out, "GLOBAL_POSITION_INT", Link.GCS)
    assert gpi and all((m.vx, m.vy, m.vz) == (0, 0, 0) for m in gpi) and len({(m.lat, m.lon) for m in gpi}) == 1
    att = of(out, "ATTITUDE", Link.GCS)[-1]
    assert (att.roll, att.pitch) == (0.0, 0.0)
    c.ack(400, 1)
    out = c.run(0.5, step_s=0.005)
    gpi = of(out, "GLOBAL_POSITION_INT", Link.GCS)[-1]
    assert math.hypot(gpi.vx, gpi.vy, gpi.vz) / 100.0 == pytest.approx(25.0, abs=0.1)
    assert of(out, "EXTENDED_SYS_STATE")[-1].landed_state == 2  # IN_AIR


def test_serve_refuses_lockstep_for_a_real_autopilot_personality(capsys):
    from sim.serve import main

    assert main(["--autopilot", "ardupilot", "--lockstep", "--listen", "udpin:127.0.0.1:0", "--gcs", "none"]) == 2
    assert "real time only" in capsys.readouterr().err


def test_the_autopilot_choice_reaches_the_vehicle_process_and_implies_real_time():
    from fcbridge.orchestrate.options import RunOptions
    from fcbridge.orchestrate.vehicle_process import VehicleArgs

    argv = VehicleArgs(autopilot="px4").argv()
    assert argv[argv.index("--autopilot") + 1] == "px4"
    assert "--autopilot" not in VehicleArgs().argv()
    assert not RunOptions().paced_by_wall_clock and not RunOptions(autopilot="fcbridge").paced_by_wall_clock
    assert RunOptions(autopilot="ardupilot").paced_by_wall_clock


@pytest.mark.jsbsim
def test_the_pitch_loop_flies_jsbsim_to_a_pitch_target_through_its_load_factor_inner_loops():
    from fcbridge.config import load_config
    from sim.plants.registry import build_aircraft, get_plant

    scenario = load_config(str(get_plant("jsbsim").scenario), [])
    aircraft = build_aircraft("jsbsim", scenario)
    rate = 1.0 / scenario.scenario.dt_s
    core = VehicleCore(
        VehicleConfig(
            autopilot="ardupilot",
            companion_url="udpin:127.0.0.1:0",
            gcs_url=None,
            control_rate_hz=rate,
            physics_rate_hz=rate,
        ),
        aircraft,
    )
    daemon, t, dt = MavCodec(1, 191), 0.0, 1.0 / rate

    def send(msg) -> None:
        core.receive(Link.COMPANION, daemon.encode(msg), boot_s=t, wall_s=t)

    send(daemon.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    send(daemon.mav.command_long_encode(1, 1, 176, 0, 1, 15, 0, 0, 0, 0, 0))
    pitch_c, roll_c = math.radians(8.0), 0.3
    for k in range(int(4.0 / dt)):
        if k % 5 == 0:
            send(
                daemon.mav.set_attitude_target_encode(
                    int(t * 1000), 1, 1, THR_IGNORE | 7, quaternion_from_euler(roll_c, pitch_c, 0.0), 0, 0, 0, 0
                )
            )
        core.step_physics(dt, boot_s=t, wall_s=t)
        t += dt
    s = aircraft.state()  # ArduPlane's identified response leaves 1 − gain of the step (the daemon's integrator's)
    assert s.pitch_rad == pytest.approx(ARDUPLANE_41_SITL.gain * pitch_c, abs=math.radians(1.0))
    assert s.roll_rad == pytest.approx(roll_c, abs=math.radians(2.0))
