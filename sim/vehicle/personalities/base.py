"""The Personality protocol: what an autopilot does differently, as behaviour the vehicle's collaborators call."""

from __future__ import annotations

import enum
from typing import Protocol

from fcbridge.link.constants import PlaneMode, mavlink
from fcbridge.link.params import ParamDef
from sim.vehicle.commands import ModeRules
from sim.vehicle.config import VehicleConfig
from sim.vehicle.links import STREAM_GROUPS, StreamGroup, StreamRates
from sim.vehicle.streams import StreamRules
from sim.vehicle.targeting import TargetBehaviour, TargetContext
from sim.vehicle.telemetry import HeartbeatRules

__all__ = ["Personality", "stream_groups_with"]

_MSG = mavlink


class Personality(ModeRules, StreamRules, HeartbeatRules, Protocol):
    """One autopilot as the simulated vehicle shows it (fcbridge, ardupilot, px4).

    The narrow rules each collaborator needs are declared beside it (ModeRules in commands, StreamRules in
    streams, HeartbeatRules in telemetry); this adds what the core and the parameter table ask:

    name: the --autopilot choice. lockstep_capable: may run the lockstep protocol (only our own simulator).
    echo_attitude_target: ATTITUDE_TARGET echoes the held target (a fixed-wing ArduPlane sends none).
    default_rates(): stream rates when the config gives none (None = fcbridge's: StreamRates() on the GCS
        link, the control rate for the lockstep set on the companion link).
    params(config): this autopilot's own parameters.
    target_behaviour(ctx): how SET_ATTITUDE_TARGET is read, held, timed out and flown, and the autopilot's
        own mode changes (its failsafes).
    """

    name: str
    lockstep_capable: bool
    echo_attitude_target: bool

    def default_rates(self) -> StreamRates | None: ...

    def params(self, config: VehicleConfig) -> tuple[ParamDef, ...]: ...

    def target_behaviour(self, ctx: TargetContext) -> TargetBehaviour: ...

    def boot_mode(self, configured: PlaneMode) -> enum.IntEnum: ...


def stream_groups_with(imu_message_id: int, *, echo_attitude_target: bool) -> tuple[StreamGroup, ...]:
    """STREAM_GROUPS with this IMU message in RAW_SENSORS (and without ATTITUDE_TARGET if it is not echoed)."""
    out = []
    for g in STREAM_GROUPS:
        ids = tuple(
            imu_message_id if m == _MSG.MAVLINK_MSG_ID_SCALED_IMU else m
            for m in g.message_ids
            if echo_attitude_target or m != _MSG.MAVLINK_MSG_ID_ATTITUDE_TARGET
        )
        out.append(StreamGroup(g.stream_id, g.suffix, g.attr, ids))
    return tuple(out)
