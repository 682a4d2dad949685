"""The defined hold on stale telemetry: wings level at trim pitch for a configured time, then the autopilot's safe mode.

Sending nothing would leave the last command in force (ArduPlane flies the last forced bank and pitch
until its guided timeout, PX4 the last setpoint until COM_OF_LOSS_T). So while attitude or velocity is
stale the daemon sends the profile's level target; ``hold_s`` after the last fresh telemetry — kept under 80 % of the
autopilot's guided timeout (GUID_TIMEOUT, 3 s where the parameter does not exist) so the autopilot never
falls back to its own guided navigation first — it commands the configured safe mode (LOITER or RTL,
PX4 Hold or RTL), says so, and releases the vehicle: no more targets and no mode command afterwards.
"""

from __future__ import annotations

from fcbridge.daemon.engagement import Engagement
from fcbridge.daemon.outbox import Outbox
from fcbridge.daemon.profiles import Profile

__all__ = ["StaleHold"]

_TIMEOUT_SHARE = 0.8


class StaleHold:
    """One hold at a time; ``since`` is when it started (None: not holding)."""

    def __init__(self, hold_s: float, safe_mode: str) -> None:
        self.hold_s = hold_s
        self.safe_mode = safe_mode
        self.since: float | None = None

    def limit_s(self, guided_timeout_s: float | None) -> float:
        """How long the level target is held before the safe mode."""
        if guided_timeout_s is None:
            return self.hold_s
        return min(self.hold_s, _TIMEOUT_SHARE * guided_timeout_s)

    def step(
        self,
        now: float,
        last_fresh_s: float,
        time_boot_ms: int,
        profile: Profile,
        engagement: Engagement,
        ids: tuple[int, int],
        out: Outbox,
    ) -> None:
        """One tick of stale telemetry while the daemon holds the vehicle it flew; the hold is timed from
        ``last_fresh_s``, the last telemetry that was not stale (what the autopilot last saw answered)."""
        if self.since is None:
            self.since = last_fresh_s
            out.status(4, "FCB: telemetry stale: wings level")
        if engagement.released:
            return
        limit = self.limit_s(profile.safety.guided_timeout_s)
        if now - self.since < limit:
            out.send_many(profile.level_targets(time_boot_ms, *ids))
            return
        mode = profile.safety.safe_mode(self.safe_mode)
        cmd = profile.restore_mode_command(*ids, mode)
        if cmd is not None:
            out.send(cmd)
            out.status(4, f"FCB: stale {limit:.1f} s: {profile.mode_name(mode)} commanded")
        engagement.release()

    def clear(self) -> None:
        self.since = None
