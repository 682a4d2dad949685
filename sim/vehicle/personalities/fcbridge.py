"""The fcbridge personality: today's simulated vehicle exactly (ArduPlane mode numbers, roll + n_z targets, lockstep)."""

from __future__ import annotations

import enum

from fcbridge.link.constants import PlaneMode, mavlink
from fcbridge.link.params import Int32Encoding, ParamDef
from sim.vehicle.config import VehicleConfig
from sim.vehicle.links import StreamGroup, StreamRates
from sim.vehicle.personalities.base import stream_groups_with
from sim.vehicle.targeting import RollLoadTargets, TargetBehaviour, TargetContext

__all__ = ["FcbridgePersonality", "plane_base_flags", "plane_mode"]

_MSG = mavlink


def plane_mode(number: float) -> PlaneMode | None:
    """The ArduPlane mode of a custom mode number, None if it is not one the vehicle flies."""
    try:
        return PlaneMode(int(number))
    except (ValueError, OverflowError):
        return None


def plane_base_flags(mode: PlaneMode) -> int:  # type: ignore[override]
    """HEARTBEAT.base_mode of an ArduPlane mode (without SAFETY_ARMED)."""
    base = _MSG.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if mode is PlaneMode.GUIDED:
        return base | _MSG.MAV_MODE_FLAG_GUIDED_ENABLED | _MSG.MAV_MODE_FLAG_STABILIZE_ENABLED
    if mode is PlaneMode.FBWA:
        return base | _MSG.MAV_MODE_FLAG_STABILIZE_ENABLED
    return base | _MSG.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED


def _from_command(p1: float, p2: float, _p3: float) -> PlaneMode | None:
    return plane_mode(p2) if int(p1) & _MSG.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED else None


def _from_set_mode(base: int, custom: int) -> PlaneMode | None:
    return plane_mode(custom) if base & _MSG.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED else None


class FcbridgePersonality:
    """fcbridge's own simulator: ArduPlane mode numbers, roll + n_z targets, lockstep."""

    name = "fcbridge"
    autopilot = _MSG.MAV_AUTOPILOT_ARDUPILOTMEGA
    int32_encoding = Int32Encoding.C_CAST  # ArduPlane-like
    guided_mode = PlaneMode.GUIDED
    manual_mode = PlaneMode.MANUAL
    unknown_mode_result = _MSG.MAV_RESULT_DENIED
    lockstep_capable = True
    echo_attitude_target = True
    stamp_stagger_s = 0.0
    honours_request_data_stream = True
    unknown_interval_result = _MSG.MAV_RESULT_DENIED
    # the ground-station extras stay off the control link unless asked for: lockstep traffic as before
    companion_default_off = frozenset(
        {
            _MSG.MAVLINK_MSG_ID_GPS_RAW_INT,
            _MSG.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
            _MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
            _MSG.MAVLINK_MSG_ID_BATTERY_STATUS,
        }
    )

    def boot_mode(self, configured: PlaneMode) -> PlaneMode:
        return configured

    def mode_from_command(self, p1: float, p2: float, p3: float) -> PlaneMode | None:
        return _from_command(p1, p2, p3)

    def mode_from_set_mode(self, base: int, custom: int) -> PlaneMode | None:
        return _from_set_mode(base, custom)

    def base_flags(self, mode: enum.IntEnum) -> int:
        return plane_base_flags(mode)  # type: ignore[arg-type]

    def stream_groups(self) -> tuple[StreamGroup, ...]:
        return stream_groups_with(_MSG.MAVLINK_MSG_ID_SCALED_IMU, echo_attitude_target=True)

    def default_rates(self) -> StreamRates | None:
        return None

    def params(self, config: VehicleConfig) -> tuple[ParamDef, ...]:
        return ()

    def target_behaviour(self, ctx: TargetContext) -> TargetBehaviour:
        return RollLoadTargets(ctx)
