"""Autopilot profiles: how a target goes on the wire and how a mode is engaged, one module per autopilot.

A profile is chosen with ``--autopilot fcbridge|ardupilot|px4`` or from the HEARTBEAT's autopilot
field (`profile_for_heartbeat`). Adding an autopilot is one module here plus a line in `PROFILES`.
"""

from __future__ import annotations

from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.daemon.profiles.ardupilot import ArduPilotProfile
from fcbridge.daemon.profiles.base import AutopilotSettings, Profile, TargetInputs, autopilot_settings
from fcbridge.daemon.profiles.fcbridge import FcbridgeProfile
from fcbridge.daemon.profiles.px4 import Px4Profile

__all__ = [
    "PROFILES",
    "PROFILE_NAMES",
    "AutopilotSettings",
    "Profile",
    "TargetInputs",
    "autopilot_settings",
    "make_profile",
    "profile_for_heartbeat",
]

PROFILES: dict[str, Callable[[AutopilotSettings], Profile]] = {
    "fcbridge": FcbridgeProfile,
    "ardupilot": ArduPilotProfile,
    "px4": Px4Profile,
}
PROFILE_NAMES = tuple(PROFILES)


def make_profile(name: str, settings: AutopilotSettings) -> Profile:
    """The profile called ``name``; ValueError naming the choices otherwise."""
    try:
        factory = PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown autopilot profile {name!r} (choose from {', '.join(PROFILES)})") from None
    return factory(settings)


def profile_for_heartbeat(autopilot: int) -> str:
    """The profile name for a HEARTBEAT's ``autopilot`` field (MAV_AUTOPILOT_*).

    PX4 → px4; ArduPilot → ardupilot; anything else → fcbridge. fcbridge's own simulated vehicle
    says ArduPilot (so ground stations use ArduPlane's modes) and is told apart by its lockstep
    telemetry, see `DaemonCore`.
    """
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return "px4"
    if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return "ardupilot"
    return "fcbridge"
