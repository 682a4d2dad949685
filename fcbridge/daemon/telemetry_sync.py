"""Telemetry synchronisation: lockstep triplets with one stamp, or the latest sample of each message on the daemon's clock.

Two rules, one per kind of peer:

- ``TripletSync`` (lockstep with fcbridge's own simulator): a tick happens when ATTITUDE,
  GLOBAL_POSITION_INT and the IMU message have all arrived with the same ``time_boot_ms``; a set
  already acted on (a duplicate or a late copy) is never acted on twice. This makes runs
  reproducible from their seed.
- ``LatestSamples`` (a real autopilot stamps each message when it sends it): every message is kept
  with its own time, mapped from ``time_boot_ms`` onto the daemon's clock by ``BootClock``
  (32-bit wrap-around, transport jitter, autopilot reboots).

The IMU arrives as SCALED_IMU (milli-g), RAW_IMU (ArduPilot SITL: milli-g) or HIGHRES_IMU (PX4: m/s²);
`imu_load_factor_from_wire` turns each into n_z = −a_z / g.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from fcbridge.link.drops import WireValueError
from fcbridge.link.messages.telemetry import (
    AttitudeTelemetry,
    PositionTelemetry,
    attitude_from_wire,
    global_position_from_wire,
)
from fcbridge.units import STANDARD_GRAVITY_M_S2

__all__ = [
    "IMU_MESSAGES",
    "TELEMETRY_MESSAGES",
    "BootClock",
    "ClockSample",
    "ImuSample",
    "LatestSamples",
    "TripletSet",
    "TripletSync",
    "decode_telemetry",
    "imu_load_factor_from_wire",
]

IMU_MESSAGES = ("SCALED_IMU", "RAW_IMU", "HIGHRES_IMU")
TELEMETRY_MESSAGES = ("ATTITUDE", "GLOBAL_POSITION_INT", *IMU_MESSAGES)
_WRAP = 1 << 32  # time_boot_ms is a uint32: it wraps after 49.7 days


@dataclass(frozen=True, slots=True)
class ImuSample:
    """The measured load factor n_z (g, 1 in level flight) at the IMU message's time_boot_ms."""

    time_boot_ms: int
    load_factor: float


