"""The px4 personality: a PX4 fixed wing in OFFBOARD as read from its sources."""

from __future__ import annotations

import collections
import enum
import math

from fcbridge.link.constants import PlaneMode, mavlink
from fcbridge.link.framing import MAVLinkMessage
from fcbridge.link.params import Int32Encoding, ParamDef, ParamType
from sim.vehicle.angle_targets import AngleLimitParams, AngleTargetBehaviour
from sim.vehicle.config import VehicleConfig
from sim.vehicle.energy import tecs_throttle
from sim.vehicle.guided import AngleTarget, px4_target_from_wire
from sim.vehicle.links import StreamGroup, StreamRates
from sim.vehicle.personalities.base import stream_groups_with
from sim.vehicle.rc_failsafe import RcLoss
from sim.vehicle.targeting import Failsafe, TargetBehaviour, TargetContext

__all__ = ["Px4Mode", "Px4Personality", "Px4Targets", "px4_custom_mode"]

# What is modelled, and what is not:
# - OFFBOARD is refused (TEMPORARILY_REJECTED, STATUSTEXT "No offboard signal") unless the last three
#   SET_ATTITUDE_TARGETs came faster than 2 Hz and the latest within COM_OF_LOSS_T; every valid setpoint
#   counts, in any mode, as PX4's offboard_control_mode heartbeat does. Setpoints are flown only in OFFBOARD.
# - Offboard loss (no setpoint for COM_OF_LOSS_T = 1 s while in OFFBOARD) enters the COM_OBL_RC_ACT mode.
#   PX4's default is 0 = Position: for a fixed wing with no pilot on the sticks that is wings level and
#   holding the path, which is what the simulated plane does (pitch target 0); 3 (Return) and 5 (Hold)
#   circle at the NAV_LOITER_RAD bank. For companion-only flights set COM_OBL_RC_ACT to 3 or 5, as on PX4.
# - Attitude + thrust only: a body-rate setpoint (attitude bit set) is refused and counted invalid; a
#   thrust-ignore bit means thrust 0, as in PX4's fixed-wing path. Thrust is reported (VFR_HUD throttle),
#   but the plants hold their airspeed themselves, so it does not change the flight.
# - REQUEST_DATA_STREAM is ignored; streams start low and SET_MESSAGE_INTERVAL sets them. Messages are
#   stamped when sent (PX4 stamps the sample time of the uORB topic; here they differ by under one physics step).
# - The SR0_/SR1_ parameters of the vehicle stay in PX4's table (they are the vehicle's, not PX4's).

