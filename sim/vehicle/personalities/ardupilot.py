"""The ardupilot personality: an ArduPlane in GUIDED as read from its sources."""

from __future__ import annotations

import enum
import math

from fcbridge.link.constants import PlaneMode, mavlink
from fcbridge.link.framing import MAVLinkMessage
from fcbridge.link.params import Int32Encoding, ParamDef, ParamType
from sim.plants.aircraft import AircraftState
from sim.vehicle.angle_targets import AngleLimitParams, AngleTargetBehaviour
from sim.vehicle.config import VehicleConfig
from sim.vehicle.energy import tecs_throttle
from sim.vehicle.guided import AngleTarget, arduplane_target_from_wire
from sim.vehicle.links import StreamGroup, StreamRates
from sim.vehicle.personalities.base import stream_groups_with
from sim.vehicle.pitch_loop import ARDUPLANE_41_SITL, PitchResponse, load_factor_for_pitch_rate
from sim.vehicle.rc_failsafe import RcLoss
from sim.vehicle.targeting import Failsafe, TargetBehaviour, TargetContext

__all__ = ["ArduPlaneMode", "ArduPlanePersonality", "ArduPlaneTargets"]

# What is modelled, and what is not:
# - SET_ATTITUDE_TARGET only in GUIDED, dropped silently elsewhere (armed or not, as ArduPlane stores it);
#   roll and pitch from q per GCS_MAVLINK_Plane::handle_set_attitude_target's mask rules, rates never used
#   as rates, thrust (bit 6 clear) as throttle: reported in VFR_HUD, while the plants hold their airspeed
#   (ArduPlane's TECS with throttle ignored). Clipped to ROLL_LIMIT_DEG and PTCH_LIM_MAX_DEG / PTCH_LIM_MIN_DEG.
# - Each forced axis is held 3 s; then ArduPlane navigates again (loiter around the guided point, TECS
#   pitch): simplified to circling at the WP_LOITER_RAD bank with pitch target 0.
# - Pitch follows the response identified on ArduPlane 4.1 SITL (pitch_loop.ARDUPLANE_41_SITL: gain 0.81,
#   delay 0.28 s, lag 0.09 s, |θ̇| ≤ 27 °/s) with γ following θ at once (the incidence held), whatever
#   PTCH2SRV_TCONST says (the SITL's response is not its first-order 0.5 s loop); roll by the plant itself.
# - No ATTITUDE_TARGET (a fixed-wing ArduPlane sends none); RAW_IMU in milli-g in RAW_SENSORS; SRn_* default
#   1 Hz per group; REQUEST_DATA_STREAM per group; SET_MESSAGE_INTERVAL ACCEPTED or FAILED, never DENIED;
#   each stream on its own schedule, so every message is stamped at its own send time.
# - Not modelled: failsafes (RC, GCS, battery), stick mixing, the quadplane, terrain, fences, missions.

_MSG = mavlink


class ArduPlaneMode(enum.IntEnum):
    """ArduPlane mode numbers (ArduPlane/mode.h) that the simulated plane flies."""

    MANUAL = 0
    CIRCLE = 1
    STABILIZE = 2
    FBWA = 5
    FBWB = 6
    CRUISE = 7
    AUTO = 10
    RTL = 11
    LOITER = 12
    GUIDED = 15


_NAVIGATING = frozenset(
    {ArduPlaneMode.CIRCLE, ArduPlaneMode.AUTO, ArduPlaneMode.RTL, ArduPlaneMode.LOITER, ArduPlaneMode.GUIDED}
)


def _mode(number: float) -> ArduPlaneMode | None:
    try:
        return ArduPlaneMode(int(number))
    except (ValueError, OverflowError):
        return None


def _base_flags(mode: ArduPlaneMode) -> int:  # type: ignore[override]
    """GCS_MAVLINK_Plane::base_mode: custom always, stick mixing (default on) adds manual input everywhere."""
    base = _MSG.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _MSG.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if mode in _NAVIGATING:
        base |= _MSG.MAV_MODE_FLAG_GUIDED_ENABLED
    if mode is not ArduPlaneMode.MANUAL:
        base |= _MSG.MAV_MODE_FLAG_STABILIZE_ENABLED
    return base


def _from_command(p1: float, p2: float, _p3: float) -> ArduPlaneMode | None:
    # only the custom-mode form is honoured (GCS_Common.cpp _set_mode_common)
    return _mode(p2) if int(p1) & _MSG.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED else None


