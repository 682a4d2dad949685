"""The personalities behave as the real autopilots do where a daemon can get it wrong: ArduPlane's forced yaw on the
rudder, the autopilots' own RC failsafes, and the parameters a companion reads to respect them (core, no sockets)."""

import math

import pytest

from fcbridge.link.constants import mavlink
from fcbridge.link.geometry import quaternion_from_euler
from fcbridge.link.params import ParamType, int32_to_wire, param_value_from_wire
from sim.plants.kinematic import KinematicAircraftConfig
from sim.vehicle.links import Link
from sim.vehicle.personalities.ardupilot import ArduPlaneMode
from sim.vehicle.personalities.px4 import Px4Mode
from test_personalities import ATT_IGNORE, THR_IGNORE, Core, of

EAST = KinematicAircraftConfig(course0_rad=math.pi / 2, flight_path0_rad=0.0, roll0_rad=0.0, disturbance_level=0.0)
# ArduPlane's masks: 71 (bits 0-2 and 6) forces roll, pitch *and* yaw; 132 (attitude bit 7 with bit 2) roll and pitch
FORCES_YAW, ROLL_PITCH_ONLY = 1 | 2 | 4 | THR_IGNORE, ATT_IGNORE | 4 | THR_IGNORE


def _guided(c: Core) -> None:
    assert c.ack(400, 1) == 0
    assert c.ack(176, 1, 15) == 0


def _target(c: Core, yaw: float, mask: int):
    q = quaternion_from_euler(0.0, 0.0, yaw)
    return c.daemon.mav.set_attitude_target_encode(int(c.t * 1000), 1, 1, mask, q, 0.0, 0.0, 0.0, 0.0)


def _servo4(c: Core) -> int:
    out = c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW)
    return [m.servo4_raw for _, m in out if m.get_type() == "SERVO_OUTPUT_RAW"][0]


def _fly(c: Core, yaw: float, mask: int, seconds: float) -> None:
    """Targets at 10 Hz holding wings level, with ``yaw`` in q, physics at 100 Hz."""
    for _ in range(int(round(seconds * 10))):
        c.send(Link.COMPANION, _target(c, yaw, mask))
        c.run(0.1, step_s=0.01)


@pytest.mark.parametrize(
    ("yaw_deg", "servo4"), [(90.0, 2000), (-90.0, 1000), (20.0, 1500 + round(500 * 2000 / 4500)), (0.0, 1500)]
)
def test_ardupilot_puts_the_forced_yaw_angle_on_the_rudder_clipped_to_full(yaw_deg, servo4):
    c = Core("ardupilot", EAST)
    _guided(c)
    c.send(Link.COMPANION, _target(c, math.radians(yaw_deg), FORCES_YAW))
    assert _servo4(c) == servo4  # forced_rpy_cd.z = 100 * yaw in degrees, clipped to ±4500 cd


def test_ardupilot_leaves_the_rudder_to_coordination_with_a_roll_and_pitch_mask():
    c = Core("ardupilot", EAST)
    _guided(c)
    c.send(Link.COMPANION, _target(c, math.pi / 2, ROLL_PITCH_ONLY))
    assert _servo4(c) == 1500


def test_ardupilot_forced_rudder_lasts_3_s_and_not_outside_guided():
    c = Core("ardupilot", EAST)
    _guided(c)
    c.send(Link.COMPANION, _target(c, math.pi / 2, FORCES_YAW))
    c.run(2.9, step_s=0.01)
    assert _servo4(c) == 2000
    c.run(0.2, step_s=0.01)
    assert _servo4(c) == 1500  # the last forced yaw is older than 3 s
    c.send(Link.COMPANION, _target(c, math.pi / 2, FORCES_YAW))
    assert c.ack(176, 1, 5) == 0  # FBWA: the forced yaw is forgotten with the mode
    assert _servo4(c) == 1500


def test_the_measured_heading_in_q_flies_the_ardupilot_cross_controlled_and_a_roll_pitch_mask_does_not():
    # heading east, wings level commanded: with the heading in q the rudder is hard over, its sideslip banks
    # the plane and the course walks away; with the roll-and-pitch mask the course stays
    forced, coordinated = Core("ardupilot", EAST), Core("ardupilot", EAST)
    for c, mask in ((forced, FORCES_YAW), (coordinated, ROLL_PITCH_ONLY)):
        _guided(c)
        _fly(c, math.pi / 2, mask, 3.0)
    course = lambda c: math.degrees(c.core.aircraft_state.course_rad) - 90.0
    assert _servo4(forced) == 2000 and _servo4(coordinated) == 1500
    assert forced.core.aircraft_state.roll_rad > math.radians(5.0)
    assert course(forced) > 10.0  # turned right by the rudder
    assert abs(course(coordinated)) < 0.5


