"""The link's timers: when the vehicle was last heard, how long the daemon has waited for it, when it counts as lost."""

from __future__ import annotations

import math

from fcbridge.link.constants import HEARTBEAT_GRACE_S

__all__ = ["LinkWatch"]


class LinkWatch:
    """``heartbeat_wait_s``: how long to wait for the vehicle (at start, and again after a loss);
    ``link_timeout_s``: silence after which an up link counts as lost, stretched to two periods of the
    vehicle's ATTITUDE (of its HEARTBEAT before any ATTITUDE) up to HEARTBEAT_GRACE_S: before the daemon's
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
        self.timeout_s = link_timeout_s  # the silence the last loss took (for its message)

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

    def gave_up(self, now: float) -> bool:
        """The link is down and the vehicle has been silent for the whole wait."""
        since = self._lost_at if self._lost_at is not None else self._start
        return since is not None and now - since > self.heartbeat_wait_s

    def timed_out(self, now: float) -> bool:
        """An up link silent for the link timeout: it is lost now (and the wait starts again)."""
        base = self.link_timeout_s
        timeout = min(max(base, 2.0 * self._period_s), max(base, HEARTBEAT_GRACE_S))
        if now - self._last_rx > timeout:
            self._lost_at, self.timeout_s = now, timeout
            return True
        return False
