"""Engagement: the vehicle's armed state and mode from HEARTBEAT and COMMAND_ACK, the mode and arm requests, the mode left on exit.

The daemon flies only while the vehicle is armed in the profile's mode (GUIDED, OFFBOARD) and, with
``engage_on = "daemon"`` (the default), only while it is there because the daemon put it there: a mode
the daemon did not set (a fence recovery, a ground station, the pilot) is never an engagement. With
``auto_engage`` it asks for the mode (MAV_CMD_DO_SET_MODE) and then for arming, at most every 0.5 s,
after the profile's target-stream lead (PX4) and once the autopilot's safety parameters are read; it asks
for arming only while the profile's safety says airborne (PX4: EXTENDED_SYS_STATE in the air; ArduPlane:
HEARTBEAT ACTIVE), else it says so once and waits (a vehicle on the ground is never armed by the daemon, nor,
while disarmed, put in the daemon's mode; PX4's thrust stays 0). A COMMAND_ACK that accepts the request
counts at once: the ack precedes the vehicle's next telemetry on this link, so engagement is seen at a
deterministic point of a lockstep run (a 1 Hz HEARTBEAT would not be). The daemon engages once: when the
vehicle leaves the mode by anyone else's hand (a failsafe, the pilot, a ground station), or is disarmed by
anyone, it is released — no mode or arm command for the rest of the session, on exit neither; after a link
loss it asks for nothing until the vehicle's next HEARTBEAT, read against the last one before the silence. It never
disarms. On exit, while the vehicle is still in the daemon's mode, it restores the mode the vehicle had
before (or a configured one), never a manual mode: the safe mode instead.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.daemon.profiles.base import Profile
from fcbridge.link.messages.housekeeping import arm_command_to_wire, statustext_to_wire

__all__ = ["DISARM_RELEASE_S", "Engagement"]

DISARM_RELEASE_S = 1.5  # disarmed this long (beyond one HEARTBEAT period): released

_log = logging.getLogger(__name__)
_RETRY_S = 0.5
_DISARMED_TEXT = "FCB: disarmed: released, no arm or mode cmds"
# a HEARTBEAT sent before the vehicle took the daemon's mode can arrive just after its ack
_ACK_GRACE_S = 0.3


class Engagement:
    """Armed / in-mode state of the target vehicle and the requests that change it."""

    def __init__(
        self,
        profile: Profile,
        *,
        auto_engage: bool,
        exit_mode: int = -1,
        engage_on: str = "daemon",
        safe_mode: str = "loiter",
    ) -> None:
        self.profile = profile
        self.auto_engage = auto_engage
        self.exit_mode = exit_mode
        self.engage_on = engage_on
        self.safe_mode = safe_mode
        self.armed = False
        self.in_mode = False
        self.owned = False  # in the mode because the daemon's own request put it there
        self.released = False  # left the mode by another's hand: the daemon commands no mode any more
        self.custom_mode: int | None = None
        self.mode_before: int | None = None  # the vehicle's mode when the daemon first changed it
        self._requested = ""
        self._last_request = -math.inf
        self._owned_at = -math.inf
        self._stream_since: float | None = None
        self._checks_from: float | None = None  # link-up: the safety parameters were asked for then
        self._ground_said = False
        self._disarmed_at: float | None = None  # when an armed vehicle was seen disarmed (and has stayed so)
        self._silenced = False  # the link was lost: the vehicle's state is unknown until its next HEARTBEAT

    @property
    def _taken(self) -> bool:
        """The mode the vehicle is in is the daemon's to fly: it set it, or any hand-over counts."""
        return self.owned or self.engage_on == "any"

    @property
    def engaged(self) -> bool:
        return (
            self.armed and self.in_mode and self._taken and not self._silenced and self.profile.safety.refusal is None
        )

    @property
    def foreign(self) -> bool:
        """Armed in the profile's mode, but not one the daemon may fly: another set it (engage_on = "daemon"),
        or the daemon was released."""
        return self.armed and self.in_mode and not self._taken

    def on_heartbeat(self, msg: Any, now: float = 0.0) -> None:
        was_armed = self.armed
        self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        if self.armed:
            self._disarmed_at = None
        elif was_armed and self._disarmed_at is None:
            self._disarmed_at = now  # by the pilot, a ground station or the autopilot: never armed again
        self.profile.safety.on_system_status(int(msg.system_status))
        first = self.custom_mode is None
        self.custom_mode = int(msg.custom_mode)
        self.in_mode = self.profile.in_engaged_mode(self.custom_mode)
        if self.in_mode and (self._requested == "mode" or (first and self.auto_engage)):
            # the daemon's own request took effect (its ack lost), or --engage found the vehicle in the mode
            self._own(now)
        elif not self.in_mode and self.owned and now - self._owned_at > _ACK_GRACE_S:
            self.owned, self.released = False, True
        if not self.in_mode and self._requested == "":
            self.mode_before = self.custom_mode  # the pilot's mode, until the daemon first asks for its own
        self._silenced = False

    def on_ack(self, msg: Any, now: float = 0.0) -> None:
        if msg.result != mavlink.MAV_RESULT_ACCEPTED:
            return
        if msg.command == mavlink.MAV_CMD_DO_SET_MODE and self._requested == "mode":
            self.in_mode = True
            self._own(now)
        elif msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and self._requested == "arm":
            self.armed = True

    def _own(self, now: float) -> None:
        if not self.owned and not self.released:
            self.owned, self._owned_at = True, now

    def release(self) -> None:
        """The daemon itself gives the vehicle up (its safe mode after a hold): never engaged again."""
        self.owned, self.released = False, True

    def on_link_up(self, now: float) -> None:
        """The safety parameters have just been asked for: engagement waits for them (at most a while)."""
        if self._checks_from is None:
            self._checks_from = now

    def on_link_lost(self) -> None:
        """No message within the link timeout: nothing is requested until the vehicle's next HEARTBEAT, which is
        read against the last one heard before the silence (a disarm or another's mode meanwhile releases, as
        ever: a request sent first would have armed a vehicle the pilot disarmed); PX4's setpoint stream starts
        again."""
        self._silenced = True
        self._stream_since = None

    def note_target_sent(self, now: float) -> None:
        """A target went out: the stream PX4 wants before OFFBOARD has started (or goes on)."""
        if self._stream_since is None:
            self._stream_since = now

    def requests(self, now: float, target_system: int, target_component: int) -> list[Any]:
        """The next mode or arm request, if one is due."""
        safety = self.profile.safety
        if self._silenced:
            return []
        if self._disarmed_at is not None:
            # a disarm is the pilot's or the autopilot's word: no arm request ever follows it; one that lasts
            # (not a HEARTBEAT out of place) releases the vehicle
            if now - self._disarmed_at >= DISARM_RELEASE_S and not self.released:
                _log.warning("the vehicle was disarmed: released, no arm or mode commands")
                self.owned, self.released = False, True
                return [statustext_to_wire(4, _DISARMED_TEXT)]
            return []
        if not self.auto_engage or self.engaged or self.released or safety.refusal is not None:
            return []
        if now - self._last_request < _RETRY_S:
            return []
        wait = safety.parameter_wait_s
        if wait > 0 and not safety.checked and (self._checks_from is None or now - self._checks_from < wait):
            return []  # FENCE_ACTION (ArduPlane) first: a guided fence recovery forbids engaging
        lead = self.profile.streams_first_s
        if lead > 0 and (self._stream_since is None or now - self._stream_since < lead):
            return []  # PX4 refuses OFFBOARD before the setpoint stream has run for a moment
        self._last_request = now
        if not self.armed and not safety.airborne:
            # standing disarmed on the ground: neither arm nor mode (a pilot who then arms finds the mode left)
            return self._on_the_ground()
        if not self.in_mode or not self._taken:
            self._requested = "mode"
            return [self.profile.mode_command(target_system, target_component)]
        self._requested = "arm"
        return [arm_command_to_wire(target_system, target_component)]

    def _on_the_ground(self) -> list[Any]:
        """Disarmed and not reported in the air: no arm command (the thrust stays 0); said once."""
        if self._ground_said or not self.profile.safety.landed_reported:
            return []
        self._ground_said = True
        text = self.profile.safety.ground_text
        _log.warning("%s (the vehicle says it is on the ground)", text)
        return [statustext_to_wire(4, text)]

    def exit_request(self, target_system: int, target_component: int) -> tuple[Any, str] | None:
        """The mode to leave the vehicle in, as (command, description), or None to leave it as it is: only
        while the vehicle is still in the mode the daemon set, and never a manual mode."""
        if self._silenced or self.released or not self.in_mode or not self._taken:
            return None  # silenced: the mode it is in now is unknown (a failsafe may have taken it)
        mode = self.exit_mode if self.exit_mode >= 0 else self.mode_before
        if mode is None or self.custom_mode is None or mode == self.custom_mode:
            return None
        if self.profile.safety.is_manual(mode):
            mode = self.profile.safety.safe_mode(self.safe_mode)
        cmd = self.profile.restore_mode_command(target_system, target_component, mode)
        return None if cmd is None else (cmd, self.profile.mode_name(mode))