def _from_set_mode(base: int, custom: int) -> ArduPlaneMode | None:
    return _mode(custom) if base & _MSG.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED else None


def _params(config: VehicleConfig) -> tuple[ParamDef, ...]:
    real, int32 = ParamType.REAL32, ParamType.INT32
    # the names of ArduPlane 4.5+ (degrees); the older LIM_PITCH_MAX / LIM_PITCH_MIN (cdeg) are gone after
    # its boot-time conversion, and an unknown name is not answered, as ArduPilot does
    return (
        ParamDef("PTCH_LIM_MAX_DEG", real, config.pitch_limit_max_deg, 0.0, 90.0, "Maximum pitch target", "deg"),
        ParamDef("PTCH_LIM_MIN_DEG", real, config.pitch_limit_min_deg, -90.0, 0.0, "Minimum pitch target", "deg"),
        ParamDef(
            "PTCH2SRV_TCONST", real, config.pitch_time_constant_s, 0.2, 1.0, "Pitch attitude loop time constant", "s"
        ),
        ParamDef("WP_LOITER_RAD", real, 60.0, 10.0, 1000.0, "Loiter radius (GUIDED without fresh targets)", "m"),
        ParamDef("GUID_TIMEOUT", real, 3.0, 0.1, 10.0, "GUIDED attitude target timeout (master; 3 s before)", "s"),
        ParamDef("FENCE_ACTION", int32, 1, 0, 7, "Fence action (0 report, 1 RTL, 6 Guided, 7 Guided thr pass)", ""),
        ParamDef("ARSPD_FBW_MIN", real, 9.0, 5.0, 100.0, "Minimum airspeed", "m/s"),
        ParamDef("THR_FAILSAFE", int32, 1, 0, 2, "Throttle (RC) failsafe", ""),
        ParamDef("FS_SHORT_TIMEOUT", real, 1.5, 1.0, 100.0, "RC short failsafe delay (then CIRCLE)", "s"),
        ParamDef("FS_LONG_TIMEOUT", real, 5.0, 1.0, 300.0, "RC long failsafe delay (then RTL)", "s"),
        # the simulator's, not ArduPlane's: RC loss injection (SITL's name) and the rudder's roll coupling
        ParamDef("SIM_RC_FAIL", int32, 0, 0, 2, "Simulated RC failure (0 none, 1 no pulses, 2 neutral)", ""),
        ParamDef("SIM_RUD_ROLL_DEG", real, 10.0, 0.0, 30.0, "Bank from full rudder (sideslip, dihedral)", "deg"),
        ParamDef("SIM_ENERGY", int32, 1, 0, 1, "Simulated airspeed from thrust, drag and climb; stall", ""),
        ParamDef("SIM_LANDED", int32, 0, 0, 1, "Simulated: HEARTBEAT STANDBY (not flying) while 1 (0: air start)", ""),
    )


# MAV_FRAME → the altitude is AMSL (True) or above home (False)
_ALT_FRAMES = {
    _MSG.MAV_FRAME_GLOBAL: True,
    _MSG.MAV_FRAME_GLOBAL_INT: True,
    _MSG.MAV_FRAME_GLOBAL_RELATIVE_ALT: False,
    _MSG.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: False,
}
# calc_nav_yaw_coordinated: a forced yaw drives the rudder for 3000 ms, clipped to ±4500 cd (full deflection)
_FORCED_YAW_S, _RUDDER_FULL_CD = 3.0, 4500.0
_NAMES = AngleLimitParams("PTCH_LIM_MAX_DEG", "PTCH_LIM_MIN_DEG", "PTCH2SRV_TCONST", "WP_LOITER_RAD", "ARSPD_FBW_MIN")


