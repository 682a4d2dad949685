"""Which vehicle to fly and which profile it needs, from what it sends.

With no ``--target-system`` the first autopilot heard (a HEARTBEAT from something that is not a ground
station, a companion, a gimbal, a camera or an ADS-B receiver) becomes the vehicle. With ``--autopilot
auto`` the profile follows the HEARTBEAT's autopilot field; fcbridge's simulator says ArduPilot, and its
shared-stamp telemetry (one ``time_boot_ms`` on ATTITUDE, GLOBAL_POSITION_INT and SCALED_IMU) tells
it apart: an "ArduPilot" that has sent no such set within ``DETECT_S`` is taken for the real thing.
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.daemon.profiles import profile_for_heartbeat
from fcbridge.daemon.telemetry_sync import TELEMETRY_MESSAGES, TripletSync, decode_telemetry
from fcbridge.link.drops import WireValueError

__all__ = ["DETECT_S", "ProfileDetector", "is_vehicle_heartbeat"]

DETECT_S = 2.0
_NOT_VEHICLES = (
    mavlink.MAV_TYPE_GCS,
    mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
    mavlink.MAV_TYPE_GIMBAL,
    mavlink.MAV_TYPE_ADSB,
    mavlink.MAV_TYPE_CAMERA,
)


def is_vehicle_heartbeat(msg: Any) -> bool:
    """A HEARTBEAT from an autopilot of a vehicle (not a ground station, companion or payload)."""
    return (
        msg.get_type() == "HEARTBEAT"
        and int(msg.autopilot) != mavlink.MAV_AUTOPILOT_INVALID
        and int(msg.type) not in _NOT_VEHICLES
    )


class ProfileDetector:
    """``--autopilot auto``: offer the vehicle's messages; ``offer`` and ``poll`` return the profile once known."""

    def __init__(self) -> None:
        self._since: float | None = None
        self._sets = TripletSync()

    def offer(self, msg: Any, name: str, now: float) -> str | None:
        if name == "HEARTBEAT":
            guess = profile_for_heartbeat(int(msg.autopilot))
            if guess != "ardupilot":
                return guess
            if self._since is None:
                self._since = now
        elif name in TELEMETRY_MESSAGES and self._since is not None:
            try:
                decoded = decode_telemetry(msg)
            except (WireValueError, ValueError):
                return None
            if name in ("ATTITUDE", "GLOBAL_POSITION_INT", "SCALED_IMU") and self._sets.offer(name, decoded):
                return "fcbridge"
        return None

    def poll(self, now: float) -> str | None:
        """ "ardupilot" once an ArduPilot HEARTBEAT has gone DETECT_S without a shared-stamp set."""
        if self._since is not None and now - self._since > DETECT_S:
            return "ardupilot"
        return None
