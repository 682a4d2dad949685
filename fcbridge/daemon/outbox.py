"""The daemon's outgoing datagrams: encoded frames queued for the loop, STATUSTEXT with a per-kind rate limit, the HEARTBEAT."""

from __future__ import annotations

import logging
import math
from typing import Any

from fcbridge.link.framing import MavCodec
from fcbridge.link.messages.housekeeping import companion_heartbeat_to_wire, statustext_to_wire

__all__ = ["Outbox"]

_log = logging.getLogger(__name__)


class Outbox:
    """Datagrams to send, each as its frames; ``now`` is the daemon's clock as the core last saw it."""

    def __init__(self, codec: MavCodec) -> None:
        self.codec = codec
        self.now = 0.0
        self._out: list[tuple[bytes, ...]] = []
        self._last_text: dict[str, float] = {}
        self._last_hb = -math.inf

    def send(self, msg: Any) -> None:
        self.send_many([msg])

    def send_many(self, msgs: list[Any]) -> None:
        """Encode messages into one datagram (MAVLink frames may share a datagram)."""
        self._out.append(tuple(self.codec.encode(m) for m in msgs))

    def send_each(self, msgs: list[Any]) -> None:
        """One datagram per message."""
        for m in msgs:
            self.send(m)

    def status(self, severity: int, text: str, key: str | None = None) -> None:
        """STATUSTEXT (≤ 50 chars); with a key, at most one per second of that kind (a flood of bad
        requests must not become a flood of messages)."""
        if key is not None:
            if self.now - self._last_text.get(key, -math.inf) < 1.0:
                return
            self._last_text[key] = self.now
        _log.info("%s", text)
        self.send(statustext_to_wire(severity, text[:50]))

    def heartbeat(self, now: float) -> None:
        """The companion's HEARTBEAT, once a second."""
        if now - self._last_hb >= 1.0:
            self._last_hb = now
            self.send(companion_heartbeat_to_wire())

    def take(self) -> list[tuple[bytes, ...]]:
        """The datagrams queued since the last call, in order."""
        out, self._out = self._out, []
        return out
