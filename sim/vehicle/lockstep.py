"""Where the lockstep exchange stands: stepping or not, suspended after a timeout, the awaited target time."""

from __future__ import annotations

__all__ = ["LockstepState"]


class LockstepState:
    """The lockstep bookkeeping the core and its target handler share (see VehicleCore's protocol).

    ``active``: the driver is stepping in lockstep. ``suspended``: a target timed out while engaged, so the
    vehicle flies in real time until GUIDED is re-engaged. ``awaiting_ms``: the time_boot_ms of the telemetry
    set sent, whose target is awaited. ``ready``: that target has arrived, step now.
    """

    def __init__(self) -> None:
        self.active = False
        self.suspended = False
        self.awaiting_ms: int | None = None
        self.ready = False

    def set_active(self, active: bool) -> None:
        """Stepping on (a suspension ends) or off (nothing is awaited any more)."""
        self.active = active
        if active:
            self.suspended = False
        else:
            self.awaiting_ms = None
            self.ready = False

    def await_target(self, time_boot_ms: int) -> None:
        """The telemetry set for time_boot_ms is out: its target is awaited."""
        self.awaiting_ms = int(time_boot_ms)
        self.ready = False

    def step_done(self) -> None:
        """The awaited step is done: nothing is awaited until the next set."""
        self.awaiting_ms = None
        self.ready = False

    def suspend(self) -> int | None:
        """The awaited target never came: leave lockstep until re-engaged; returns the time that was awaited."""
        waited = self.awaiting_ms
        self.set_active(False)
        self.suspended = True
        return waited
