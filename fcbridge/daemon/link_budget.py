"""The link's byte budget: its capacity, the bytes measured both ways, and the target and telemetry rates that fit.

Capacity C (bytes/s): a serial link's baud / 10 (8N1: ten bits a byte); UDP/TCP: ``autopilot.link_capacity_bytes_s``
(a radio behind a network bridge; 0 = unlimited: no budget). C is taken as shared by both directions, as a
half-duplex telemetry radio shares it, and only ``USABLE`` of it is planned for:

    telemetry rate  f_t = clip(0.5·U / b_t, f_t,min, f_t,cfg)        at link-up, U = USABLE·C
    target rate     f_c = clip((U − D − H) / b_c, f_floor, f_ctrl)    every second

b_t the bytes one telemetry set takes (ATTITUDE + GLOBAL_POSITION_INT + the IMU message, MAVLink 2 framing),
b_c one SET_ATTITUDE_TARGET frame, D the measured downlink and H the uplink other than targets (heartbeats,
commands) over the last second, f_ctrl the control rate. The floor keeps the autopilot's own setpoint timeout
far away: f_floor = max(5 Hz, 3 / T) with T its timeout (GUID_TIMEOUT on ArduPlane, COM_OF_LOSS_T on PX4).
The targets are thinned evenly (a credit of f_c / f_ctrl per tick; a target goes out when it reaches 1).
"""

from __future__ import annotations

import logging
import math
from typing import Any

from fcbridge.link.transports.serial import parse_serial_url

__all__ = [
    "MIN_TARGET_RATE_HZ",
    "link_budget_for",
    "TARGET_FRAME_BYTES",
    "TELEMETRY_SET_BYTES",
    "USABLE",
    "LinkBudget",
    "link_capacity_bytes_s",
]

_log = logging.getLogger(__name__)

USABLE = 0.8
MIN_TARGET_RATE_HZ = 5.0
TARGET_FRAME_BYTES = 51  # SET_ATTITUDE_TARGET: 39 payload + 12 framing (MAVLink 2, unsigned)
# ATTITUDE 40 + GLOBAL_POSITION_INT 40 + the IMU message (HIGHRES_IMU 74; RAW_IMU 41): the larger, to be safe
TELEMETRY_SET_BYTES = 154


def link_capacity_bytes_s(url: str, configured_bytes_s: float) -> float | None:
    """The link's capacity: a serial URL's baud / 10, else the configured value (0: unlimited → None)."""
    if url.startswith("serial:"):
        return parse_serial_url(url).baud / 10.0
    return float(configured_bytes_s) if configured_bytes_s > 0 else None


class LinkBudget:
    """Bytes counted both ways (``up``, ``down``), the telemetry rate to ask for, the targets to thin out."""

    def __init__(self, capacity_bytes_s: float, control_rate_hz: float) -> None:
        if not (math.isfinite(capacity_bytes_s) and capacity_bytes_s > 0):
            raise ValueError(f"link capacity must be a positive number of bytes/s, got {capacity_bytes_s!r}")
        self.capacity_bytes_s = float(capacity_bytes_s)
        self.control_rate_hz = float(control_rate_hz)
        self.target_rate_hz = float(control_rate_hz)
        self.up_bytes_s = self.down_bytes_s = 0.0  # the last full second
        self._window_start: float | None = None
        self._up = self._down = self._target_up = 0
        self._other_up_bytes_s = 0.0
        self._credit = 1.0
        self.timeout_s: float | None = None  # the autopilot's setpoint timeout, once known
        self.announced_hz = float(control_rate_hz)

    @property
    def usable_bytes_s(self) -> float:
        return USABLE * self.capacity_bytes_s

    @property
    def floor_hz(self) -> float:
        t = self.timeout_s
        return min(self.control_rate_hz, max(MIN_TARGET_RATE_HZ, 3.0 / t if t and t > 0 else 0.0))

    def telemetry_rate(self, configured_hz: float, min_hz: float) -> float:
        """The telemetry rate to request: half the usable budget, not above configured_hz nor below min_hz."""
        fits = 0.5 * self.usable_bytes_s / TELEMETRY_SET_BYTES
        return max(min_hz, min(configured_hz, fits))

    def up(self, n_bytes: int, now: float, target: bool = False) -> None:
        self._roll(now)
        self._up += n_bytes
        if target:
            self._target_up += n_bytes

    def down(self, n_bytes: int, now: float) -> None:
        self._roll(now)
        self._down += n_bytes

    def _roll(self, now: float) -> str | None:
        if self._window_start is None:
            self._window_start = now
        span = now - self._window_start
        if span < 1.0:
            return None
        self.up_bytes_s, self.down_bytes_s = self._up / span, self._down / span
        self._other_up_bytes_s = (self._up - self._target_up) / span
        self._window_start, self._up, self._down, self._target_up = now, 0, 0, 0
        room = self.usable_bytes_s - self.down_bytes_s - self._other_up_bytes_s
        self.target_rate_hz = min(self.control_rate_hz, max(self.floor_hz, room / TARGET_FRAME_BYTES))
        return None

    def target_due(self) -> bool:
        """Whether this control tick's target goes out (evenly thinned to target_rate_hz)."""
        self._credit += self.target_rate_hz / self.control_rate_hz
        if self._credit < 1.0:
            return False
        self._credit = min(self._credit - 1.0, 1.0)
        return True

    def due(self, timeout_s: float | None, outbox: Any) -> bool:
        """``target_due`` with the autopilot's setpoint timeout as it now knows it; a rate changed by more than
        10 % since it was last said is said (STATUSTEXT through ``outbox.status``, and the log)."""
        self.timeout_s = timeout_s
        if abs(self.target_rate_hz - self.announced_hz) > 0.1 * self.announced_hz:
            self.announced_hz = self.target_rate_hz
            _log.warning(
                "link %.0f B/s: down %.0f B/s, up %.0f B/s: targets at %.1f Hz (floor %.1f Hz)",
                self.capacity_bytes_s,
                self.down_bytes_s,
                self.up_bytes_s,
                self.target_rate_hz,
                self.floor_hz,
            )
            outbox.status(5, self.describe())
        return self.target_due()

    def describe(self) -> str:
        """The STATUSTEXT (≤ 50 characters) saying what the link allows."""
        return f"FCB: link {self.capacity_bytes_s:.0f}B/s: targets {self.target_rate_hz:.0f}Hz"


def link_budget_for(url: str, config: Any) -> LinkBudget | None:
    """The budget of the daemon's link (``--connect`` URL, [autopilot] link_capacity_bytes_s), None: unlimited."""
    capacity = link_capacity_bytes_s(url, config.autopilot.link_capacity_bytes_s)
    return None if capacity is None else LinkBudget(capacity, 1.0 / config.scenario.dt_s)
