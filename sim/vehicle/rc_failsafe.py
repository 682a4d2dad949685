"""An injectable RC loss (the SIM_RC_FAIL parameter, as ArduPilot's SITL has it) and the stages of its failsafe."""

from __future__ import annotations

import math

__all__ = ["RcLoss"]


class RcLoss:
    """Watches SIM_RC_FAIL (0 = RC healthy, anything else = no RC) and says which failsafe stage falls due.

    ``stages`` are the delays (s of vehicle time after the loss) of the autopilot's failsafe stages, e.g.
    ArduPlane's FS_SHORT_TIMEOUT and FS_LONG_TIMEOUT, read at each call; each fires once per loss, and RC
    coming back re-arms them.
    """

    def __init__(self) -> None:
        self._lost_at = math.inf
        self._fired = 0

    def due(self, rc_failed: bool, boot_s: float, stages: tuple[float, ...]) -> int | None:
        """The index of the stage falling due at boot_s (None: none)."""
        if not rc_failed:
            self._lost_at, self._fired = math.inf, 0
            return None
        if self._lost_at == math.inf:
            self._lost_at = boot_s
        if self._fired < len(stages) and boot_s - self._lost_at >= stages[self._fired]:
            self._fired += 1
            return self._fired - 1
        return None