_MSG = mavlink


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of PX4: main mode in bits 16–23, sub mode in bits 24–31 (px4_custom_mode.h)."""
    return (main & 0xFF) << 16 | (sub & 0xFF) << 24


class Px4Mode(enum.IntEnum):
    """PX4 modes the simulated plane flies; the value is the packed custom_mode."""

    MANUAL = px4_custom_mode(1)
    ALTCTL = px4_custom_mode(2)
    POSCTL = px4_custom_mode(3)
    AUTO_LOITER = px4_custom_mode(4, 3)
    AUTO_RTL = px4_custom_mode(4, 5)
    AUTO_LAND = px4_custom_mode(4, 6)
    OFFBOARD = px4_custom_mode(6)
    STABILIZED = px4_custom_mode(7)


def _mode(main: float, sub: float) -> Px4Mode | None:
    if not (math.isfinite(main) and math.isfinite(sub)):
        return None
    main_i, sub_i = int(main) & 0xFF, int(sub) & 0xFF
    if main_i != 4:
        sub_i = 0  # only AUTO has sub modes
    try:
        return Px4Mode(px4_custom_mode(main_i, sub_i))
    except ValueError:
        return None


def _base_flags(mode: Px4Mode) -> int:  # type: ignore[override]
    base = _MSG.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if mode is Px4Mode.MANUAL:
        return base | _MSG.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if mode in (Px4Mode.OFFBOARD, Px4Mode.AUTO_LOITER, Px4Mode.AUTO_RTL, Px4Mode.AUTO_LAND):
        return base | _MSG.MAV_MODE_FLAG_GUIDED_ENABLED | _MSG.MAV_MODE_FLAG_STABILIZE_ENABLED
    return base | _MSG.MAV_MODE_FLAG_STABILIZE_ENABLED | _MSG.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED


def _from_command(p1: float, p2: float, p3: float) -> Px4Mode | None:
    # Commander.cpp: param1 base flags (custom must be set), param2 main mode, param3 sub mode, each a uint8
    if not (math.isfinite(p1) and int(p1) & _MSG.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
        return None
    return _mode(p2, p3)


def _from_set_mode(base: int, custom: int) -> Px4Mode | None:
    if not base & _MSG.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return None
    return _mode((custom >> 16) & 0xFF, (custom >> 24) & 0xFF)


# COM_OBL_RC_ACT (commander_params.c): 0 Position (the default), 1 Altitude, 2 Stabilized, 3 Return, 4 Land, 5 Hold
_FAILSAFE = (
    Px4Mode.POSCTL,
    Px4Mode.ALTCTL,
    Px4Mode.STABILIZED,
    Px4Mode.AUTO_RTL,
    Px4Mode.AUTO_LAND,
    Px4Mode.AUTO_LOITER,
)


def _failsafe_mode(action: int) -> Px4Mode:
    return _FAILSAFE[action] if 0 <= action < len(_FAILSAFE) else Px4Mode.POSCTL


def _params(config: VehicleConfig) -> tuple[ParamDef, ...]:
    real, int32 = ParamType.REAL32, ParamType.INT32
    return (
        ParamDef("COM_OF_LOSS_T", real, 1.0, 0.1, 60.0, "Offboard setpoint loss timeout", "s"),
        ParamDef("COM_OBL_RC_ACT", int32, 0, 0, 5, "Offboard loss action (0 Position, 3 Return, 5 Hold)", ""),
        ParamDef("FW_P_LIM_MAX", real, config.pitch_limit_max_deg, 0.0, 90.0, "Maximum pitch setpoint", "deg"),
        ParamDef("FW_P_LIM_MIN", real, config.pitch_limit_min_deg, -90.0, 0.0, "Minimum pitch setpoint", "deg"),
        ParamDef("FW_P_TC", real, config.pitch_time_constant_s, 0.2, 1.0, "Pitch attitude time constant", "s"),
        ParamDef("NAV_LOITER_RAD", real, 80.0, 25.0, 1000.0, "Loiter radius (Hold, Return)", "m"),
        ParamDef("COM_RCL_EXCEPT", int32, 0, 0, 7, "RC loss exceptions (bit 0 mission, 1 hold, 2 offboard)", ""),
        ParamDef("COM_RC_IN_MODE", int32, 0, 0, 4, "RC input mode (4 = no RC checks)", ""),
        ParamDef("COM_RC_LOSS_T", real, 0.5, 0.0, 35.0, "RC loss time threshold", "s"),
        ParamDef("NAV_RCL_ACT", int32, 2, 0, 6, "RC loss action (2 Return, 1 Hold)", ""),
        ParamDef("FW_AIRSPD_MIN", real, 10.0, 0.5, 40.0, "Minimum airspeed", "m/s"),
        # the simulator's, not PX4's: RC loss injection (ArduPilot SITL's name, the same on both personalities)
        ParamDef("SIM_RC_FAIL", int32, 0, 0, 2, "Simulated RC failure (0 none, 1 no pulses, 2 neutral)", ""),
        ParamDef("SIM_ENERGY", int32, 1, 0, 1, "Simulated airspeed from thrust, drag and climb; stall", ""),
        ParamDef("SIM_LANDED", int32, 0, 0, 1, "Simulated: EXTENDED_SYS_STATE on the ground while 1 (0: a throw)", ""),
    )


class Px4Targets(AngleTargetBehaviour):
    """PX4 OFFBOARD: the whole attitude and thrust, flown until offboard is lost; its offboard signal and failsafe."""

    names = AngleLimitParams("FW_P_LIM_MAX", "FW_P_LIM_MIN", "FW_P_TC", "NAV_LOITER_RAD", "FW_AIRSPD_MIN")
    loiter_modes = frozenset({Px4Mode.AUTO_LOITER, Px4Mode.AUTO_RTL, Px4Mode.AUTO_LAND})

    def __init__(self, ctx: TargetContext, guided_mode: enum.IntEnum) -> None:
        super().__init__(ctx, guided_mode)
        self._setpoints_s: collections.deque[float] = collections.deque(maxlen=3)
        self._rc = RcLoss()

    def read(self, msg: MAVLinkMessage) -> AngleTarget:
        return px4_target_from_wire(msg)

    def forced_timeout_s(self) -> float:
        return math.inf  # the last setpoint is flown until offboard is lost (then the failsafe mode)

    def throttle(self, boot_s: float) -> float:
        """The setpoint's thrust in OFFBOARD (fill_thrust: thrust_body[0]); PX4's own TECS elsewhere."""
        thrust = self._c.guided.angles.current("thrust", boot_s, self.forced_timeout_s())
        if self._c.commands.mode is self._guided_mode and thrust is not None:
            return thrust
        return tecs_throttle(self.energy_height_error_m(), self._energy.airspeed_m_s, self._energy.trim_airspeed_m_s)

    def in_air(self, armed: bool) -> bool:
        """SIM_LANDED 1: on the ground, armed or not (a hand launch before the throw). SIM_LANDED 0: in the
        air, armed or not: the simulator's air start, the scenario's initial state being a flight (a real
        PX4's land detector reports a disarmed plane landed, so there the pilot arms, not the daemon)."""
        return self._c.params.value("SIM_LANDED") == 0

    def note_setpoint(self, boot_s: float) -> None:
        self._setpoints_s.append(boot_s)

    def _offboard_signal(self, boot_s: float) -> bool:
        """PX4's offboard signal: a setpoint within COM_OF_LOSS_T, and the last three faster than 2 Hz."""
        t = self._setpoints_s
        return len(t) == t.maxlen and boot_s - t[-1] <= self._c.params.value("COM_OF_LOSS_T") and t[-1] - t[0] < 1.0

    def mode_refusal(self, mode: enum.IntEnum, boot_s: float) -> str | None:
        """PX4 refuses OFFBOARD without an offboard signal (modeCheck.cpp: "No offboard signal")."""
        if mode is self._guided_mode and not self._offboard_signal(boot_s):
            return "Offboard not available: No offboard signal"
        return None

    def failsafe(self, boot_s: float) -> Failsafe | None:
        """RC loss (NAV_RCL_ACT, unless COM_RC_IN_MODE 4 or OFFBOARD excepted by COM_RCL_EXCEPT bit 2); in
        OFFBOARD, COM_OF_LOSS_T without a setpoint: the COM_OBL_RC_ACT failsafe mode (counted as a timeout)."""
        c = self._c
        rc = self._rc_failsafe(boot_s)
        if rc is not None or c.commands.mode is not self._guided_mode:
            return rc
        last = self._setpoints_s[-1] if self._setpoints_s else -math.inf
        if boot_s - last <= c.params.value("COM_OF_LOSS_T"):
            return None
        c.counts.target_timeouts += 1
        return Failsafe(_failsafe_mode(int(c.params.value("COM_OBL_RC_ACT"))), "offboard lost")

    def _rc_failsafe(self, boot_s: float) -> Failsafe | None:
        p, cmds = self._c.params, self._c.commands
        checked = p.value("COM_RC_IN_MODE") != 4
        lost = checked and p.value("SIM_RC_FAIL") != 0
        if self._rc.due(lost, boot_s, (p.value("COM_RC_LOSS_T"),)) is None or not cmds.armed:
            return None
        if cmds.mode is self._guided_mode and int(p.value("COM_RCL_EXCEPT")) & 4:
            return None
        action = int(p.value("NAV_RCL_ACT"))
        return Failsafe(Px4Mode.AUTO_LOITER if action == 1 else Px4Mode.AUTO_RTL, "RC lost")


class Px4Personality:
    """A PX4 fixed wing in OFFBOARD as read from its sources (see the notes at the top of this module)."""

    name = "px4"
    autopilot = _MSG.MAV_AUTOPILOT_PX4
    int32_encoding = Int32Encoding.BYTEWISE  # mavlink_parameters.cpp copies an INT32's bytes into the float
    guided_mode = Px4Mode.OFFBOARD
    manual_mode = Px4Mode.MANUAL
    unknown_mode_result = _MSG.MAV_RESULT_FAILED
    lockstep_capable = False
    echo_attitude_target = False
    stamp_stagger_s = 0.002
    honours_request_data_stream = False  # handle_message_request_data_stream is empty in PX4
    unknown_interval_result = _MSG.MAV_RESULT_FAILED
    companion_default_off: frozenset[int] = frozenset()

    def boot_mode(self, configured: PlaneMode) -> Px4Mode:
        return Px4Mode.MANUAL

    def mode_from_command(self, p1: float, p2: float, p3: float) -> Px4Mode | None:
        return _from_command(p1, p2, p3)

    def mode_from_set_mode(self, base: int, custom: int) -> Px4Mode | None:
        return _from_set_mode(base, custom)

    def base_flags(self, mode: enum.IntEnum) -> int:
        return _base_flags(mode)  # type: ignore[arg-type]

    def stream_groups(self) -> tuple[StreamGroup, ...]:
        return stream_groups_with(_MSG.MAVLINK_MSG_ID_HIGHRES_IMU, echo_attitude_target=False)

    def default_rates(self) -> StreamRates:
        # low until asked for: the companion must SET_MESSAGE_INTERVAL
        return StreamRates(raw_sensors_hz=2, extended_status_hz=1, position_hz=2, extra1_hz=2, extra2_hz=2, extra3_hz=1)

    def params(self, config: VehicleConfig) -> tuple[ParamDef, ...]:
        return _params(config)

    def target_behaviour(self, ctx: TargetContext) -> TargetBehaviour:
        return Px4Targets(ctx, Px4Mode.OFFBOARD)
