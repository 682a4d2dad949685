"""What each autopilot's own safety logic means for the daemon: its pilot modes, its safe modes, the parameters that
must be read before engaging (ArduPlane's FENCE_ACTION and GUID_TIMEOUT).

A profile carries one of these as ``profile.safety``. Values read from the sources:

- ArduPlane custom modes (ArduPlane/mode.h): MANUAL 0, STABILIZE 2, TRAINING 3, ACRO 4 are flown by the
  pilot's sticks; RTL 11, LOITER 12 fly themselves. ``FENCE_ACTION`` (libraries/AC_Fence/AC_Fence.h,
  ``AC_Fence::Action``): 6 GUIDED and 7 GUIDED_THROTTLE_PASS recover from a breach *in GUIDED*, the
  daemon's own mode, so the daemon refuses to engage where either is set. ``GUID_TIMEOUT`` (master, s):
  how long a forced attitude lasts without a new target (3 s hard-coded up to 4.6).
- ArduPlane's HEARTBEAT system_status is MAV_STATE_ACTIVE exactly while ``is_flying()``
  (GCS_MAVLINK_Plane::vehicle_system_status; CRITICAL in a failsafe, EMERGENCY after a crash, STANDBY else):
  the daemon arms an ArduPlane only while it says ACTIVE, never one standing on the ground.
- PX4 main modes (custom_mode bits 16–23, sub mode bits 24–31): MANUAL 1, ACRO 5, STABILIZED 7 are the
  pilot's; Hold is AUTO (4) / LOITER (3), RTL is AUTO (4) / RTL (5).
"""

from __future__ import annotations

import logging
import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["ARDUPLANE_FENCE_GUIDED", "ArduPlaneSafety", "Px4Safety", "SimulatorSafety"]

from fcbridge.daemon.profiles.px4_checks import PX4_PRECONDITION_PARAMS, Px4Preconditions

_log = logging.getLogger(__name__)

ARDUPLANE_FENCE_GUIDED = {6: "Guided", 7: "GuidedThrottlePass"}
_ARDUPLANE_MANUAL = frozenset({0, 2, 3, 4})
_ARDUPLANE_SAFE = {"loiter": 12, "rtl": 11}
_ARDUPLANE_GUIDED_TIMEOUT_S = 3.0


class ArduPlaneSafety:
    """ArduPlane: engaging waits for FENCE_ACTION (``checked``; at most ``parameter_wait_s``); GUID_TIMEOUT where it
    exists; ``airborne`` while the HEARTBEAT says ACTIVE (is_flying), ``landed_reported`` while it says STANDBY."""

    parameter_names = ("FENCE_ACTION", "GUID_TIMEOUT")
    parameter_wait_s = 1.5
    ground_text = "FCB: not flying (STANDBY): not arming"

    def __init__(self) -> None:
        self.refusal: str | None = None
        self.checked = False  # FENCE_ACTION answered
        self.guided_timeout_s: float | None = _ARDUPLANE_GUIDED_TIMEOUT_S
        self.airborne = False  # until a HEARTBEAT says ACTIVE; ArduPlane's TECS keeps the throttle either way
        self.landed_reported = False

    def on_system_status(self, system_status: int) -> None:
        self.airborne = system_status == mavlink.MAV_STATE_ACTIVE
        self.landed_reported = system_status == mavlink.MAV_STATE_STANDBY

    def on_parameter(self, name: str, value: float) -> list[str]:
        if not math.isfinite(value):
            return []
        if name == "FENCE_ACTION":
            self.checked = True
            action = ARDUPLANE_FENCE_GUIDED.get(int(value))
            if action is None:
                self.refusal = None
                return []
            _log.warning("FENCE_ACTION = %d (%s): a fence breach would recover in GUIDED; not engaging", value, action)
            self.refusal = f"FCB: FENCE_ACTION={int(value)} guided: not engaging"
            return [self.refusal]
        if name == "GUID_TIMEOUT" and value > 0:
            self.guided_timeout_s = float(value)
            _log.info("autopilot GUID_TIMEOUT = %g s", value)
        return []

    @property
    def setpoint_timeout_s(self) -> float | None:
        """How long the autopilot keeps flying a target without a new one (the link budget's floor)."""
        return self.guided_timeout_s

    def on_landed_state(self, landed_state: int) -> list[str]:
        return []

    def is_manual(self, custom_mode: int) -> bool:
        return custom_mode in _ARDUPLANE_MANUAL

    def safe_mode(self, which: str) -> int:
        return _ARDUPLANE_SAFE[which]


class SimulatorSafety(ArduPlaneSafety):
    """fcbridge's simulator speaks ArduPlane's modes and has no fence or guided timeout to read."""

    parameter_names: tuple[str, ...] = ()
    parameter_wait_s = 0.0

    def __init__(self) -> None:
        super().__init__()
        self.checked = True
        self.airborne = True  # the simulator's air start: the scenario is a flight from its first state

    def on_system_status(self, system_status: int) -> None:
        return None


class Px4Safety:
    """PX4: no parameter blocks engagement (the OFFBOARD preconditions are warnings, `Px4Preconditions`);
    Hold or RTL as the safe mode; thrust only once EXTENDED_SYS_STATE says in the air (``airborne``)."""

    parameter_names = PX4_PRECONDITION_PARAMS
    parameter_wait_s = 0.0
    ground_text = "FCB: not in the air: not arming, thrust 0"

    def __init__(self) -> None:
        self.refusal: str | None = None
        self.checked = True
        self.guided_timeout_s: float | None = None
        self.preconditions = Px4Preconditions()

    @property
    def airborne(self) -> bool:
        return self.preconditions.airborne

    @property
    def landed_reported(self) -> bool:
        return self.preconditions.landed_reported

    @property
    def setpoint_timeout_s(self) -> float:
        """COM_OF_LOSS_T as PX4 reported it (its default 1 s until then)."""
        return self.preconditions.offboard_loss_s or 1.0

    def on_landed_state(self, landed_state: int) -> list[str]:
        return self.preconditions.on_landed_state(landed_state)

    def on_system_status(self, system_status: int) -> None:
        return None  # PX4 says in the air in EXTENDED_SYS_STATE

    def on_parameter(self, name: str, value: float) -> list[str]:
        return self.preconditions.on_parameter(name, value)

    def is_manual(self, custom_mode: int) -> bool:
        return (int(custom_mode) >> 16) & 0xFF in (1, 5, 7)

    def safe_mode(self, which: str) -> int:
        return (4 << 16) | ((3 if which == "loiter" else 5) << 24)