def imu_load_factor_from_wire(msg: Any) -> ImuSample:
    """n_z = −a_z / g from SCALED_IMU or RAW_IMU (zacc in milli-g) or HIGHRES_IMU (zacc in m/s², g = 9.80665).

    HIGHRES_IMU carries time_usec (µs since boot): time_boot_ms = time_usec // 1000. Raises
    WireValueError on a non-finite acceleration.
    """
    name = msg.get_type()
    if name == "HIGHRES_IMU":
        az = float(msg.zacc)
        if not math.isfinite(az):
            raise WireValueError(name, "zacc", az, "not finite")
        return ImuSample(int(msg.time_usec) // 1000, -az / STANDARD_GRAVITY_M_S2)
    if name == "RAW_IMU":
        # RAW_IMU has time_usec too; ArduPilot fills it with its boot time in µs
        return ImuSample(int(msg.time_usec) // 1000, -(msg.zacc * 1e-3))
    return ImuSample(int(msg.time_boot_ms), -(msg.zacc * 1e-3))


def decode_telemetry(msg: Any) -> AttitudeTelemetry | PositionTelemetry | ImuSample:
    """The SI translation of one telemetry message (a name in TELEMETRY_MESSAGES)."""
    name = msg.get_type()
    if name == "ATTITUDE":
        return attitude_from_wire(msg)
    if name == "GLOBAL_POSITION_INT":
        return global_position_from_wire(msg)
    return imu_load_factor_from_wire(msg)


@dataclass(frozen=True, slots=True)
class TripletSet:
    """ATTITUDE, GLOBAL_POSITION_INT and the IMU sample sharing one time_boot_ms."""

    time_boot_ms: int
    attitude: AttitudeTelemetry
    position: PositionTelemetry
    imu: ImuSample
    restarted: bool = False  # the first set of a vehicle whose clock started again


class TripletSync:
    """Lockstep's rule: act on a complete set for one ``time_boot_ms``, once.

    ``offer`` returns the completed set or None. A stamp at or before the last set acted on, by at most
    ``reboot_jump_s``, is a duplicate or a reordered late copy: counted in ``stale_sets`` and ignored. A
    jump back further is a vehicle restart, and so is any step back after a link loss (`forget`: no late
    copy outlives the silence): the set starts afresh and says ``restarted``.
    """

    _KIND: ClassVar[dict[str, str]] = {"ATTITUDE": "attitude", "GLOBAL_POSITION_INT": "position"}

    def __init__(self, reboot_jump_s: float = 1.0) -> None:
        if not (math.isfinite(reboot_jump_s) and reboot_jump_s > 0):
            raise ValueError(f"reboot_jump_s must be > 0, got {reboot_jump_s}")
        self._reboot_ms = reboot_jump_s * 1000.0
        self._pending: dict[int, dict[str, object]] = {}
        self.last_set_ms: int | None = None
        self.stale_sets = self.restarts = 0
        self._after_silence = self._restarting = False

    def forget(self) -> None:
        """A link loss: the next stamp at or before the last set is a restarted vehicle, not a late copy."""
        self._pending = {}
        self._after_silence = True

    def offer(self, name: str, decoded: Any) -> TripletSet | None:
        t_ms = int(decoded.time_boot_ms)
        last = self.last_set_ms
        if last is not None and t_ms <= last:
            if not self._after_silence and last - t_ms <= self._reboot_ms:
                self.stale_sets += 1
                return None
            self._pending, self.last_set_ms, self._restarting = {}, None, True
            self.restarts += 1
        slot = self._pending.setdefault(t_ms, {})
        slot[self._KIND.get(name, "imu")] = decoded
        if len(slot) == 3:
            self._pending = {k: s for k, s in self._pending.items() if k > t_ms}
            self.last_set_ms = t_ms
            restarted, self._restarting, self._after_silence = self._restarting, False, False
            att, pos, imu = slot["attitude"], slot["position"], slot["imu"]
            return TripletSet(t_ms, att, pos, imu, restarted)  # type: ignore[arg-type]
        if len(self._pending) > 16:
            self._pending = dict(sorted(self._pending.items())[-8:])
        return None


@dataclass(frozen=True, slots=True)
class ClockSample:
    """One stamp mapped onto the daemon's clock: time_s = boot_s + offset; rebooted on a jump back."""

    time_s: float
    boot_s: float
    rebooted: bool


class BootClock:
    """Maps an autopilot's ``time_boot_ms`` onto the daemon's clock.

    Unwrapping: a stamp more than 2³¹ ms below the last one is the 32-bit counter wrapping, and
    2³² ms is added from then on. Offset: each message gives o = t_rx − t_boot ≥ o_true (it
    arrives after it was stamped); the estimate keeps the least latency seen,
    ô ← min(o, ô + ε Δt_boot), where ε (``drift``, s/s) lets it follow the two clocks' drift, so
    the jitter of the transport does not move the mapped times. Reboot: a stamp more than
    ``reboot_jump_s`` below the last one (and not a wrap) means the autopilot restarted; the
    mapping starts afresh from that stamp and the sample says ``rebooted``. Smaller steps back
    are reordered messages and are mapped as they are (the consumer sees an older time).
    """

    def __init__(self, *, reboot_jump_s: float = 1.0, drift: float = 1e-4) -> None:
        if not (math.isfinite(reboot_jump_s) and reboot_jump_s > 0):
            raise ValueError(f"reboot_jump_s must be > 0, got {reboot_jump_s}")
        if not (math.isfinite(drift) and drift >= 0):
            raise ValueError(f"drift must be ≥ 0, got {drift}")
        self._reboot_ms = reboot_jump_s * 1000.0
        self._drift = drift
        self._epoch = 0
        self._last_raw: int | None = None
        self._last_boot_s = 0.0
        self._offset: float | None = None
        self.reboots = 0
        self.wraps = 0

    @property
    def offset_s(self) -> float | None:
        """t_daemon − t_boot (s), None before the first stamp."""
        return self._offset

    def to_boot_ms(self, time_s: float) -> int:
        """The autopilot's time_boot_ms (uint32) for a daemon-clock time (0 before the first stamp)."""
        if self._offset is None:
            return 0
        return round((time_s - self._offset) * 1000.0) % _WRAP

    def map(self, time_boot_ms: int, received_s: float) -> ClockSample:
        raw = int(time_boot_ms) % _WRAP
        rebooted, epoch, last = False, self._epoch, self._last_raw
        if last is None or raw >= last:
            if last is not None and raw - last > _WRAP // 2:
                epoch -= _WRAP  # a late copy from before the wrap
            else:
                self._last_raw = raw
        elif last - raw > _WRAP // 2:
            self._epoch = epoch = epoch + _WRAP
            self.wraps += 1
            self._last_raw = raw
        elif last - raw > self._reboot_ms:
            rebooted = True
            self.reboots += 1
            self._epoch = epoch = 0
            self._offset = None
            self._last_raw = raw
            self._last_boot_s = 0.0
        # else: a reordered message, mapped as it is (older than the last)
        boot_s = (epoch + raw) / 1000.0
        o = received_s - boot_s
        if self._offset is None:
            self._offset = o
        else:
            allowed = self._offset + self._drift * max(0.0, boot_s - self._last_boot_s)
            self._offset = min(o, allowed)
        self._last_boot_s = max(self._last_boot_s, boot_s)
        return ClockSample(boot_s + self._offset, boot_s, rebooted)


class LatestSamples:
    """The latest ATTITUDE, GLOBAL_POSITION_INT and IMU sample, each with its time on the daemon's clock."""

    def __init__(self) -> None:
        self.attitude: AttitudeTelemetry | None = None
        self.position: PositionTelemetry | None = None
        self.imu: ImuSample | None = None
        self.attitude_s = -math.inf
        self.position_s = -math.inf
        self.imu_s = -math.inf

    def clear(self) -> None:
        self.__init__()  # type: ignore[misc]

    def offer(self, decoded: Any, time_s: float) -> bool:
        """Keep ``decoded`` if it is newer than the kept one of its kind; False for an older one."""
        if isinstance(decoded, AttitudeTelemetry):
            if time_s <= self.attitude_s:
                return False
            self.attitude, self.attitude_s = decoded, time_s
        elif isinstance(decoded, PositionTelemetry):
            if time_s <= self.position_s:
                return False
            self.position, self.position_s = decoded, time_s
        else:
            if time_s <= self.imu_s:
                return False
            self.imu, self.imu_s = decoded, time_s
        return True

    def stale(self, now_s: float, max_age_s: float) -> str | None:
        """Which of attitude and velocity (position) is older than max_age_s, or None when both are fresh."""
        old = [n for n, t in (("attitude", self.attitude_s), ("velocity", self.position_s)) if now_s - t > max_age_s]
        return " and ".join(old) if old else None

    @property
    def load_factor(self) -> float:
        """The latest measured n_z; 1 g until an IMU message has arrived (level flight)."""
        return self.imu.load_factor if self.imu is not None else 1.0
