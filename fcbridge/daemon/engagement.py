"""Engagement: the vehicle's armed state and mode from HEARTBEAT and COMMAND_ACK, the mode and arm requests, the mode left on exit.

The daemon flies only while the vehicle is armed in the profile's mode (GUIDED, OFFBOARD). With
``auto_engage`` it asks for the mode (MAV_CMD_DO_SET_MODE) and then for arming, at most every 0.5 s,
after the profile's target-stream lead (PX4). A COMMAND_ACK that accepts the request counts at once:
the ack precedes the vehicle's next telemetry on this link, so engagement is seen at a deterministic
point of a lockstep run (a 1 Hz HEARTBEAT would not be). It never disarms. On exit it restores the
mode the vehicle had before the daemon changed it (or a configured one).
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.daemon.profiles import Profile
from fcbridge.link.messages.housekeeping import arm_command_to_wire

__all__ = ["Engagement"]

_RETRY_S = 0.5


class Engagement:
    """Armed / in-mode state of the target vehicle and the requests that change it."""

    def __init__(self, profile: Profile, *, auto_engage: bool, exit_mode: int = -1) -> None:
        self.profile = profile
        self.auto_engage = auto_engage
        self.exit_mode = exit_mode
        self.armed = False
        self.in_mode = False
        self.custom_mode: int | None = None
        self.mode_before: int | None = None  # the vehicle's mode when the daemon first changed it
        self._requested = ""
        self._last_request = -math.inf
        self._stream_since: float | None = None

    @property
    def engaged(self) -> bool:
        return self.armed and self.in_mode

    def on_heartbeat(self, msg: Any) -> None:
        self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        self.custom_mode = int(msg.custom_mode)
        self.in_mode = self.profile.in_engaged_mode(self.custom_mode)
        if not self.in_mode and self._requested == "":
            self.mode_before = self.custom_mode  # the pilot's mode, until the daemon first asks for its own

    def on_ack(self, msg: Any) -> None:
        if msg.result != mavlink.MAV_RESULT_ACCEPTED:
            return
        if msg.command == mavlink.MAV_CMD_DO_SET_MODE and self._requested == "mode":
            self.in_mode = True
        elif msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and self._requested == "arm":
            self.armed = True

    def on_link_lost(self) -> None:
        self.armed = self.in_mode = False
        self._stream_since = None

    def note_target_sent(self, now: float) -> None:
        """A target went out: the stream PX4 wants before OFFBOARD has started (or goes on)."""
        if self._stream_since is None:
            self._stream_since = now

    def requests(self, now: float, target_system: int, target_component: int) -> list[Any]:
        """The next mode or arm request, if one is due."""
        if not self.auto_engage or self.engaged:
            return []
        if now - self._last_request < _RETRY_S:
            return []
        lead = self.profile.streams_first_s
        if lead > 0 and (self._stream_since is None or now - self._stream_since < lead):
            return []  # PX4 refuses OFFBOARD before the setpoint stream has run for a moment
        self._last_request = now
        if not self.in_mode:
            self._requested = "mode"
            return [self.profile.mode_command(target_system, target_component)]
        self._requested = "arm"
        return [arm_command_to_wire(target_system, target_component)]

    def exit_request(self, target_system: int, target_component: int) -> tuple[Any, str] | None:
        """The mode to leave the vehicle in, as (command, description), or None to leave it as it is."""
        mode = self.exit_mode if self.exit_mode >= 0 else self.mode_before
        if mode is None or self.custom_mode is None or mode == self.custom_mode:
            return None
        cmd = self.profile.restore_mode_command(target_system, target_component, mode)
        return None if cmd is None else (cmd, self.profile.mode_name(mode))
