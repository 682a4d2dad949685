"""PX4 in OFFBOARD (fixed wing): attitude and normalised thrust in SET_ATTITUDE_TARGET, the stream started before the switch.

What PX4 does with it (src/modules/mavlink/mavlink_receiver.cpp, docs/design.md §9): OFFBOARD is custom main
mode 6 (custom_mode bits 16–23); the switch is refused unless setpoints have been streaming (> 2 Hz)
for a moment, so the daemon streams targets from link-up and asks for OFFBOARD only after
``offboard_lead_s``. For fixed wing it takes attitude *and* thrust (normalised, from the config) — no
partial angles, so the load factor goes through the same pitch outer loop as for ArduPlane. Offboard-loss
failsafe: without setpoints for COM_OF_LOSS_T (default 1 s) PX4 leaves OFFBOARD and runs COM_OBL_RC_ACT
(by default Position/Hold, or RTL): when the daemon holds on stale telemetry or stops, that is what flies.

Not modelled: the thrust is a fixed throttle (``autopilot.thrust``), so the airspeed drifts with the
climb angle instead of being held (the certificate assumes constant V); PX4's own attitude loop and its
rate limits (FW_R_RMAX, FW_P_RMAX) add lag the pitch outer loop does not know about.
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.daemon.profiles.ardupilot import pitch_loop_config
from fcbridge.daemon.profiles.base import (
    AutopilotSettings,
    TargetInputs,
    level_attitude_target,
    set_mode_command,
)
from fcbridge.daemon.profiles.pitch_loop import PitchLoop
from fcbridge.daemon.profiles.safety import Px4Safety
from fcbridge.link.geometry import quaternion_from_euler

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
    lockstep = False
    imu_message_id = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU  # m/s²
    parameter_names: tuple[str, ...] = ()

    def __init__(self, settings: AutopilotSettings | None = None) -> None:
        self.settings = settings or AutopilotSettings()
        self.safety = Px4Safety()
        self.streams_first_s = self.settings.offboard_lead_s
        self._pitch = PitchLoop(pitch_loop_config(self.settings), airspeed_m_s=25.0)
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

    def set_limits(self, roll_max_rad: float | None, pitch_min_rad: float | None, pitch_max_rad: float | None) -> None:
        if roll_max_rad is not None:
            self.roll_max_rad = min(math.radians(self.settings.roll_max_deg), roll_max_rad)

    def on_parameter(self, name: str, value: float) -> list[str]:
        return []

    def level_targets(self, time_boot_ms: int, target_system: int, target_component: int) -> list[Any]:
        """Wings level at trim pitch with the configured thrust (an attitude setpoint counts only with thrust)."""
        t = float(self.settings.thrust)
        return [level_attitude_target(time_boot_ms, target_system, target_component, TYPE_MASK_ATTITUDE_THRUST, t)]

    def targets(self, inputs: TargetInputs) -> list[Any]:
        i = inputs
        self._pitch.set_airspeed(i.airspeed_m_s)
        theta = self._pitch.step(i.load_factor_cmd, i.roll_rad, i.pitch_rad, i.flight_path_rad, i.dt_s)
        roll = min(max(i.roll_cmd_rad, -self.roll_max_rad), self.roll_max_rad)
        q = quaternion_from_euler(roll, theta, i.yaw_rad)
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
                float(self.settings.thrust),
            )
        ]
