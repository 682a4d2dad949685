"""GUIDED targets: roll and load-factor (or angle) targets, their clipping to the limits, and their per-axis timeouts."""

from __future__ import annotations

import math
from dataclasses import dataclass

from fcbridge.link.constants import NZ_TARGET_NAME, mavlink
from fcbridge.link.drops import WireValueError
from fcbridge.link.framing import MAVLinkMessage
from fcbridge.link.geometry import euler_from_quaternion
from fcbridge.link.messages.housekeeping import NamedValueFloat
from fcbridge.link.messages.targets import RollLoadTarget
from sim.plants.aircraft import AttitudeCommand

__all__ = [
    "AngleTarget",
    "AngleTargets",
    "GuidedLimits",
    "GuidedTargets",
    "arduplane_target_from_wire",
    "px4_target_from_wire",
]

_MSG = mavlink
_QUAT_NORM_TOL = 1e-3


@dataclass(frozen=True, slots=True)
class AngleTarget:
    """An angle target as an autopilot reads SET_ATTITUDE_TARGET (None = that axis not given).

    thrust: 0..1 (ArduPlane: throttle percent / 100; PX4: normalised forward thrust).
    """

    time_boot_ms: int
    roll_rad: float | None
    pitch_rad: float | None
    yaw_rad: float | None
    thrust: float | None


def _euler_from_q(msg: MAVLinkMessage, use: tuple[bool, bool, bool]) -> tuple[float | None, ...]:
    """(roll, pitch, yaw) from q for the axes in use (None elsewhere); raises WireValueError for a bad q."""
    if not any(use):
        return (None, None, None)
    name = msg.get_type()
    q = [float(c) for c in msg.q]
    if not all(math.isfinite(c) for c in q):
        raise WireValueError(name, "q", q, "non-finite")
    norm = math.sqrt(sum(c * c for c in q))
    if abs(norm - 1.0) > _QUAT_NORM_TOL:
        raise WireValueError(name, "q", q, "not a unit quaternion")
    euler = euler_from_quaternion([c / norm for c in q])
    return tuple(a if u else None for a, u in zip(euler, use))


def _thrust(msg: MAVLinkMessage, ignored: float | None) -> float | None:
    """thrust in [0, 1] (negative → 0) unless bit 6 says ignore it, then ``ignored``; raises WireValueError."""
    if int(msg.type_mask) & _MSG.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
        return ignored
    thrust = float(msg.thrust)
    if not (math.isfinite(thrust) and -1.0 <= thrust <= 1.0):
        raise WireValueError(msg.get_type(), "thrust", thrust, "outside [-1, 1]")
    return max(0.0, thrust)


