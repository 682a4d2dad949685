"""PX4 in OFFBOARD (fixed wing): attitude and normalised thrust in SET_ATTITUDE_TARGET, the stream started before the switch.

What PX4 does with it (src/modules/mavlink/mavlink_receiver.cpp, docs/design.md §9): OFFBOARD is custom main
mode 6 (custom_mode bits 16–23); the switch is refused unless setpoints have been streaming (> 2 Hz)
for a moment, so the daemon streams targets from link-up and asks for OFFBOARD only after
``offboard_lead_s``. For fixed wing it takes attitude *and* thrust (normalised, from the config) — no
partial angles, so the load factor goes through the same pitch outer loop as for ArduPlane. Offboard-loss
failsafe: without setpoints for COM_OF_LOSS_T (default 1 s) PX4 leaves OFFBOARD and runs COM_OBL_RC_ACT
(by default Position/Hold, or RTL): when the daemon holds on stale telemetry or stops, that is what flies.

Thrust: PX4 flies it as given, so the daemon holds the airspeed itself: a PI loop from VFR_HUD's airspeed
around the trim ``autopilot.thrust`` toward FW_AIRSPD_TRIM (fcbridge.daemon.profiles.airspeed_loop), and 0
until EXTENDED_SYS_STATE says in the air (fcbridge.daemon.profiles.px4_checks). Not modelled: PX4's own attitude loop and its
rate limits (FW_R_RMAX, FW_P_RMAX) add lag the pitch outer loop does not know about.
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.daemon.profiles.airspeed_loop import AirspeedLoopConfig, AirspeedThrustLoop
from fcbridge.daemon.profiles.ardupilot import pitch_loop_config
from fcbridge.daemon.profiles.base import (
    AutopilotSettings,
    TargetInputs,
    level_attitude_target,
    set_mode_command,
)
from fcbridge.daemon.profiles.pitch_loop import FIRST_ORDER_FLIGHT_PATH_GAIN, FIRST_ORDER_LEAD_S, PitchLoop
from fcbridge.daemon.profiles.safety import Px4Safety
from fcbridge.link.geometry import quaternion_from_euler
from fcbridge.link.params import Int32Encoding

__all__ = ["PX4_OFFBOARD_MAIN_MODE", "TYPE_MASK_ATTITUDE_THRUST", "Px4Profile"]

PX4_OFFBOARD_MAIN_MODE = 6
TYPE_MASK_ATTITUDE_THRUST = (
    mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)  # = 7
_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}


def main_mode(custom_mode: int) -> int:
    """PX4's main mode: bits 16–23 of HEARTBEAT.custom_mode."""
    return (int(custom_mode) >> 16) & 0xFF


class Px4Profile:
    """PX4 OFFBOARD with attitude + thrust targets; see the module docstring."""

    name = "px4"
    engaged_mode_name = "OFFBOARD"
    int32_encoding = Int32Encoding.BYTEWISE  # PX4 copies an INT32 parameter's bytes into the float
    lockstep = False
    imu_message_id = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU  # m/s²
    parameter_names = ("FW_AIRSPD_TRIM",)

    def __init__(self, settings: AutopilotSettings | None = None) -> None:
        self.settings = s = settings or AutopilotSettings()
        self._thrust = AirspeedThrustLoop(
            AirspeedLoopConfig(
                min(max(s.thrust, s.thrust_min), s.thrust_max),
                s.airspeed_gain,
                s.airspeed_integral_gain,
                s.thrust_min,
                s.thrust_max,
            )
        )
        self.trim_airspeed_m_s: float | None = s.airspeed_trim_m_s or None
        self.safety = Px4Safety()
        self.streams_first_s = self.settings.offboard_lead_s
        # a first-order FW_P_TC pitch loop: the design for it, unless the settings give k_γ / τ_p
        loop = pitch_loop_config(self.settings, FIRST_ORDER_FLIGHT_PATH_GAIN, FIRST_ORDER_LEAD_S)
        self._pitch = PitchLoop(loop, airspeed_m_s=25.0)
        self.roll_max_rad = math.radians(self.settings.roll_max_deg)

    def in_engaged_mode(self, custom_mode: int) -> bool:
        return main_mode(custom_mode) == PX4_OFFBOARD_MAIN_MODE

    def mode_command(self, target_system: int, target_component: int) -> Any:
        return set_mode_command(target_system, target_component, PX4_OFFBOARD_MAIN_MODE)

    def restore_mode_command(self, target_system: int, target_component: int, custom_mode: int) -> Any:
        return set_mode_command(
            target_system, target_component, main_mode(custom_mode), (int(custom_mode) >> 24) & 0xFF
        )

    def mode_name(self, custom_mode: int) -> str:
        return _MAIN_MODES.get(main_mode(custom_mode), f"mode {custom_mode:#x}")

    def reset(self, pitch_rad: float, flight_path_rad: float) -> None:
        self._pitch.reset(pitch_rad, flight_path_rad)
        self._thrust.reset()

    def set_limits(self, roll_max_rad: float | None, pitch_min_rad: float | None, pitch_max_rad: float | None) -> None:
        if roll_max_rad is not None:
            self.roll_max_rad = min(math.radians(self.settings.roll_max_deg), roll_max_rad)

    def on_parameter(self, name: str, value: float) -> list[str]:
        """FW_AIRSPD_TRIM: the airspeed loop's reference, unless the config sets one."""
        if name == "FW_AIRSPD_TRIM" and not self.settings.airspeed_trim_m_s and 1.0 <= value <= 100.0:
            self.trim_airspeed_m_s = float(value)
        return []

    def on_airspeed(self, airspeed_m_s: float) -> None:
        """VFR_HUD.airspeed, for the thrust loop."""
        self._thrust.measure(airspeed_m_s)

    def level_targets(self, time_boot_ms: int, target_system: int, target_component: int) -> list[Any]:
        """Wings level at trim pitch with the configured thrust (an attitude setpoint counts only with thrust)."""
        t = self._thrust.thrust if self.safety.airborne else 0.0
        return [level_attitude_target(time_boot_ms, target_system, target_component, TYPE_MASK_ATTITUDE_THRUST, t)]

    def targets(self, inputs: TargetInputs) -> list[Any]:
        i = inputs
        self._pitch.set_airspeed(i.airspeed_m_s)
        theta = self._pitch.step(i.load_factor_cmd, i.roll_rad, i.pitch_rad, i.flight_path_rad, i.dt_s)
        roll = min(max(i.roll_cmd_rad, -self.roll_max_rad), self.roll_max_rad)
        q = quaternion_from_euler(roll, theta, i.yaw_rad)
        thrust = self.thrust(i.airspeed_m_s, i.dt_s)
        return [
            mavlink.MAVLink_set_attitude_target_message(
                int(i.time_boot_ms) & 0xFFFFFFFF,
                i.target_system,
                i.target_component,
                TYPE_MASK_ATTITUDE_THRUST,
                list(q),
                0.0,
                0.0,
                0.0,
                thrust,
            )
        ]

    def thrust(self, assumed_airspeed_m_s: float, dt_s: float) -> float:
        """The airspeed loop's thrust toward the trim airspeed (FW_AIRSPD_TRIM, the config's, else the airspeed
        the controller assumes) once the vehicle reports itself in the air; 0 on the ground, the loop reset."""
        if not self.safety.airborne:
            self._thrust.reset()
            return 0.0
        return self._thrust.step(self.trim_airspeed_m_s or assumed_airspeed_m_s, dt_s)
