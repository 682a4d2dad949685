"""fcbridge's own simulated vehicle: roll and load factor on the wire (pitch rate + NZ_TGT), lockstep capable."""

from __future__ import annotations

from typing import Any

from fcbridge.daemon.profiles.base import (
    AutopilotSettings,
    TargetInputs,
    set_mode_command,
)
from fcbridge.daemon.profiles.safety import SimulatorSafety
from fcbridge.link.constants import NZ_TARGET_NAME, PlaneMode
from fcbridge.link.messages.housekeeping import (
    NamedValueFloat,
    named_value_float_to_wire,
)
from fcbridge.link.messages.targets import attitude_target_to_wire
from fcbridge.link.params import Int32Encoding

__all__ = ["FcbridgeProfile"]


class FcbridgeProfile:
    """Today's mapping (docs/design.md §6): q = (φ_cmd, γ, ψ), body_pitch_rate from n_cmd, NZ_TGT with the exact n_z.

    Engaged in GUIDED (ArduPlane's mode 15, which the simulator uses). The two frames go in one
    datagram, NZ_TGT first: the simulator steps on the SET_ATTITUDE_TARGET.
    """

    name = "fcbridge"
    engaged_mode_name = "GUIDED"
    int32_encoding = Int32Encoding.C_CAST  # the simulator sends its integers as ArduPlane does
    lockstep = True
    imu_message_id = 26  # SCALED_IMU
    streams_first_s = 0.0
    parameter_names: tuple[str, ...] = ()

    def __init__(self, settings: AutopilotSettings | None = None) -> None:
        self.settings = settings or AutopilotSettings()
        self.safety = SimulatorSafety()

    def in_engaged_mode(self, custom_mode: int) -> bool:
        return custom_mode == PlaneMode.GUIDED

    def mode_command(self, target_system: int, target_component: int) -> Any:
        return set_mode_command(target_system, target_component, int(PlaneMode.GUIDED))

    def restore_mode_command(self, target_system: int, target_component: int, custom_mode: int) -> Any | None:
        """None: the simulator's session ends with the daemon, so no mode is commanded on exit."""
        return None

    def mode_name(self, custom_mode: int) -> str:
        try:
            return PlaneMode(custom_mode).name
        except ValueError:
            return f"mode {custom_mode}"

    def reset(self, pitch_rad: float, flight_path_rad: float) -> None:
        """Nothing to reset: the load factor goes on the wire as it is."""

    def on_parameter(self, name: str, value: float) -> list[str]:
        """No autopilot parameters are read: the simulator applies the daemon's own limits."""
        return []

    def level_targets(self, time_boot_ms: int, target_system: int, target_component: int) -> list[Any]:
        """None: the simulator's telemetry comes in lockstep, it never goes stale under a live link."""
        return []

    def targets(self, inputs: TargetInputs) -> list[Any]:
        i = inputs
        msg = attitude_target_to_wire(
            time_boot_ms=i.time_boot_ms,
            roll_rad=i.roll_cmd_rad,
            pitch_rad=i.flight_path_rad,
            yaw_rad=i.yaw_rad,
            load_factor=i.load_factor_cmd,
            flight_path_rad=i.flight_path_rad,
            airspeed_m_s=i.airspeed_m_s,
            target_system=i.target_system,
            target_component=i.target_component,
        )
        return [named_value_float_to_wire(NamedValueFloat(i.time_boot_ms, NZ_TARGET_NAME, i.load_factor_cmd)), msg]