class ArduPlaneTargets(AngleTargetBehaviour):
    """ArduPlane GUIDED: angles from q per its mask rules, each forced axis held 3 s, then it circles."""

    names = _NAMES
    loiter_modes = frozenset({ArduPlaneMode.CIRCLE, ArduPlaneMode.AUTO, ArduPlaneMode.RTL, ArduPlaneMode.LOITER})

    def read(self, msg: MAVLinkMessage) -> AngleTarget:
        return arduplane_target_from_wire(msg)

    def __init__(self, ctx: TargetContext, guided_mode: enum.IntEnum) -> None:
        super().__init__(ctx, guided_mode)
        self._rc = RcLoss()
        self._pitch = PitchResponse(ARDUPLANE_41_SITL)
        self._pitch.push(0.0, 0.0)  # the delay line starts at the level target flown outside GUIDED
        self._pitch_target_rad = 0.0  # the target of the step being flown, entering the delay line after it

    def flying(self, armed: bool) -> bool:
        """ArduPlane's HEARTBEAT says ACTIVE exactly while is_flying() (GCS_MAVLINK_Plane::vehicle_system_status),
        armed or not. SIM_LANDED 0: the simulator's air start, flying armed or not (the scenario's initial state is
        a flight); 1: on the ground, STANDBY, so the daemon does not arm it."""
        return self._c.params.value("SIM_LANDED") == 0

    def pitch_load_factor(self, pitch_target_rad: float, s: AircraftState, roll_rad: float) -> float:
        """θ̇ of the identified response at the measured θ (its delay line fed by ``advance``), flown as
        n_z with γ̇ = θ̇ (pitch_loop.load_factor_for_pitch_rate)."""
        self._pitch_target_rad = pitch_target_rad
        rate = self._pitch.rate_rad_s(s.pitch_rad)
        return load_factor_for_pitch_rate(rate, s.flight_path_rad, roll_rad, s.airspeed_m_s)

    def advance(self, dt_s: float, boot_s: float) -> None:
        self._pitch.push(self._pitch_target_rad, dt_s)
        super().advance(dt_s, boot_s)

    def forced_timeout_s(self) -> float:
        # Plane::calc_nav_roll / calc_nav_pitch: hard-coded 3000 ms up to 4.6, GUID_TIMEOUT (default 3 s) on master
        return self._c.params.value("GUID_TIMEOUT")

    def failsafe(self, boot_s: float) -> Failsafe | None:
        """RC loss with THR_FAILSAFE on: CIRCLE after FS_SHORT_TIMEOUT, RTL after FS_LONG_TIMEOUT (armed, not MANUAL)."""
        p, cmds = self._c.params, self._c.commands
        lost = p.value("SIM_RC_FAIL") != 0 and p.value("THR_FAILSAFE") != 0
        stage = self._rc.due(lost, boot_s, (p.value("FS_SHORT_TIMEOUT"), p.value("FS_LONG_TIMEOUT")))
        if stage is None or not cmds.armed or cmds.mode in (ArduPlaneMode.MANUAL, ArduPlaneMode.RTL):
            return None
        if stage == 0:
            return None if cmds.mode is ArduPlaneMode.CIRCLE else Failsafe(ArduPlaneMode.CIRCLE, "RC short")
        return Failsafe(ArduPlaneMode.RTL, "RC long")

    def throttle(self, boot_s: float) -> float:
        """A forced throttle (bit 6 clear) while fresh, else TECS toward the height where the mode was entered."""
        forced = self._c.guided.angles.current("thrust", boot_s, self.forced_timeout_s())
        if self._c.commands.mode is self._guided_mode and forced is not None:
            return forced
        return tecs_throttle(self.energy_height_error_m(), self._energy.airspeed_m_s, self._energy.trim_airspeed_m_s)

    def on_command(self, msg: MAVLinkMessage) -> int | None:
        """MAV_CMD_GUIDED_CHANGE_ALTITUDE (COMMAND_INT, handle_command_int_guided_slew_commands): in GUIDED only
        (else FAILED), z of −1 or 0 DENIED, z AMSL (GLOBAL) or above home (GLOBAL_RELATIVE_ALT): TECS's height."""
        if msg.get_type() == "COMMAND_INT" and int(msg.command) == _MSG.MAV_CMD_DO_REPOSITION:
            return self._reposition(msg)
        if msg.get_type() != "COMMAND_INT" or int(msg.command) != _MSG.MAV_CMD_GUIDED_CHANGE_ALTITUDE:
            return None
        if self._c.commands.mode is not self._guided_mode:
            return _MSG.MAV_RESULT_FAILED
        z, frame = float(msg.z), int(msg.frame)
        if not math.isfinite(z) or z in (-1.0, 0.0) or frame not in _ALT_FRAMES:
            return _MSG.MAV_RESULT_DENIED
        self.track_mode()
        self.height_target_m = z - self._c.home_altitude_m if _ALT_FRAMES[frame] else z
        return _MSG.MAV_RESULT_ACCEPTED

    def _reposition(self, msg: MAVLinkMessage) -> int:
        """MAV_CMD_DO_REPOSITION on COMMAND_INT (4.1 handle_command_int_do_reposition; COMMAND_LONG's is
        unsupported there): a location that is not one (check_latlng, an unknown frame, a non-finite z)
        DENIED; in GUIDED (or with MAV_DO_REPOSITION_FLAGS_CHANGE_MODE) set_guided_WP, whose
        set_target_altitude_current makes z (AMSL, or above home) TECS's height. The guided point's
        horizontal position is not modelled (the plane circles where it is); a mode change by the flag
        is not modelled either: outside GUIDED, FAILED."""
        lat, lon, z, frame = int(msg.x), int(msg.y), float(msg.z), int(msg.frame)
        if abs(lat) > 900_000_000 or abs(lon) > 1_800_000_000 or not math.isfinite(z) or frame not in _ALT_FRAMES:
            return _MSG.MAV_RESULT_DENIED
        if self._c.commands.mode is not self._guided_mode:
            return _MSG.MAV_RESULT_FAILED
        self.track_mode()
        self.height_target_m = z - self._c.home_altitude_m if _ALT_FRAMES[frame] else z
        return _MSG.MAV_RESULT_ACCEPTED

    def rudder(self, boot_s: float) -> float:
        """Plane::calc_nav_yaw_coordinated: in GUIDED, for 3 s after the last forced yaw, the rudder is
        ``forced_rpy_cd.z`` — the yaw *angle* in centidegrees (−18000..18000) — clipped to ±4500 (full);
        otherwise the yaw damper's turn coordination, modelled as centred."""
        c = self._c
        angles = c.guided.angles
        if c.commands.mode is not self._guided_mode or angles.yaw_rad is None:
            return 0.0
        if not boot_s - angles.yaw_since_s < _FORCED_YAW_S:
            return 0.0
        yaw_cd = math.degrees(angles.yaw_rad) * 100.0
        return min(_RUDDER_FULL_CD, max(-_RUDDER_FULL_CD, yaw_cd)) / _RUDDER_FULL_CD

    def rudder_roll_rad(self, boot_s: float) -> float:
        """The rudder's sideslip rolls the plane through its dihedral: SIM_RUD_ROLL_DEG of bank at full rudder,
        in the rudder's direction (a simple yaw-roll coupling on the kinematic plant, which turns it)."""
        if not self._c.commands.armed:
            return 0.0
        return self.rudder(boot_s) * math.radians(self._c.params.value("SIM_RUD_ROLL_DEG"))