def arduplane_target_from_wire(msg: MAVLinkMessage) -> AngleTarget:
    """SET_ATTITUDE_TARGET as ArduPlane GUIDED reads it; raises WireValueError.

    GCS_MAVLINK_Plane::handle_set_attitude_target: with the attitude bit (7) clear, roll, pitch and yaw all
    come from q; with it set, each axis whose rate bit (0, 1, 2) is clear still comes from q. Rates are never
    used as rates. thrust if bit 6 is clear.
    """
    mask = int(msg.type_mask)
    ignore_att = bool(mask & _MSG.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
    use = (not ignore_att or not mask & 1, not ignore_att or not mask & 2, not ignore_att or not mask & 4)
    angles = _euler_from_q(msg, use)
    return AngleTarget(int(msg.time_boot_ms), angles[0], angles[1], angles[2], _thrust(msg, None))


def px4_target_from_wire(msg: MAVLinkMessage) -> AngleTarget:
    """SET_ATTITUDE_TARGET as PX4 OFFBOARD reads it; raises WireValueError.

    PX4 mavlink_receiver.cpp: the whole attitude from q and thrust, where bit 6 set means thrust 0 (all or
    nothing); a body-rate setpoint (bit 7 set) is not modelled and refused.
    """
    mask = int(msg.type_mask)
    if mask & _MSG.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
        raise WireValueError(msg.get_type(), "type_mask", mask, "body-rate setpoints are not modelled")
    angles = _euler_from_q(msg, (True, True, True))
    return AngleTarget(int(msg.time_boot_ms), angles[0], angles[1], angles[2], _thrust(msg, 0.0))


class AngleTargets:
    """Angle targets held per axis (roll, pitch, thrust, and the forced yaw), each with the vehicle time it arrived."""

    _AXES = ("roll", "pitch", "thrust")

    def __init__(self) -> None:
        self.clear()

    def clear(self) -> None:
        self._value: dict[str, float | None] = dict.fromkeys(self._AXES)
        self._since: dict[str, float] = dict.fromkeys(self._AXES, -math.inf)
        self._timed_out: dict[str, bool] = dict.fromkeys(self._AXES, False)
        self.last_s = -math.inf  # the latest accepted target
        # the forced yaw, kept apart from the flown axes: only ArduPlane's rudder reads it, and it never times out
        # with a count (calc_nav_yaw_coordinated just stops using it)
        self.yaw_rad: float | None = None
        self.yaw_since_s = -math.inf

    def accept(self, tgt: AngleTarget, boot_s: float) -> None:
        for axis, v in zip(self._AXES, (tgt.roll_rad, tgt.pitch_rad, tgt.thrust)):
            if v is not None:
                self._value[axis], self._since[axis], self._timed_out[axis] = v, boot_s, False
        if tgt.yaw_rad is not None:
            self.yaw_rad, self.yaw_since_s = tgt.yaw_rad, boot_s
        self.last_s = boot_s

    def current(self, axis: str, boot_s: float, timeout_s: float) -> float | None:
        """The axis's target if it arrived within timeout_s of boot_s, else None."""
        v = self._value[axis]
        return v if v is not None and boot_s - self._since[axis] <= timeout_s + 1e-9 else None

    def expire(self, boot_s: float, timeout_s: float) -> list[str]:
        """The axes whose target has newly gone stale."""
        out = []
        for axis in self._AXES:
            if (
                self._value[axis] is not None
                and not self._timed_out[axis]
                and boot_s - self._since[axis] > timeout_s + 1e-9
            ):
                self._timed_out[axis] = True
                out.append(axis)
        return out


_AXIS_TEXT = {"roll": "Roll target timeout: wings level", "nz": "Nz target timeout: holding path"}


@dataclass(frozen=True, slots=True)
class GuidedLimits:
    """The clip applied to accepted targets (params ROLL_LIMIT_DEG, NZ_LIM_MIN, NZ_LIM_MAX)."""

    roll_limit_rad: float
    load_factor_min: float
    load_factor_max: float


class GuidedTargets:
    """The targets held per axis, each with the vehicle time it arrived.

    An axis holds its target for ``timeout_s`` (param GUID_TIMEOUT) of vehicle time after it arrived, then
    falls back: roll to wings level (φ = 0), load factor to the level-path value n_z = cos γ.
    """

    def __init__(self) -> None:
        self.angles = AngleTargets()
        self.clear()
        self._nz_named: tuple[int, float] | None = None

    def clear(self) -> None:
        """Forget every target (mode change, arming, lockstep timeout)."""
        self.angles.clear()
        self._roll: float | None = None
        self._roll_s = -math.inf
        self._nz: float | None = None
        self._nz_s = -math.inf
        self.time_boot_ms: int | None = None  # of the last accepted target
        self.pitch_rad = 0.0
        self.yaw_rad = 0.0
        self._timed_out = {"roll": False, "nz": False}

    def note_named_value(self, nv: NamedValueFloat) -> None:
        """NAMED_VALUE_FLOAT NZ_TGT: the exact n_z for the target stamped with the same time."""
        if nv.name == NZ_TARGET_NAME:
            self._nz_named = (nv.time_boot_ms, nv.value)

    def accept(self, tgt: RollLoadTarget, limits: GuidedLimits, boot_s: float) -> bool:
        """Hold tgt from boot_s, clipped to limits; returns whether it was clipped.

        The load factor is the NZ_TGT value of the same time_boot_ms when one arrived (the exact n_z the
        daemon meant, not the float32 pitch-rate round trip), else the one inverted from the pitch rate.
        """
        nz = tgt.load_factor
        if nz is not None and self._nz_named is not None and self._nz_named[0] == tgt.time_boot_ms:
            nz = self._nz_named[1]
        limit = limits.roll_limit_rad
        roll = min(limit, max(-limit, tgt.roll_rad))
        clipped = roll != tgt.roll_rad
        if nz is not None:
            nz_c = min(limits.load_factor_max, max(limits.load_factor_min, nz))
            clipped = clipped or nz_c != nz
            nz = nz_c
        self._roll, self._roll_s = roll, boot_s
        self._timed_out["roll"] = False
        if nz is not None:
            self._nz, self._nz_s = nz, boot_s
            self._timed_out["nz"] = False
        self.pitch_rad, self.yaw_rad = tgt.pitch_rad, tgt.yaw_rad
        self.time_boot_ms = tgt.time_boot_ms
        return clipped

    def command(
        self, boot_s: float, *, engaged: bool, timeout_s: float, level_load_factor: float, airspeed_m_s: float
    ) -> AttitudeCommand:
        """What the inner loops hold at boot_s: each live target, else that axis's fallback."""
        roll, nz = 0.0, level_load_factor
        if engaged:
            if self._roll is not None and boot_s - self._roll_s <= timeout_s + 1e-9:
                roll = self._roll
            if self._nz is not None and boot_s - self._nz_s <= timeout_s + 1e-9:
                nz = self._nz
        return AttitudeCommand(roll_rad=roll, load_factor=nz, airspeed_m_s=airspeed_m_s)

    def expire(self, boot_s: float, timeout_s: float) -> list[str]:
        """Mark axes whose target is older than timeout_s; the STATUSTEXT for each newly expired axis."""
        texts = []
        for axis, value, since in (("roll", self._roll, self._roll_s), ("nz", self._nz, self._nz_s)):
            if value is None or self._timed_out[axis]:
                continue
            if boot_s - since > timeout_s + 1e-9:
                self._timed_out[axis] = True
                texts.append(_AXIS_TEXT[axis])
        return texts
