"""MAVLink constants fcbridge uses: the dialect, component ids, flight modes, message ids and the target encoding."""

from __future__ import annotations

import enum

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = [
    "HEARTBEAT_GRACE_S",
    "mavlink",
    "AUTOPILOT_COMPONENT_ID",
    "COMPANION_COMPONENT_ID",
    "PlaneMode",
    "NZ_TARGET_NAME",
    "TYPE_MASK_ROLL_LOAD",
    "THRUST_HOLD_CRUISE",
    "MSG_ID_HEARTBEAT",
    "MSG_ID_ATTITUDE",
    "MSG_ID_GLOBAL_POSITION_INT",
    "MSG_ID_SCALED_IMU",
    "MSG_ID_SET_ATTITUDE_TARGET",
    "MSG_ID_SETUP_SIGNING",
    "TELEMETRY_SET_IDS",
]

# `mavlink` is the one generated dialect (MAVLink 2, ardupilotmega) every fcbridge module speaks.

AUTOPILOT_COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1
# two periods of the 1 Hz HEARTBEAT: the silence after which a peer that only heartbeats (or sends at 1 Hz)
# counts as gone, where a timeout under 1 s would call it lost between every two of its messages
HEARTBEAT_GRACE_S = 2.0
COMPANION_COMPONENT_ID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191


class PlaneMode(enum.IntEnum):
    """ArduPlane custom_mode numbers that fcbridge uses (HEARTBEAT.custom_mode, DO_SET_MODE param2)."""

    MANUAL = 0
    FBWA = 5
    GUIDED = 15


# The roll / load-factor target (docs/design.md §6): NAMED_VALUE_FLOAT "NZ_TGT" carries the exact n_z beside
# SET_ATTITUDE_TARGET with type_mask 5 (ignore body roll rate and body yaw rate).
NZ_TARGET_NAME = "NZ_TGT"
TYPE_MASK_ROLL_LOAD = (
    mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)  # = 5
# thrust = 0.5 is not a throttle setting: it tells the autopilot to hold its cruise airspeed with its
# own speed loop (ArduPlane GUIDED ignores thrust from SET_ATTITUDE_TARGET; PX4 would take it literally).
THRUST_HOLD_CRUISE = 0.5

MSG_ID_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT  # 0
MSG_ID_ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE  # 30
MSG_ID_GLOBAL_POSITION_INT = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT  # 33
MSG_ID_SCALED_IMU = mavlink.MAVLINK_MSG_ID_SCALED_IMU  # 26
MSG_ID_SET_ATTITUDE_TARGET = mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET  # 82
MSG_ID_SETUP_SIGNING = mavlink.MAVLINK_MSG_ID_SETUP_SIGNING  # 256
# The telemetry set one control tick consumes, matched by time_boot_ms.
TELEMETRY_SET_IDS = frozenset({MSG_ID_ATTITUDE, MSG_ID_GLOBAL_POSITION_INT, MSG_ID_SCALED_IMU})