def test_the_fcbridge_and_px4_personalities_report_a_centred_rudder():
    for name in ("fcbridge", "px4"):
        c = Core(name)
        assert c.ack(400, 1) == 0
        assert _servo4(c) == 1500


# -------------------------------------------------------------------------------- parameters a companion reads


def _read(c: Core, name: str) -> list[float]:
    """The values the vehicle reports for name, decoded as its autopilot encodes integers."""
    msg = c.daemon.mav.param_request_read_encode(1, 1, name.encode(), -1)
    enc = c.core.params.int32_encoding
    replies = [m for _, m in c.send(Link.COMPANION, msg) if m.get_type() == "PARAM_VALUE"]
    return [param_value_from_wire(m.param_value, m.param_type, enc) for m in replies]


def test_ardupilot_serves_its_failsafe_and_energy_parameters_and_flies_guid_timeout():
    c = Core("ardupilot")
    for name, value in (("GUID_TIMEOUT", 3.0), ("FENCE_ACTION", 1.0), ("ARSPD_FBW_MIN", 9.0), ("THR_FAILSAFE", 1.0)):
        assert _read(c, name) == [value], name
    c.send(Link.COMPANION, c.daemon.mav.param_set_encode(1, 1, b"GUID_TIMEOUT", 1.0, 9))
    _guided(c)
    c.send(Link.COMPANION, c.target(-0.4, 0.0, THR_IGNORE))
    c.run(0.9, step_s=0.01)
    assert c.core.current_command().roll_rad == pytest.approx(-0.4, abs=1e-6)
    c.run(0.2, step_s=0.01)
    assert c.core.current_command().roll_rad != pytest.approx(-0.4, abs=1e-3)  # held GUID_TIMEOUT, then circles


def test_px4_serves_its_rc_and_offboard_parameters():
    c = Core("px4")
    expect = {"COM_RCL_EXCEPT": 0.0, "COM_RC_IN_MODE": 0.0, "COM_OBL_RC_ACT": 0.0, "COM_OF_LOSS_T": 1.0}
    for name, value in {**expect, "FW_AIRSPD_MIN": 10.0, "NAV_RCL_ACT": 2.0}.items():
        assert _read(c, name) == [value], name


# -------------------------------------------------------------------------------- the autopilots' own failsafes


def _set(c: Core, name: str, value: int) -> None:
    """PARAM_SET of an INT32 parameter, encoded as the vehicle's autopilot encodes integers."""
    wire = int32_to_wire(value, c.core.params.int32_encoding)
    c.send(Link.GCS, c.gcs.mav.param_set_encode(1, 1, name.encode(), wire, ParamType.INT32))


def test_ardupilot_rc_loss_goes_to_circle_then_rtl_on_its_own():
    c = Core("ardupilot")
    _guided(c)
    _set(c, "SIM_RC_FAIL", 1)
    out = c.run(1.4, step_s=0.01)
    assert c.core.mode is ArduPlaneMode.GUIDED
    out += c.run(0.2, step_s=0.01)
    assert c.core.mode is ArduPlaneMode.CIRCLE  # FS_SHORT_TIMEOUT 1.5 s
    out += c.run(3.5, step_s=0.01)
    assert c.core.mode is ArduPlaneMode.RTL  # FS_LONG_TIMEOUT 5 s
    texts = [m.text for m in of(out, "STATUSTEXT")]
    assert any("RC short" in t for t in texts) and any("RC long" in t for t in texts)


def test_ardupilot_without_throttle_failsafe_ignores_rc_loss():
    c = Core("ardupilot")
    _guided(c)
    _set(c, "THR_FAILSAFE", 0)
    _set(c, "SIM_RC_FAIL", 1)
    c.run(6.0, step_s=0.05)
    assert c.core.mode is ArduPlaneMode.GUIDED


def _offboard(c: Core) -> None:
    assert c.ack(400, 1) == 0
    for _ in range(3):
        c.send(Link.COMPANION, c.target(0.0, 0.0))
        c.t += 0.1
    assert c.ack(176, 1, 6) == 0


def _stream(c: Core) -> None:
    if round(c.t * 1000) % 100 == 0:
        c.send(Link.COMPANION, c.target(0.0, 0.0))


