"""PX4's OFFBOARD preconditions as the daemon reads them at link-up, and its landed state.

Read from PX4's parameter reference and Commander (commander_params.c, Commander.cpp, the offboard docs):

- ``COM_RCL_EXCEPT`` (bitmask): the modes where an RC loss is *not* a failsafe: bit 0 Mission, bit 1 Hold,
  bit 2 Offboard. With bit 2 clear, losing (or never having) RC ends OFFBOARD with ``NAV_RCL_ACT``.
- ``COM_RC_IN_MODE``: 0 RC only, 1 MAVLink joystick only, 2 either with fallback, 3 either (first kept),
  4 stick input disabled. Only 4 flies without any manual control input; with 0–3 and bit 2 clear a
  companion without RC is thrown out of OFFBOARD ("no manual control input").
- ``COM_OBL_RC_ACT``: what flies when the setpoints stop for ``COM_OF_LOSS_T``: 0 Position, 1 Altitude,
  2 Stabilized, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm. For a fixed wing flown by a companion,
  2 (manual: nobody on the sticks), 4 (lands wherever it is), 6 and 7 (motor off in the air) are unsafe.
- ``COM_OF_LOSS_T`` (s, default 1): how long PX4 flies the last setpoint without a new one. Longer than
  ``OFFBOARD_LOSS_WARN_S``: a stuck companion's last attitude and thrust are flown that long.
- EXTENDED_SYS_STATE.landed_state: the thrust setpoint stays 0 until it says MAV_LANDED_STATE_IN_AIR (2);
  unknown counts as on the ground.
"""

from __future__ import annotations

import logging
import math

__all__ = ["OFFBOARD_LOSS_WARN_S", "PX4_PRECONDITION_PARAMS", "UNSAFE_OFFBOARD_LOSS_ACTIONS", "Px4Preconditions"]

_log = logging.getLogger(__name__)

PX4_PRECONDITION_PARAMS = ("COM_RCL_EXCEPT", "COM_RC_IN_MODE", "COM_OBL_RC_ACT", "COM_OF_LOSS_T")
UNSAFE_OFFBOARD_LOSS_ACTIONS = {2: "Stabilized", 4: "Land", 6: "Terminate", 7: "Disarm"}
OFFBOARD_LOSS_WARN_S = 3.0
_RCL_EXCEPT_OFFBOARD = 1 << 2
_RC_IN_MODE_NO_STICKS = 4
_IN_AIR = 2


class Px4Preconditions:
    """The four parameters as PX4 reports them, the warnings they call for, and the landed state."""

    def __init__(self) -> None:
        self.values: dict[str, float] = {}
        self.airborne = False
        self.offboard_loss_s: float | None = None
        self._reported = False

    def on_parameter(self, name: str, value: float) -> list[str]:
        """One reported parameter; returns the warnings (STATUSTEXT, ≤ 50 characters) it completes."""
        if name not in PX4_PRECONDITION_PARAMS or not math.isfinite(value):
            return []
        self.values[name] = float(value)
        _log.info("PX4 %s = %g", name, value)
        if name in ("COM_RCL_EXCEPT", "COM_RC_IN_MODE"):
            return self._rc_warning()
        if name == "COM_OBL_RC_ACT":
            action = UNSAFE_OFFBOARD_LOSS_ACTIONS.get(int(value))
            if action is None:
                return []
            _log.warning("COM_OBL_RC_ACT = %d (%s): unsafe offboard-loss action for a companion", value, action)
            return [f"FCB: COM_OBL_RC_ACT={int(value)} {action}: unsafe"]
        self.offboard_loss_s = float(value) if value > 0 else None
        if value > OFFBOARD_LOSS_WARN_S:
            _log.warning("COM_OF_LOSS_T = %g s: a stalled companion's last setpoint is flown that long", value)
            return [f"FCB: COM_OF_LOSS_T={value:g}s: last setpoint flown"]
        return []

    def _rc_warning(self) -> list[str]:
        if "COM_RCL_EXCEPT" not in self.values or "COM_RC_IN_MODE" not in self.values:
            return []
        excepted = int(self.values["COM_RCL_EXCEPT"]) & _RCL_EXCEPT_OFFBOARD
        if excepted or int(self.values["COM_RC_IN_MODE"]) == _RC_IN_MODE_NO_STICKS:
            return []
        _log.warning(
            "COM_RCL_EXCEPT = %d (bit 2 clear), COM_RC_IN_MODE = %d: OFFBOARD ends when RC is lost or absent",
            self.values["COM_RCL_EXCEPT"],
            self.values["COM_RC_IN_MODE"],
        )
        return ["FCB: COM_RCL_EXCEPT/COM_RC_IN_MODE: RC loss exits"]

    @property
    def landed_reported(self) -> bool:
        """An EXTENDED_SYS_STATE has come in (before it, ``airborne`` is False for want of one)."""
        return self._reported

    def on_landed_state(self, landed_state: int) -> list[str]:
        """EXTENDED_SYS_STATE.landed_state; a warning when the vehicle is reported on the ground."""
        was = self.airborne or not self._reported
        self._reported, self.airborne = True, int(landed_state) == _IN_AIR
        if was and not self.airborne:
            _log.warning("PX4 reports landed state %d: thrust 0", landed_state)
            return ["FCB: vehicle not in the air: thrust 0"]
        return []
