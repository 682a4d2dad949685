"""The link's timers: when the vehicle was last heard, how long the daemon has waited for it, when it counts as lost."""

from __future__ import annotations

import math

__all__ = ["SLOW_LINK_TIMEOUT_S", "LinkWatch"]

# the longest the link timeout stretches for a vehicle that sends slowly: two periods of a 1 Hz HEARTBEAT
SLOW_LINK_TIMEOUT_S = 2.0


class LinkWatch:
    """``heartbeat_wait_s``: how long to wait for the vehicle (at start, and again after a loss);
    ``link_timeout_s``: silence after which an up link counts as lost, stretched to two periods of the
    vehicle's ATTITUDE (of its HEARTBEAT before any ATTITUDE) up to SLOW_LINK_TIMEOUT_S: before the daemon's
    stream request takes effect an autopilot may send at 1 Hz (ArduPlane's default rates, or its HEARTBEAT
    alone), and a 0.5 s timeout would call that link lost every second."""

    def __init__(self, heartbeat_wait_s: float, link_timeout_s: float) -> None:
        self.heartbeat_wait_s = heartbeat_wait_s
        self.link_timeout_s = link_timeout_s
        self._start: float | None = None
        self._last_rx = -math.inf
        self._lost_at: float | None = None
        self._last_attitude: float | None = None
        self._period_s = 1.0  # the vehicle's ATTITUDE period as last seen (a HEARTBEAT's until then)
        self.timeout_s = link_timeout_s  # the silence that counts as a loss now

    def start(self, now: float) -> None:
        if self._start is None:
            self._start = now

    def heard(self, now: float, attitude: bool = False) -> None:
        """A message from the vehicle now (``attitude``: an ATTITUDE)."""
        if attitude:
            if self._last_attitude is not None and now > self._last_attitude:
                self._period_s = now - self._last_attitude
            self._last_attitude = now
        self._last_rx = now
        self._lost_at = None
        self.timeout_s = min(
            max(self.link_timeout_s, 2.0 * self._period_s), max(self.link_timeout_s, SLOW_LINK_TIMEOUT_S)
        )

    def gave_up(self, now: float) -> bool:
        """The link is down and the vehicle has been silent for the whole wait."""
        since = self._lost_at if self._lost_at is not None else self._start
        return since is not None and now - since > self.heartbeat_wait_s

    def timed_out(self, now: float) -> bool:
        """An up link silent for the link timeout: it is lost now (and the wait starts again)."""
        if now - self._last_rx > self.timeout_s:
            self._lost_at = now
            return True
        return False
