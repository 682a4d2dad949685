"""What every autopilot profile provides, and the values it is given to build a target."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.config import Config
from fcbridge.link.params import Int32Encoding, param_value_from_wire

__all__ = [
    "AutopilotSettings",
    "EnergyCommands",
    "Profile",
    "Safety",
    "TargetInputs",
    "autopilot_settings",
    "level_attitude_target",
    "param_name",
    "vehicle_parameter",
    "set_mode_command",
    "vehicle_report_warnings",
]


@dataclass(frozen=True, slots=True)
class TargetInputs:
    """One tick's command and the measurements the wire mapping needs (SI).

    roll_cmd_rad φ_cmd, load_factor_cmd n_cmd (g); measured roll_rad φ, pitch_rad θ, yaw_rad ψ,
    flight_path_rad γ; dt_s the control period; time_boot_ms the autopilot's time for the target.
    """

    time_boot_ms: int
    roll_cmd_rad: float
    load_factor_cmd: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    flight_path_rad: float
    airspeed_m_s: float
    dt_s: float
    target_system: int
    target_component: int


@dataclass(frozen=True, slots=True)
class AutopilotSettings:
    """The [autopilot] config a profile uses (see fcbridge.config.AutopilotConfig for the meaning)."""

    thrust: float = 0.5
    offboard_lead_s: float = 1.0
    pitch_min_deg: float = -15.0
    pitch_max_deg: float = 20.0
    roll_max_deg: float = 60.0
    flight_path_gain: float | None = None  # None: the profile's own design (pitch_loop)
    incidence_time_constant_s: float = 1.0
    max_lead_deg: float = 5.0
    pitch_time_constant_s: float | None = None
    airspeed_gain: float = 0.1
    airspeed_integral_gain: float = 0.03
    thrust_min: float = 0.05
    thrust_max: float = 1.0
    airspeed_trim_m_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.thrust) and 0.0 <= self.thrust <= 1.0):
            raise ValueError(f"thrust must be in [0, 1], got {self.thrust}")


def autopilot_settings(config: Config) -> AutopilotSettings:
    """The profile settings of a config: its [autopilot] section and the roll limit of [limits]."""
    ap = config.autopilot
    return AutopilotSettings(
        thrust=ap.thrust,
        offboard_lead_s=ap.offboard_lead_s,
        pitch_min_deg=ap.pitch_min_deg,
        pitch_max_deg=ap.pitch_max_deg,
        roll_max_deg=config.limits.roll_max_deg,
        flight_path_gain=ap.flight_path_gain,
        incidence_time_constant_s=ap.incidence_time_constant_s,
        max_lead_deg=ap.max_lead_deg,
        pitch_time_constant_s=ap.pitch_time_constant_s,
        airspeed_gain=ap.airspeed_gain,
        airspeed_integral_gain=ap.airspeed_integral_gain,
        thrust_min=ap.thrust_min,
        thrust_max=ap.thrust_max,
        airspeed_trim_m_s=ap.airspeed_trim_m_s,
    )


def set_mode_command(target_system: int, target_component: int, custom_mode: int, custom_sub_mode: int = 0) -> Any:
    """MAV_CMD_DO_SET_MODE with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: param2 main mode, param3 sub mode."""
    return mavlink.MAVLink_command_long_message(
        target_system,
        target_component,
        mavlink.MAV_CMD_DO_SET_MODE,
        0,
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        custom_mode,
        custom_sub_mode,
        0,
        0,
        0,
        0,
    )


def level_attitude_target(
    time_boot_ms: int, target_system: int, target_component: int, type_mask: int, thrust: float
) -> Any:
    """SET_ATTITUDE_TARGET for wings level at the trim attitude: q = (1, 0, 0, 0), body rates ignored."""
    return mavlink.MAVLink_set_attitude_target_message(
        int(time_boot_ms) & 0xFFFFFFFF,
        target_system,
        target_component,
        type_mask,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        float(thrust),
    )


class Safety(Protocol):
    """An autopilot's own safety logic as the daemon must respect it (fcbridge.daemon.profiles.safety).

    ``refusal``: why the daemon must not engage (from a parameter read), else None; ``checked``: the
    parameters that decide it are in; ``parameter_wait_s``: how long engagement waits for them otherwise; ``guided_timeout_s``: how long the
    autopilot flies a forced target without a new one (None: no such limit);
    ``airborne``: the vehicle says it is in the air (PX4: EXTENDED_SYS_STATE, ``on_landed_state``; ArduPlane:
    HEARTBEAT system_status ACTIVE, ``on_system_status``); a profile sending thrust sends 0 otherwise, and the
    daemon does not arm it; ``landed_reported``: the vehicle has said it is on the ground (until then
    ``airborne`` is False unsaid), which ``ground_text`` tells once; ``setpoint_timeout_s``: how long it flies
    the last setpoint at most.
    """

    parameter_names: tuple[str, ...]
    parameter_wait_s: float
    refusal: str | None
    checked: bool
    guided_timeout_s: float | None
    airborne: bool
    landed_reported: bool
    ground_text: str
    setpoint_timeout_s: float | None

    def on_landed_state(self, landed_state: int) -> list[str]: ...

    def on_system_status(self, system_status: int) -> None: ...

    def on_parameter(self, name: str, value: float) -> list[str]: ...

    def is_manual(self, custom_mode: int) -> bool: ...

    def safe_mode(self, which: str) -> int: ...


class Profile(Protocol):
    """An autopilot as seen by the daemon: its engaged mode, its IMU message, how targets are sent.

    ``engaged_mode_name``: the mode the daemon flies in, as the autopilot calls it.
    ``lockstep``: the peer stamps a telemetry set with one time and steps on targets (fcbridge only).
    ``imu_message_id``: the IMU message requested at link-up. ``streams_first_s``: how long the
    target stream must have run before the mode switch (PX4 refuses OFFBOARD otherwise).
    ``parameter_names``: the autopilot parameters read at link-up; ``on_parameter`` takes each value the
    autopilot reports and returns the warnings to tell the ground station.
    ``int32_encoding``: how this autopilot's system carries integer parameters (fcbridge.link.params), for
    the parameters the daemon reads and for its own FCB_* table (a ground station encodes them so too).
    ``safety``: the autopilot's pilot and safe modes and the parameters read before engaging (`Safety`).
    ``level_targets``: wings level at trim pitch, what the daemon holds with on stale telemetry.
    ``restore_mode_command``: the command leaving the vehicle in a mode on exit, or None when the
    profile never commands a mode on exit (fcbridge's simulator).
    """

    name: str
    engaged_mode_name: str
    lockstep: bool
    imu_message_id: int
    streams_first_s: float
    parameter_names: tuple[str, ...]
    int32_encoding: Int32Encoding

    def in_engaged_mode(self, custom_mode: int) -> bool: ...

    def mode_command(self, target_system: int, target_component: int) -> Any: ...

    def restore_mode_command(self, target_system: int, target_component: int, custom_mode: int) -> Any | None: ...

    def mode_name(self, custom_mode: int) -> str: ...

    def reset(self, pitch_rad: float, flight_path_rad: float) -> None: ...

    def on_parameter(self, name: str, value: float) -> list[str]: ...

    @property
    def safety(self) -> Safety: ...

    def targets(self, inputs: TargetInputs) -> list[Any]: ...

    def level_targets(self, time_boot_ms: int, target_system: int, target_component: int) -> list[Any]: ...


def param_name(msg: Any) -> str:
    """A PARAM_VALUE's parameter id as text (pymavlink gives bytes or str, NUL-padded)."""
    pid = msg.param_id.decode(errors="replace") if isinstance(msg.param_id, bytes) else str(msg.param_id)
    return pid.rstrip("\x00")


def vehicle_parameter(profile: Profile, msg: Any) -> tuple[str, float] | None:
    """A PARAM_VALUE's name and number, decoded as the profile's autopilot encodes its type; None if the
    number is not finite."""
    value = param_value_from_wire(msg.param_value, int(msg.param_type), profile.int32_encoding)
    return (param_name(msg), value) if math.isfinite(value) else None


def vehicle_report_warnings(profile: Profile, msg: Any) -> list[str]:
    """What a PARAM_VALUE (the profile's and its safety's parameters), an EXTENDED_SYS_STATE (the landed
    state) or a VFR_HUD (the airspeed, for a profile with ``on_airspeed``) tells the profile, as the warnings for the ground station; a non-finite value is ignored."""
    if msg.get_type() == "EXTENDED_SYS_STATE":
        return profile.safety.on_landed_state(int(msg.landed_state))
    if msg.get_type() == "VFR_HUD":
        take = getattr(profile, "on_airspeed", None)  # the profiles that fly a thrust (PX4) take it
        if take is not None:
            take(float(msg.airspeed))
        return []
    parameter = vehicle_parameter(profile, msg)
    if parameter is None:
        return []
    name, value = parameter
    return profile.on_parameter(name, value) + profile.safety.on_parameter(name, value)


@runtime_checkable
class EnergyCommands(Protocol):
    """A profile that keeps the autopilot's own energy control with the aircraft while the daemon commands
    the pitch (ArduPlane: TECS's height demand moved to the aircraft). Called with every engaged tick's
    daemon-clock time and measured position; returns the messages to send now (often none). A profile
    without it sends nothing of the kind."""

    def energy_commands(
        self,
        now_s: float,
        target_system: int,
        target_component: int,
        latitude_deg: float,
        longitude_deg: float,
        altitude_msl_m: float,
    ) -> list[Any]: ...
