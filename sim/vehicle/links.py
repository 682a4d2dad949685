"""The vehicle's links and their stream groups and rates: the leaf types config, streams and personalities share."""

from __future__ import annotations

import enum
from dataclasses import dataclass, fields

from fcbridge.link.constants import mavlink
from fcbridge.validation import Bound, need_int

__all__ = [
    "LINK_PARAM_PREFIX",
    "LINK_RATE_MAX",
    "MAX_STREAM_RATE_HZ",
    "STREAM_GROUPS",
    "Link",
    "StreamGroup",
    "StreamRates",
]

_MSG = mavlink
MAX_STREAM_RATE_HZ = 1000.0


class Link(str, enum.Enum):
    """The vehicle's two MAVLink links."""

    COMPANION = "companion"
    GCS = "gcs"


@dataclass(frozen=True, slots=True)
class StreamRates:
    """Per-link stream rates in Hz, grouped as ArduPilot's SRn_* parameters (0 = off).

    raw_sensors_hz: SCALED_IMU. extended_status_hz: SYS_STATUS. position_hz: GLOBAL_POSITION_INT.
    extra1_hz: ATTITUDE. extra2_hz: VFR_HUD. extra3_hz: SYSTEM_TIME, ATTITUDE_TARGET.
    """

    raw_sensors_hz: int = 2
    extended_status_hz: int = 1
    position_hz: int = 5
    extra1_hz: int = 10
    extra2_hz: int = 4
    extra3_hz: int = 2

    def __post_init__(self) -> None:
        for f in fields(self):
            need_int(f"vehicle.stream_rates.{f.name}", getattr(self, f.name), Bound(0, MAX_STREAM_RATE_HZ))


@dataclass(frozen=True, slots=True)
class StreamGroup:
    """One ArduPilot stream group: its MAV_DATA_STREAM id, SRn_ suffix, StreamRates field and message ids."""

    stream_id: int
    suffix: str
    attr: str
    message_ids: tuple[int, ...]


# the groups as ArduPlane fills them (GCS_MAVLink_Plane.cpp stream tables), for the messages this vehicle has;
# EXTENDED_SYS_STATE is in no Plane group we could confirm: it rides with SYS_STATUS here
STREAM_GROUPS: tuple[StreamGroup, ...] = (
    StreamGroup(_MSG.MAV_DATA_STREAM_RAW_SENSORS, "RAW_SENS", "raw_sensors_hz", (_MSG.MAVLINK_MSG_ID_SCALED_IMU,)),
    StreamGroup(
        _MSG.MAV_DATA_STREAM_EXTENDED_STATUS,
        "EXT_STAT",
        "extended_status_hz",
        (_MSG.MAVLINK_MSG_ID_SYS_STATUS, _MSG.MAVLINK_MSG_ID_GPS_RAW_INT, _MSG.MAVLINK_MSG_ID_EXTENDED_SYS_STATE),
    ),
    StreamGroup(
        _MSG.MAV_DATA_STREAM_POSITION,
        "POSITION",
        "position_hz",
        (_MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, _MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    ),
    StreamGroup(_MSG.MAV_DATA_STREAM_EXTRA1, "EXTRA1", "extra1_hz", (_MSG.MAVLINK_MSG_ID_ATTITUDE,)),
    StreamGroup(_MSG.MAV_DATA_STREAM_EXTRA2, "EXTRA2", "extra2_hz", (_MSG.MAVLINK_MSG_ID_VFR_HUD,)),
    StreamGroup(
        _MSG.MAV_DATA_STREAM_EXTRA3,
        "EXTRA3",
        "extra3_hz",
        (_MSG.MAVLINK_MSG_ID_SYSTEM_TIME, _MSG.MAVLINK_MSG_ID_ATTITUDE_TARGET, _MSG.MAVLINK_MSG_ID_BATTERY_STATUS),
    ),
)
LINK_PARAM_PREFIX = {Link.GCS: "SR0_", Link.COMPANION: "SR1_"}
LINK_RATE_MAX = {Link.GCS: 200, Link.COMPANION: 1000}
