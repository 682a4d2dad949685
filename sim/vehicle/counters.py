"""The vehicle's counters: one typed record its collaborators count into."""

from __future__ import annotations

from dataclasses import dataclass, replace

__all__ = ["VehicleCounters"]


@dataclass(slots=True)
class VehicleCounters:
    """What the vehicle counted; SYS_STATUS reports the totals (see VehicleCore.sys_status docs).

    One instance per vehicle, owned by VehicleCore and incremented by its collaborators; ``snapshot`` is the
    copy a report keeps.
    """

    targets_received: int = 0
    targets_accepted: int = 0
    targets_ignored: int = 0
    targets_invalid: int = 0
    targets_clipped: int = 0
    targets_stale: int = 0
    wrong_target: int = 0
    commands: int = 0
    commands_unsupported: int = 0
    forwarded_to_companion: int = 0
    forwarded_to_gcs: int = 0
    forward_rate_limited: int = 0
    target_timeouts: int = 0
    companion_link_losses: int = 0
    physics_steps: int = 0
    lockstep_steps: int = 0
    lockstep_timeouts: int = 0
    realtime_overruns: int = 0

    def snapshot(self) -> VehicleCounters:
        """A copy that later counting does not change."""
        return replace(self)
