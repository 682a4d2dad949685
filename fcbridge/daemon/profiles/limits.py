"""An autopilot's roll and pitch limits, read from the parameters it reports, for the profile that flies it."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping

__all__ = ["LimitReader"]

_log = logging.getLogger(__name__)


def _plausible(which: str, deg: float) -> bool:
    """Whether a reported value can be a limit of this kind: 0 < |limit| ≤ 90°, pitch_min negative, the others
    positive. Anything else is a wrong parameter, not the autopilot's intent: flown, a negative roll limit would
    pin the bank and crossed pitch limits the pitch."""
    return 0.0 < (-deg if which == "pitch_min" else deg) <= 90.0


class LimitReader:
    """``params``: parameter name → (``roll`` | ``pitch_min`` | ``pitch_max``, scale to degrees);
    ``roll_max_deg``: the daemon's own roll limit (a smaller autopilot limit is worth a warning)."""

    def __init__(self, params: Mapping[str, tuple[str, float]], roll_max_deg: float) -> None:
        self.params = dict(params)
        self.roll_max_deg = roll_max_deg
        self.limits: dict[str, float] = {}

    def read(
        self, name: str, value: float, apply: Callable[[float | None, float | None, float | None], None]
    ) -> list[str]:
        """Take one reported parameter and ``apply(roll_max_rad, pitch_min_rad, pitch_max_rad)`` the limits
        known so far; returns the warnings for the ground station."""
        if name not in self.params or not math.isfinite(value):
            return []
        which, scale = self.params[name]
        deg = float(value) * scale
        if not _plausible(which, deg):
            _log.warning(
                "autopilot limit %s = %g ignored: %g deg is no %s limit (0 < |limit| ≤ 90)", name, value, deg, which
            )
            return [f"FCB: bad {name}={value:g} ignored"]  # within a STATUSTEXT's 50 characters
        self.limits[which] = math.radians(deg)
        apply(self.limits.get("roll"), self.limits.get("pitch_min"), self.limits.get("pitch_max"))
        _log.info("autopilot limit %s = %g", name, value)
        roll_deg = math.degrees(self.limits.get("roll", math.inf))
        if which == "roll" and roll_deg < self.roll_max_deg - 1e-6:
            return [f"FCB: autopilot roll limit {roll_deg:.0f} < {self.roll_max_deg:g} deg"]
        return []
