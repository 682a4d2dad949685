"""The link's timers: when the vehicle was last heard, how long the daemon has waited for it, when it counts as lost."""

from __future__ import annotations

import math

__all__ = ["LinkWatch"]


class LinkWatch:
    """``heartbeat_wait_s``: how long to wait for the vehicle (at start, and again after a loss);
    ``link_timeout_s``: silence after which an up link counts as lost."""

    def __init__(self, heartbeat_wait_s: float, link_timeout_s: float) -> None:
        self.heartbeat_wait_s = heartbeat_wait_s
        self.link_timeout_s = link_timeout_s
        self._start: float | None = None
        self._last_rx = -math.inf
        self._lost_at: float | None = None

    def start(self, now: float) -> None:
        if self._start is None:
            self._start = now

    def heard(self, now: float) -> None:
        self._last_rx = now
        self._lost_at = None

    def gave_up(self, now: float) -> bool:
        """The link is down and the vehicle has been silent for the whole wait."""
        since = self._lost_at if self._lost_at is not None else self._start
        return since is not None and now - since > self.heartbeat_wait_s

    def timed_out(self, now: float) -> bool:
        """An up link silent for the link timeout: it is lost now (and the wait starts again)."""
        if now - self._last_rx > self.link_timeout_s:
            self._lost_at = now
            return True
        return False
