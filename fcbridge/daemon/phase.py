"""The daemon's session phase: one enum, the events that move it, one transition table (as h11's ``_state.py``).

A session goes WAITING (no traffic from the vehicle) → DETECTING (traffic, profile not yet known) →
STREAMS (profile known, telemetry requested, none usable yet) → READY (telemetry flowing, the
controller tracks the measured input, nothing is integrated) → ENGAGED (armed in the profile's mode,
the controller flies) ⇄ HOLDING (it flew, and the vehicle left the mode, the telemetry went stale or
the autopilot rebooted: the controller tracks again, and re-engages bumplessly if the vehicle is
handed back) → EXITING (the scenario is flown, the vehicle never answered, or the link was lost
after engagement). A link loss before that returns to WAITING.

`transition` is a pure function of (phase, event); a pair the table does not list leaves the phase as it
is (the event means nothing there: a stale sample while READY, a second LINK_UP).
"""

from __future__ import annotations

import logging
from enum import Enum

__all__ = ["TRANSITIONS", "Event", "ExitReason", "Phase", "PhaseState", "transition"]


class Phase(Enum):
    WAITING = "waiting for the vehicle"
    DETECTING = "detecting the profile"
    STREAMS = "streams requested"
    READY = "ready"
    ENGAGED = "engaged"
    HOLDING = "holding"
    EXITING = "exiting"


class Event(Enum):
    LINK_UP = "a message from the vehicle after silence"
    PROFILE_KNOWN = "the autopilot profile is chosen or detected"
    TELEMETRY = "a usable telemetry set or sample"
    ENGAGE = "armed in the profile's mode with fresh telemetry: the controller starts"
    DISENGAGE = "the vehicle left the mode or was disarmed"
    STALE = "attitude or velocity older than the stale limit"
    REBOOT = "the autopilot's clock started again"
    LINK_LOST = "no message within the link timeout"
    FINISH = "the session is over (an ExitReason says why)"


class ExitReason(Enum):
    """Why a session ended; fcbridge.cli (and fcbridge.run) map these to exit codes."""

    COMPLETED = "the scenario's duration was flown"
    STOPPED = "stop() before the end"
    NO_VEHICLE = "no MAVLink traffic from the vehicle within the wait"
    LINK_LOST = "the link was lost after engagement"


_log = logging.getLogger(__name__)
_ANY = tuple(Phase)
_LINKED = (Phase.DETECTING, Phase.STREAMS, Phase.READY, Phase.ENGAGED, Phase.HOLDING)
_FLYING = (Phase.READY, Phase.ENGAGED, Phase.HOLDING)

TRANSITIONS: dict[tuple[Phase, Event], Phase] = {
    (Phase.WAITING, Event.LINK_UP): Phase.DETECTING,
    (Phase.DETECTING, Event.PROFILE_KNOWN): Phase.STREAMS,
    (Phase.STREAMS, Event.TELEMETRY): Phase.READY,
    (Phase.READY, Event.ENGAGE): Phase.ENGAGED,
    (Phase.HOLDING, Event.ENGAGE): Phase.ENGAGED,
    (Phase.ENGAGED, Event.DISENGAGE): Phase.HOLDING,
    (Phase.ENGAGED, Event.STALE): Phase.HOLDING,
    **{(p, Event.REBOOT): Phase.STREAMS for p in _FLYING},
    **{(p, Event.LINK_LOST): Phase.WAITING for p in _LINKED},
    **{(p, Event.FINISH): Phase.EXITING for p in _ANY},
}


def transition(phase: Phase, event: Event) -> Phase:
    """The phase after ``event`` in ``phase`` (unchanged where the table has no entry)."""
    return TRANSITIONS.get((phase, event), phase)


class PhaseState:
    """The session's one phase, moved only through `transition` (the core and its control path share it)."""

    def __init__(self) -> None:
        self.phase = Phase.WAITING

    def fire(self, event: Event) -> None:
        new = transition(self.phase, event)
        if new is not self.phase:
            _log.debug("phase %s -> %s (%s)", self.phase.name, new.name, event.name)
            self.phase = new
