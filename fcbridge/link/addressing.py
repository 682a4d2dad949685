"""Where a MAVLink message is addressed: its (target_system, target_component), 0 meaning broadcast.

Also importable from ``fcbridge.link.framing``.
"""

from __future__ import annotations

from dataclasses import dataclass

from fcbridge.link.constants import mavlink

__all__ = ["MessageTarget", "message_target"]


@dataclass(frozen=True, slots=True)
class MessageTarget:
    """Where a message is addressed; 0 means broadcast for either id."""

    system_id: int
    component_id: int


def message_target(msg: mavlink.MAVLink_message) -> MessageTarget | None:
    """The (target_system, target_component) of a message, or None if it has no target fields.

    Messages that carry only ``target_system`` (SET_MODE) are addressed to every component (0).
    """
    ts = getattr(msg, "target_system", None)
    if ts is None:
        return None
    return MessageTarget(int(ts), int(getattr(msg, "target_component", 0)))