class ArduPlanePersonality:
    """An ArduPlane in GUIDED as read from its sources (see the notes at the top of this module)."""

    name = "ardupilot"
    autopilot = _MSG.MAV_AUTOPILOT_ARDUPILOTMEGA
    int32_encoding = Int32Encoding.C_CAST  # AP_Param sends (float)v
    guided_mode = ArduPlaneMode.GUIDED
    manual_mode = ArduPlaneMode.MANUAL
    unknown_mode_result = _MSG.MAV_RESULT_FAILED
    lockstep_capable = False
    echo_attitude_target = False
    stamp_stagger_s = 0.003
    honours_request_data_stream = True
    unknown_interval_result = _MSG.MAV_RESULT_FAILED  # ArduPilot never answers DENIED here
    companion_default_off: frozenset[int] = frozenset()

    def boot_mode(self, configured: PlaneMode) -> ArduPlaneMode:
        return ArduPlaneMode.MANUAL

    def mode_from_command(self, p1: float, p2: float, p3: float) -> ArduPlaneMode | None:
        return _from_command(p1, p2, p3)

    def mode_from_set_mode(self, base: int, custom: int) -> ArduPlaneMode | None:
        return _from_set_mode(base, custom)

    def base_flags(self, mode: enum.IntEnum) -> int:
        return _base_flags(mode)  # type: ignore[arg-type]

    def stream_groups(self) -> tuple[StreamGroup, ...]:
        return stream_groups_with(_MSG.MAVLINK_MSG_ID_RAW_IMU, echo_attitude_target=False)

    def default_rates(self) -> StreamRates:
        # ArduPlane's SRn_* defaults
        return StreamRates(raw_sensors_hz=1, extended_status_hz=1, position_hz=1, extra1_hz=1, extra2_hz=1, extra3_hz=1)

    def params(self, config: VehicleConfig) -> tuple[ParamDef, ...]:
        return _params(config)

    def target_behaviour(self, ctx: TargetContext) -> TargetBehaviour:
        return ArduPlaneTargets(ctx, ArduPlaneMode.GUIDED)