@pytest.mark.parametrize(("except_bits", "mode"), [(0, Px4Mode.AUTO_RTL), (4, Px4Mode.OFFBOARD)])
def test_px4_rc_loss_leaves_offboard_unless_com_rcl_except_allows_it(except_bits, mode):
    c = Core("px4")
    _set(c, "COM_RCL_EXCEPT", except_bits)
    _offboard(c)
    _set(c, "SIM_RC_FAIL", 1)
    c.run(1.0, step_s=0.01, every=_stream)
    assert c.core.mode is mode


def test_px4_without_rc_checks_ignores_rc_loss():
    c = Core("px4")
    _set(c, "COM_RC_IN_MODE", 4)
    _offboard(c)
    _set(c, "SIM_RC_FAIL", 1)
    c.run(1.0, step_s=0.01, every=_stream)
    assert c.core.mode is Px4Mode.OFFBOARD


# -------------------------------------------------------------------------------- energy and the stall


def _airspeed(c: Core) -> float:
    out = c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_VFR_HUD)
    return [m.airspeed for _, m in out if m.get_type() == "VFR_HUD"][0]


def _pitch_for(c: Core, pitch_deg: float, seconds: float, mask: int = THR_IGNORE, thrust: float = 0.0) -> list:
    """Targets at 10 Hz: wings level at pitch_deg; returns (airspeed, γ) after each 0.1 s."""
    trace = []
    for _ in range(int(round(seconds * 10))):
        c.send(Link.COMPANION, c.target(0.0, math.radians(pitch_deg), mask, thrust))
        c.run(0.1, step_s=0.01)
        trace.append((_airspeed(c), c.core.aircraft_state.flight_path_rad))
    return trace


def test_ardupilot_climb_with_a_forced_pitch_bleeds_airspeed_until_the_wing_stalls_and_the_nose_drops():
    c = Core("ardupilot")
    _guided(c)
    trace = _pitch_for(c, 15.0, 12.0)  # TECS holds the entry height: above it, the throttle is cut
    v_min = c.core.params.value("ARSPD_FBW_MIN")
    speeds = [v for v, _ in trace]
    # the climb costs airspeed (from the first 0.5 s on: the pitch response's delay is 0.28 s)
    assert speeds[4] < 25.0 and min(speeds) < v_min
    assert max(g for _, g in trace) > math.radians(10.0)  # it did climb
    assert trace[-1][1] < math.radians(5.0)  # stalled: n_z collapsed and the nose fell through, pitch target or not


def test_ardupilot_descent_recovers_airspeed():
    c = Core("ardupilot")
    _guided(c)
    trace = _pitch_for(c, -10.0, 4.0)
    assert trace[-1][0] > 25.5


def test_ardupilot_without_the_energy_model_holds_its_airspeed_in_a_climb():
    c = Core("ardupilot")
    _set(c, "SIM_ENERGY", 0)
    _guided(c)
    trace = _pitch_for(c, 15.0, 6.0)
    assert {round(v, 3) for v, _ in trace} == {25.0}


@pytest.mark.parametrize(("thrust", "faster"), [(1.0, True), (0.1, False)])
def test_px4_airspeed_follows_the_setpoint_thrust(thrust, faster):
    c = Core("px4")
    _offboard(c)
    trace = _pitch_for(c, 0.0, 3.0, mask=0, thrust=thrust)
    assert (trace[-1][0] > 25.5) is faster and (trace[-1][0] < 24.5) is not faster


def _change_altitude(c: Core, z: float, frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT) -> int:
    msg = c.daemon.mav.command_int_encode(
        1, 1, frame, mavlink.MAV_CMD_GUIDED_CHANGE_ALTITUDE, 0, 0, 0, 0, 0, 0, 0, 0, z
    )
    return [m.result for _, m in c.send(Link.COMPANION, msg) if m.get_type() == "COMMAND_ACK"][0]


def test_ardupilot_guided_change_altitude_moves_tecs_height_so_a_climb_keeps_its_throttle():
    c = Core("ardupilot")
    assert c.ack(400, 1) == 0
    assert _change_altitude(c, 100.0) == mavlink.MAV_RESULT_FAILED  # GUIDED only
    assert c.ack(176, 1, 15) == 0
    assert _change_altitude(c, 0.0) == mavlink.MAV_RESULT_DENIED
    assert _change_altitude(c, 100.0, frame=mavlink.MAV_FRAME_LOCAL_NED) == mavlink.MAV_RESULT_DENIED
    assert _change_altitude(c, 300.0) == mavlink.MAV_RESULT_ACCEPTED  # 300 m above home: far above
    kept = _pitch_for(c, 5.0, 4.0)
    cut = Core("ardupilot")
    _guided(cut)
    lost = _pitch_for(cut, 5.0, 4.0)
    assert kept[-1][0] > lost[-1][0] + 2.0  # with the height target above, TECS keeps the throttle up
