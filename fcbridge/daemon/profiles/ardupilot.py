"""ArduPlane in GUIDED: roll and pitch angles in SET_ATTITUDE_TARGET's q, thrust ignored, the load factor through a pitch outer loop.

What ArduPlane does with it (ArduPlane/GCS_Mavlink.cpp handle_set_attitude_target, mode_guided.cpp /
Attitude.cpp calc_nav_roll / calc_nav_pitch / calc_nav_yaw_coordinated; read from 4.1 to 4.5+, flown on the
4.1 SITL): in GUIDED it takes the angles the type_mask selects from q as forced angles for 3 s after the
last message, clipped to its roll and pitch limits, and ignores body rates; with type_mask bit 6 set it
ignores thrust and TECS keeps the throttle. The mask here forces roll and pitch only
(TYPE_MASK_ANGLES_ONLY): a forced yaw would go onto the rudder as an angle. After 3 s without a target
its own navigation takes over again. The daemon streams at the control rate (far inside 3 s), never
disarms, and on exit puts the vehicle back in a configured mode (default: the one it was in).
Roll and pitch limits: the autopilot's LIM_ROLL_CD / LIM_PITCH_MAX / LIM_PITCH_MIN (centidegrees; 4.5+:
ROLL_LIMIT_DEG / PTCH_LIM_MAX_DEG / PTCH_LIM_MIN_DEG in degrees) when it answers, else the config's.

Not modelled here (nor by the scripted peer the tests fly): TECS keeps changing throttle underneath the
pitch target toward the altitude where GUIDED was entered, so the airspeed the controller assumes
constant varies; stall prevention narrows the roll limit at low airspeed; a geofence, a failsafe or the
pilot's mode switch ends GUIDED at any time (the daemon then sees the mode in the HEARTBEAT and holds).
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.daemon.profiles.base import (
    AutopilotSettings,
    TargetInputs,
    level_attitude_target,
    set_mode_command,
)
from fcbridge.daemon.profiles.limits import LimitReader
from fcbridge.daemon.profiles.pitch_loop import ARDUPLANE_FLIGHT_PATH_GAIN, ARDUPLANE_LEAD_S, PitchLoop, PitchLoopConfig
from fcbridge.daemon.profiles.safety import ArduPlaneSafety
from fcbridge.link.constants import PlaneMode
from fcbridge.link.geometry import quaternion_from_euler
from fcbridge.link.params import Int32Encoding

__all__ = ["LIMIT_PARAMS", "REPOSITION_PERIOD_S", "TYPE_MASK_ANGLES_ONLY", "ArduPilotProfile", "reposition_here"]

# Which angles ArduPlane forces (GCS_Mavlink.cpp / GCS_MAVLink_Plane.cpp handle_set_attitude_target: the same
# logic in every version read, from 3.x through 4.1 — the SITL's 8c959c4e — to 4.5+ with OFFBOARD_GUIDED): it inverts type_mask and keeps bits 0–2 and 7; with
# ATTITUDE_IGNORE (bit 7) clear and all three rate bits set it forces roll, pitch *and* yaw; with bit 7
# set, each rate bit left clear forces that one angle. A forced yaw goes straight onto the rudder
# (Attitude.cpp calc_nav_yaw_coordinated: commanded_rudder = forced_rpy_cd.z, the angle in centidegrees,
# for 3 s), so the mask forces roll and pitch only: bit 7, bit 2 (yaw), bit 6 (thrust: TECS keeps the
# throttle). Yaw stays with ArduPlane's yaw controller and its turn coordination (KFF_RDDRMIX), checked on
# the 4.1 SITL: the rudder within 50 µs of trim. q also carries ψ = 0, so a version that took all three
# angles would centre the rudder rather than put the heading on it.
TYPE_MASK_ANGLES_ONLY = (
    mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)  # = 196
# TECS's height demand in GUIDED is the guided waypoint's altitude (ModeGuided::_enter: where GUIDED was
# entered): with the pitch forced and the thrust ignored it cuts the throttle in any climb above it (on the
# 4.1 SITL, +4° of pitch for 12 s: 24 → 12 m/s). MAV_CMD_DO_REPOSITION (COMMAND_INT) in GUIDED sets the
# guided waypoint and the target altitude to the position sent (4.1 handle_command_int_do_reposition →
# set_guided_WP → set_target_altitude_current; 4.5+ ModeGuided::handle_guided_request): sent at this
# period with the aircraft's own position, TECS holds the airspeed instead (the same climb: 20–22 m/s).
# MAV_CMD_GUIDED_CHANGE_ALTITUDE is honoured from 4.3 only (rate-limited, OFFBOARD_GUIDED builds).
REPOSITION_PERIOD_S = 0.5
# parameter name → (which limit, scale to degrees)
LIMIT_PARAMS = {
    "LIM_ROLL_CD": ("roll", 0.01),
    "LIM_PITCH_MAX": ("pitch_max", 0.01),
    "LIM_PITCH_MIN": ("pitch_min", 0.01),
    "ROLL_LIMIT_DEG": ("roll", 1.0),
    "PTCH_LIM_MAX_DEG": ("pitch_max", 1.0),
    "PTCH_LIM_MIN_DEG": ("pitch_min", 1.0),
}
_MODE_NAMES = {
    0: "MANUAL",
    1: "CIRCLE",
    2: "STABILIZE",
    3: "TRAINING",
    4: "ACRO",
    5: "FBWA",
    6: "FBWB",
    7: "CRUISE",
    8: "AUTOTUNE",
    10: "AUTO",
    11: "RTL",
    12: "LOITER",
    13: "TAKEOFF",
    15: "GUIDED",
}


def reposition_here(
    target_system: int, target_component: int, lat_e7: int, lon_e7: int, altitude_amsl_m: float
) -> Any | None:
    """MAV_CMD_DO_REPOSITION to the aircraft's own position (GLOBAL_POSITION_INT lat/lon, alt AMSL), or
    None for a position that is not one. param2 = 0: no MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, so outside
    GUIDED ArduPlane refuses it and it never changes a mode; param1 −1: the default speed."""
    if not (
        isinstance(lat_e7, int)
        and isinstance(lon_e7, int)
        and abs(lat_e7) <= 900_000_000
        and abs(lon_e7) <= 1_800_000_000
        and (lat_e7, lon_e7) != (0, 0)
        and math.isfinite(altitude_amsl_m)
    ):
        return None
    return mavlink.MAVLink_command_int_message(
        target_system,
        target_component,
        mavlink.MAV_FRAME_GLOBAL,
        mavlink.MAV_CMD_DO_REPOSITION,
        0,
        0,
        -1.0,
        0.0,
        0.0,
        0.0,
        lat_e7,
        lon_e7,
        float(altitude_amsl_m),
    )


def pitch_loop_config(
    s: AutopilotSettings,
    flight_path_gain: float = ARDUPLANE_FLIGHT_PATH_GAIN,
    lead_s: float = ARDUPLANE_LEAD_S,
) -> PitchLoopConfig:
    """The outer loop of the settings; k_γ and τ_p the settings leave unset are the design given (by default
    the one on ArduPlane's identified pitch response, fcbridge.daemon.profiles.pitch_loop)."""
    return PitchLoopConfig(
        flight_path_gain=flight_path_gain if s.flight_path_gain is None else s.flight_path_gain,
        incidence_time_constant_s=s.incidence_time_constant_s,
        max_lead_rad=math.radians(s.max_lead_deg),
        pitch_min_rad=math.radians(s.pitch_min_deg),
        pitch_max_rad=math.radians(s.pitch_max_deg),
        pitch_time_constant_s=lead_s if s.pitch_time_constant_s is None else s.pitch_time_constant_s,
    )


class ArduPilotProfile:
    """ArduPlane GUIDED (custom mode 15) with angle targets; see the module docstring."""

    name = "ardupilot"
    engaged_mode_name = "GUIDED"
    int32_encoding = Int32Encoding.C_CAST  # ArduPilot casts an integer parameter to the float
    lockstep = False
    imu_message_id = mavlink.MAVLINK_MSG_ID_RAW_IMU  # SITL's IMU0 arrives as RAW_IMU (milli-g)
    streams_first_s = 0.0
    parameter_names = tuple(LIMIT_PARAMS)

    def __init__(self, settings: AutopilotSettings | None = None) -> None:
        self.settings = settings or AutopilotSettings()
        self._pitch = PitchLoop(pitch_loop_config(self.settings), airspeed_m_s=25.0)
        self.roll_max_rad = math.radians(self.settings.roll_max_deg)
        self._last_reposition_s: float | None = None
        self._limits = LimitReader(LIMIT_PARAMS, self.settings.roll_max_deg)
        self.safety = ArduPlaneSafety()

    def on_parameter(self, name: str, value: float) -> list[str]:
        """The autopilot's roll and pitch limits as it reports them; warnings for the ground station."""
        return self._limits.read(name, value, self.set_limits)

    def in_engaged_mode(self, custom_mode: int) -> bool:
        return custom_mode == PlaneMode.GUIDED

    def mode_command(self, target_system: int, target_component: int) -> Any:
        return set_mode_command(target_system, target_component, int(PlaneMode.GUIDED))

    def restore_mode_command(self, target_system: int, target_component: int, custom_mode: int) -> Any:
        return set_mode_command(target_system, target_component, custom_mode)

    def mode_name(self, custom_mode: int) -> str:
        return _MODE_NAMES.get(custom_mode, f"mode {custom_mode}")

    def reset(self, pitch_rad: float, flight_path_rad: float) -> None:
        self._pitch.reset(pitch_rad, flight_path_rad)

    def set_limits(self, roll_max_rad: float | None, pitch_min_rad: float | None, pitch_max_rad: float | None) -> None:
        """The autopilot's own limits, where it reported them (never wider than the config's)."""
        if roll_max_rad is not None:
            self.roll_max_rad = min(math.radians(self.settings.roll_max_deg), roll_max_rad)
        lo = pitch_min_rad if pitch_min_rad is not None else -math.pi / 2
        hi = pitch_max_rad if pitch_max_rad is not None else math.pi / 2
        self._pitch.set_pitch_limits(lo, hi)

    def energy_commands(
        self,
        now_s: float,
        target_system: int,
        target_component: int,
        latitude_deg: float,
        longitude_deg: float,
        altitude_msl_m: float,
    ) -> list[Any]:
        """Every REPOSITION_PERIOD_S of the daemon's clock (call it with each engaged tick's measured
        position, PositionTelemetry's fields): the guided waypoint moved to the aircraft, TECS's height
        demand with it, so TECS holds the airspeed under the forced pitch; else nothing."""
        if self._last_reposition_s is not None and 0.0 <= now_s - self._last_reposition_s < REPOSITION_PERIOD_S:
            return []
        if not (math.isfinite(latitude_deg) and math.isfinite(longitude_deg)):
            return []
        lat_e7, lon_e7 = round(latitude_deg * 1e7), round(longitude_deg * 1e7)
        msg = reposition_here(target_system, target_component, lat_e7, lon_e7, altitude_msl_m)
        if msg is None:
            return []
        self._last_reposition_s = now_s
        return [msg]

    def pitch_target(self, i: TargetInputs) -> float:
        self._pitch.set_airspeed(i.airspeed_m_s)
        return self._pitch.step(i.load_factor_cmd, i.roll_rad, i.pitch_rad, i.flight_path_rad, i.dt_s)

    def level_targets(self, time_boot_ms: int, target_system: int, target_component: int) -> list[Any]:
        """Wings level at trim pitch (θ 0: ArduPlane adds PTCH_TRIM_DEG), throttle left to TECS."""
        return [level_attitude_target(time_boot_ms, target_system, target_component, TYPE_MASK_ANGLES_ONLY, 0.0)]

    def targets(self, inputs: TargetInputs) -> list[Any]:
        i = inputs
        roll = min(max(i.roll_cmd_rad, -self.roll_max_rad), self.roll_max_rad)
        q = quaternion_from_euler(roll, self.pitch_target(i), 0.0)
        return [
            mavlink.MAVLink_set_attitude_target_message(
                int(i.time_boot_ms) & 0xFFFFFFFF,
                i.target_system,
                i.target_component,
                TYPE_MASK_ANGLES_ONLY,
                list(q),
                0.0,
                0.0,
                0.0,
                0.0,
            )
        ]
