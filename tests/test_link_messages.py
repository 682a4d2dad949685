"""Tests for fcbridge.link.messages: the SI ⇄ wire translations of targets, telemetry and housekeeping."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from fcbridge.link.constants import (
    AUTOPILOT_COMPONENT_ID,
    COMPANION_COMPONENT_ID,
    NZ_TARGET_NAME,
    THRUST_HOLD_CRUISE,
    TYPE_MASK_ROLL_LOAD,
    PlaneMode,
    mavlink,
)
from fcbridge.link.drops import WireValueError
from fcbridge.link.framing import MavCodec
from fcbridge.link.messages.housekeeping import (
    HeartbeatInfo,
    NamedValueFloat,
    arm_command_to_wire,
    command_ack_to_wire,
    companion_heartbeat_to_wire,
    heartbeat_from_wire,
    heartbeat_to_wire,
    named_value_float_from_wire,
    named_value_float_to_wire,
    set_mode_command_to_wire,
    statustext_from_wire,
    statustext_to_wire,
)
from fcbridge.link.messages.targets import (
    attitude_target_from_wire,
    attitude_target_report_to_wire,
    attitude_target_to_wire,
)
from fcbridge.link.messages.telemetry import (
    AttitudeTelemetry,
    HomePosition,
    HudTelemetry,
    ImuTelemetry,
    PositionTelemetry,
    attitude_from_wire,
    attitude_to_wire,
    global_position_from_wire,
    global_position_to_wire,
    home_position_from_wire,
    home_position_to_wire,
    scaled_imu_from_wire,
    scaled_imu_to_wire,
    vfr_hud_from_wire,
    vfr_hud_to_wire,
)


def roundtrip(msg, src=(1, 191), dst=(1, 1)):
    tx, rx = MavCodec(*src), MavCodec(*dst)
    out = rx.decode(tx.encode(msg))
    assert len(out) == 1
    return out[0], rx


# -------------------------------------------------------------- targets


def test_level_flight_target_has_zero_pitch_rate():
    msg = attitude_target_to_wire(
        time_boot_ms=0,
        roll_rad=0.0,
        pitch_rad=0.0,
        yaw_rad=0.0,
        load_factor=1.0,
        flight_path_rad=0.0,
        airspeed_m_s=25.0,
    )
    assert msg.body_pitch_rate == 0.0 and list(msg.q) == [1.0, 0.0, 0.0, 0.0]


def test_attitude_target_wire_roundtrip():
    tx = MavCodec(1, 191)
    msg = attitude_target_to_wire(
        time_boot_ms=123450,
        roll_rad=0.6,
        pitch_rad=0.1,
        yaw_rad=2.0,
        load_factor=1.7,
        flight_path_rad=0.3,
        airspeed_m_s=25.0,
    )
    got, _ = roundtrip(msg)
    assert got.type_mask == TYPE_MASK_ROLL_LOAD == 5
    assert got.thrust == pytest.approx(THRUST_HOLD_CRUISE)
    assert (got.target_system, got.target_component) == (1, 1)
    t = attitude_target_from_wire(got, flight_path_rad=0.3, airspeed_m_s=25.0)
    assert t.time_boot_ms == 123450
    assert t.roll_rad == pytest.approx(0.6, abs=1e-6)
    assert t.pitch_rad == pytest.approx(0.1, abs=1e-6)
    assert t.yaw_rad == pytest.approx(2.0, abs=1e-6)
    assert t.load_factor == pytest.approx(1.7, abs=1e-5)
    assert t.thrust == pytest.approx(0.5)
    del tx


def test_attitude_target_report_decodes_like_the_target():
    msg = attitude_target_report_to_wire(
        time_boot_ms=10,
        roll_rad=-0.4,
        pitch_rad=0.0,
        yaw_rad=0.0,
        load_factor=0.8,
        flight_path_rad=0.0,
        airspeed_m_s=20.0,
    )
    got, _ = roundtrip(msg, src=(1, 1), dst=(1, 191))
    t = attitude_target_from_wire(got, flight_path_rad=0.0, airspeed_m_s=20.0)
    assert t.roll_rad == pytest.approx(-0.4, abs=1e-6) and t.load_factor == pytest.approx(0.8, abs=1e-5)
    assert (t.target_system, t.target_component) == (0, 0)


def test_attitude_target_to_wire_refuses_non_finite_input():
    with pytest.raises(ValueError):
        attitude_target_to_wire(
            time_boot_ms=0,
            roll_rad=math.nan,
            pitch_rad=0.0,
            yaw_rad=0.0,
            load_factor=1.0,
            flight_path_rad=0.0,
            airspeed_m_s=25.0,
        )
    with pytest.raises(ValueError):
        attitude_target_to_wire(
            time_boot_ms=0,
            roll_rad=0.0,
            pitch_rad=0.0,
            yaw_rad=0.0,
            load_factor=1.0,
            flight_path_rad=0.0,
            airspeed_m_s=0.0,
        )


def _target(**kw):
    base = dict(
        time_boot_ms=0,
        roll_rad=0.2,
        pitch_rad=0.0,
        yaw_rad=0.0,
        load_factor=1.1,
        flight_path_rad=0.0,
        airspeed_m_s=25.0,
    )
    base.update(kw)
    return attitude_target_to_wire(**base)


def test_from_wire_rejects_non_rotation_and_ignored_attitude():
    m = _target()
    m.q = [0.0, 0.0, 0.0, 0.0]
    with pytest.raises(WireValueError) as e:
        attitude_target_from_wire(m, flight_path_rad=0.0, airspeed_m_s=25.0)
    assert e.value.field == "q"
    m = _target()
    m.type_mask = 5 | 128
    with pytest.raises(WireValueError):
        attitude_target_from_wire(m, flight_path_rad=0.0, airspeed_m_s=25.0)
    m = _target()
    m.q = [1.0, math.nan, 0.0, 0.0]  # objects built in-process are not filtered by decode
    with pytest.raises(WireValueError):
        attitude_target_from_wire(m, flight_path_rad=0.0, airspeed_m_s=25.0)
    m = _target()
    m.thrust = 3.0
    with pytest.raises(WireValueError):
        attitude_target_from_wire(m, flight_path_rad=0.0, airspeed_m_s=25.0)


def test_pitch_rate_ignored_gives_roll_only_target():
    m = _target()
    m.type_mask = 5 | 2
    t = attitude_target_from_wire(m, flight_path_rad=0.0, airspeed_m_s=25.0)
    assert t.load_factor is None and t.roll_rad == pytest.approx(0.2, abs=1e-6)


def test_float32_pitch_rate_quantisation_is_small():
    # the wire carries float32: the n_z round trip error stays far below the 1 mG IMU resolution
    worst = 0.0
    for nz in np.linspace(0.0, 3.0, 31):
        m = _target(load_factor=float(nz), roll_rad=0.7, flight_path_rad=0.4)
        got, _ = roundtrip(m)
        t = attitude_target_from_wire(got, flight_path_rad=0.4, airspeed_m_s=25.0)
        worst = max(worst, abs(t.load_factor - nz))
    assert worst < 1e-5
    assert struct.calcsize("<f") == 4
    assert mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET == 82


# -------------------------------------------------------------- telemetry


def test_global_position_units_and_derived_angles():
    p = PositionTelemetry(
        time_boot_ms=5000,
        latitude_deg=-35.3632611,
        longitude_deg=149.1652301,
        altitude_msl_m=684.123,
        relative_altitude_m=100.456,
        v_north_m_s=12.5,
        v_east_m_s=21.65,
        v_down_m_s=-17.68,
        heading_rad=math.radians(60.0),
    )
    wire = global_position_to_wire(p)
    assert (wire.vx, wire.vy, wire.vz) == (1250, 2165, -1768)
    assert wire.alt == 684123 and wire.relative_alt == 100456 and wire.hdg == 6000
    got, _ = roundtrip(wire, src=(1, 1), dst=(1, 191))
    q = global_position_from_wire(got)
    assert q.v_north_m_s == pytest.approx(12.5) and q.v_down_m_s == pytest.approx(-17.68)
    assert q.latitude_deg == pytest.approx(-35.3632611, abs=1e-7)
    assert q.course_rad == pytest.approx(math.atan2(21.65, 12.5))
    assert q.flight_path_rad == pytest.approx(math.atan2(17.68, math.hypot(12.5, 21.65)))
    assert q.heading_rad == pytest.approx(math.radians(60.0))


def test_global_position_unknown_heading_and_clipped_speed():
    p = PositionTelemetry(0, 0.0, 0.0, 0.0, 0.0, 1000.0, 0.0, 0.0, None)
    wire = global_position_to_wire(p)
    assert wire.hdg == 65535 and wire.vx == 32767
    assert global_position_from_wire(wire).heading_rad is None


def test_global_position_from_wire_rejects_impossible_latitude():
    wire = global_position_to_wire(PositionTelemetry(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    wire.lat = 950_000_000
    with pytest.raises(WireValueError):
        global_position_from_wire(wire)


def test_scaled_imu_load_factor_is_minus_zacc_over_1000():
    wire = scaled_imu_to_wire(ImuTelemetry(7, 0.1, 0.0, -1.234, 0.01, -0.02, 0.3))
    assert wire.zacc == -1234 and wire.xacc == 100 and wire.ygyro == -20
    got, _ = roundtrip(wire, src=(1, 1), dst=(1, 191))
    imu = scaled_imu_from_wire(got)
    assert imu.load_factor == pytest.approx(1.234) and imu.gyro_z_rad_s == pytest.approx(0.3)


def test_attitude_roundtrip_and_non_finite_rejection():
    a = AttitudeTelemetry(99, 0.1, -0.2, 3.0, 0.01, 0.02, -0.03)
    got, _ = roundtrip(attitude_to_wire(a), src=(1, 1), dst=(1, 191))
    b = attitude_from_wire(got)
    assert b.time_boot_ms == 99 and b.roll_rad == pytest.approx(0.1) and b.yaw_rate_rad_s == pytest.approx(-0.03)
    wire = attitude_to_wire(a)
    wire.roll = math.nan
    with pytest.raises(WireValueError):
        attitude_from_wire(wire)


def test_vfr_hud_and_home_and_named_value_and_statustext():
    hud, _ = roundtrip(vfr_hud_to_wire(HudTelemetry(25.0, 20.0, math.radians(-90.0), 0.5, 684.0, 3.0)), src=(1, 1))
    h = vfr_hud_from_wire(hud)
    assert hud.heading == 270 and hud.throttle == 50 and h.climb_m_s == pytest.approx(3.0)
    home, _ = roundtrip(home_position_to_wire(HomePosition(-35.363261, 149.16523, 584.0)), src=(1, 1))
    hp = home_position_from_wire(home)
    assert hp.latitude_deg == pytest.approx(-35.363261, abs=1e-7) and hp.altitude_msl_m == pytest.approx(584.0)
    nv, _ = roundtrip(named_value_float_to_wire(NamedValueFloat(42, NZ_TARGET_NAME, 1.2345)))
    v = named_value_float_from_wire(nv)
    assert v == NamedValueFloat(42, "NZ_TGT", pytest.approx(1.2345))
    st, _ = roundtrip(statustext_to_wire(4, "x" * 80), src=(1, 1))
    sev, text = statustext_from_wire(st)
    assert sev == 4 and text == "x" * 50
    with pytest.raises(ValueError):
        named_value_float_to_wire(NamedValueFloat(0, "NAME_TOO_LONG", 1.0))


# -------------------------------------------------------------- housekeeping


def test_heartbeat_roundtrip_decodes_armed_and_custom_mode():
    armed_guided = HeartbeatInfo(
        mavlink.MAV_TYPE_FIXED_WING,
        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        PlaneMode.GUIDED,
        mavlink.MAV_STATE_ACTIVE,
    )
    got, _ = roundtrip(heartbeat_to_wire(armed_guided), src=(1, AUTOPILOT_COMPONENT_ID))
    hb = heartbeat_from_wire(got)
    assert hb == armed_guided and hb.armed and hb.custom_mode_enabled
    disarmed = heartbeat_from_wire(heartbeat_to_wire(HeartbeatInfo(1, 3, 0, PlaneMode.MANUAL, 3)))
    assert not disarmed.armed and not disarmed.custom_mode_enabled


def test_companion_heartbeat_is_an_active_onboard_controller_without_a_mode():
    got, _ = roundtrip(companion_heartbeat_to_wire())
    assert got.get_srcComponent() == COMPANION_COMPONENT_ID
    hb = heartbeat_from_wire(got)
    assert (hb.mav_type, hb.autopilot) == (mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID)
    assert (hb.base_mode, hb.custom_mode, hb.system_status) == (0, 0, mavlink.MAV_STATE_ACTIVE)
    assert got.mavlink_version == 3


def test_set_mode_and_arm_commands_address_the_autopilot():
    got, _ = roundtrip(set_mode_command_to_wire(1, AUTOPILOT_COMPONENT_ID, PlaneMode.GUIDED))
    assert (got.target_system, got.target_component, got.command) == (1, 1, mavlink.MAV_CMD_DO_SET_MODE)
    assert (got.param1, got.param2) == (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15.0)
    assert (got.param3, got.param4, got.param5, got.param6, got.param7, got.confirmation) == (0, 0, 0, 0, 0, 0)
    arm, _ = roundtrip(arm_command_to_wire(1, AUTOPILOT_COMPONENT_ID))
    assert (arm.command, arm.param1, arm.param2) == (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)
    disarm, _ = roundtrip(arm_command_to_wire(1, AUTOPILOT_COMPONENT_ID, arm=False))
    assert disarm.param1 == 0.0


def test_command_ack_is_addressed_to_the_requester():
    got, _ = roundtrip(
        command_ack_to_wire(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_UNSUPPORTED, target_system=255, target_component=190
        )
    )
    assert (got.command, got.result) == (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_UNSUPPORTED)
    assert (got.target_system, got.target_component, got.progress, got.result_param2) == (255, 190, 0, 0)
