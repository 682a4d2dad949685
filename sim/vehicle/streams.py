"""Stream scheduling: per-link message intervals, REQUEST_DATA_STREAM, SET/GET_MESSAGE_INTERVAL and the SRn_* parameters."""

from __future__ import annotations

import enum
import math
from typing import Protocol

from fcbridge.link.constants import mavlink
from fcbridge.link.framing import MAVLinkMessage
from fcbridge.link.params import ParamTable
from sim.vehicle.config import VehicleConfig
from sim.vehicle.links import LINK_PARAM_PREFIX, LINK_RATE_MAX, MAX_STREAM_RATE_HZ, Link, StreamGroup

__all__ = ["LOCKSTEP_SET", "ON_REQUEST", "LockstepPhase", "StreamRules", "StreamScheduler"]

_MSG = mavlink
_ID_HEARTBEAT = _MSG.MAVLINK_MSG_ID_HEARTBEAT
# messages a ground station may switch on by SET_MESSAGE_INTERVAL although no stream group sends them by default
ON_REQUEST = (
    _MSG.MAVLINK_MSG_ID_HOME_POSITION,
    _MSG.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
    _MSG.MAVLINK_MSG_ID_SCALED_IMU,
    _MSG.MAVLINK_MSG_ID_RAW_IMU,
    _MSG.MAVLINK_MSG_ID_HIGHRES_IMU,
    _MSG.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
)
# the companion telemetry that lockstep sends itself, stamped with the awaited time
LOCKSTEP_SET = (_MSG.MAVLINK_MSG_ID_ATTITUDE, _MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, _MSG.MAVLINK_MSG_ID_SCALED_IMU)


class LockstepPhase(enum.Enum):
    """How lockstep bears on the companion's LOCKSTEP_SET streams (only when config.lockstep)."""

    IDLE = "idle"  # not stepping: the streams are capped at idle_telemetry_hz
    STEPPING = "stepping"  # the lockstep set replaces these streams
    FALLBACK = "fallback"  # engaged, flying in real time after a lockstep timeout: the streams as set


class StreamRules(Protocol):
    """What the scheduler asks of the personality.

    stream_groups(): the groups, with this autopilot's IMU message. stamp_stagger_s: each stream's schedule is
    offset by this much per message, so messages are sent (and stamped) at different times, as a real
    autopilot's scheduler does (0 = all in phase). companion_default_off: messages not streamed on the
    companion link until asked for. honours_request_data_stream: REQUEST_DATA_STREAM is honoured (PX4 ignores
    it). unknown_interval_result: MAV_RESULT of SET_MESSAGE_INTERVAL for a message it cannot send.
    """

    stamp_stagger_s: float
    companion_default_off: frozenset[int]
    honours_request_data_stream: bool
    unknown_interval_result: int

    def stream_groups(self) -> tuple[StreamGroup, ...]: ...


class StreamScheduler:
    """Per link, message id → interval (s, 0 = off) and next due wall time; says which messages are due.

    Intervals start from the SRn_* parameters (HEARTBEAT at 1 Hz) and change with REQUEST_DATA_STREAM,
    SET_MESSAGE_INTERVAL and PARAM_SET of an SRn_* parameter. A message falls due at its due time and is
    then due again one interval later (or one interval from now, if the schedule fell behind).

    The groups and what else may be asked for come from the personality. A personality with a stamp
    stagger offsets each message's schedule by its position in the list, so a real autopilot's habit of
    sending (and stamping) every message at its own moment is kept.
    """

    def __init__(self, config: VehicleConfig, params: ParamTable, rules: StreamRules) -> None:
        self._cfg = config
        self._params = params
        self._personality = rules
        self._groups = self._personality.stream_groups()
        self._wall_s = -math.inf  # streams fall due at the first run
        self._interval: dict[Link, dict[int, float]] = {link: {} for link in Link}
        self._due: dict[Link, dict[int, float]] = {link: {} for link in Link}
        # per phase, the earliest due time of an enabled stream (None: to be recomputed); the loop asks
        # every wake-up, and a lockstep step wakes it several times while nothing at all is due
        self._earliest: dict[LockstepPhase, float] = {}
        order = [_ID_HEARTBEAT] + [m for g in self._groups for m in g.message_ids] + list(ON_REQUEST)
        self._offset = {m: i * self._personality.stamp_stagger_s for i, m in enumerate(dict.fromkeys(order))}
        self._requestable = frozenset(order)
        for link in Link:
            self._interval[link][_ID_HEARTBEAT] = 1.0
            self.apply_group_rates(link, None)
            if link is Link.COMPANION:
                # not scheduled at all (rather than at interval 0): the lockstep loop stays as short as before
                for mid in self._personality.companion_default_off:
                    self._interval[link].pop(mid, None)
                    self._due[link].pop(mid, None)
        self._earliest.clear()

    def set_wall(self, wall_s: float) -> None:
        """The wall time of the current input: a changed interval falls due now."""
        self._wall_s = wall_s

    def interval(self, link: Link, msg_id: int) -> float | None:
        """The configured interval of msg_id on link in s (0 = off), None if it is not a stream."""
        return self._interval[link].get(msg_id)

    def apply_group_rates(self, link: Link, only_stream: int | None, rate_hz: float | None = None) -> None:
        """Set every group's messages (or only_stream's, MAV_DATA_STREAM_ALL = all) to rate_hz or its SRn_ value."""
        prefix = LINK_PARAM_PREFIX[link]
        for group in self._groups:
            if only_stream not in (None, _MSG.MAV_DATA_STREAM_ALL, group.stream_id):
                continue
            hz = self._params.value(prefix + group.suffix) if rate_hz is None else rate_hz
            for mid in group.message_ids:
                self._set_interval(link, mid, 1.0 / hz if hz > 0 else 0.0)

    def _set_interval(self, link: Link, msg_id: int, interval_s: float) -> None:
        self._interval[link][msg_id] = interval_s
        self._earliest.clear()
        # the stagger is below every interval in use (a few ms per message), so no message skips a period
        self._due[link][msg_id] = self._wall_s + min(self._offset.get(msg_id, 0.0), 0.5 * interval_s)

    def _effective(self, interval_s: float, phase: LockstepPhase) -> float:
        """The interval of a LOCKSTEP_SET message on the companion link of a lockstep vehicle."""
        if phase is LockstepPhase.STEPPING:
            return 0.0
        if phase is LockstepPhase.FALLBACK:
            return interval_s
        return max(interval_s, 1.0 / self._cfg.idle_telemetry_hz) if interval_s > 0 else 0.0

    def _lockstep_link(self, link: Link) -> bool:
        return self._cfg.lockstep and link is Link.COMPANION

    def next_due(self, phase: LockstepPhase) -> float:
        """The earliest wall time at which a stream message is due."""
        best = self._earliest.get(phase)
        if best is not None:
            return best
        best, unscheduled = math.inf, False
        for link in Link:
            special, due = self._lockstep_link(link), self._due[link]
            for mid, iv in self._interval[link].items():
                if (self._effective(iv, phase) if special and mid in LOCKSTEP_SET else iv) > 0.0:
                    unscheduled = unscheduled or mid not in due
                    best = min(best, due.get(mid, self._wall_s))
        if not unscheduled:  # a stream never scheduled is due at the current wall time: not cached
            self._earliest[phase] = best
        return best

    def take_due(self, phase: LockstepPhase) -> list[tuple[Link, int]]:
        """The (link, message id) pairs due now, in schedule order; each is rescheduled."""
        wall, out = self._wall_s, []
        if wall + 1e-9 < self.next_due(phase):
            return out  # nothing due: every due time is at or after the earliest
        for link in Link:
            due, special = self._due[link], self._lockstep_link(link)
            for mid, iv in self._interval[link].items():
                eff = self._effective(iv, phase) if special and mid in LOCKSTEP_SET else iv
                if eff <= 0.0:
                    continue
                t = due.get(mid, wall)
                if wall + 1e-9 < t:
                    continue
                out.append((link, mid))
                nxt = t + eff
                due[mid] = nxt if nxt > wall else wall + eff
        if out:
            self._earliest.clear()
        return out

    # ---------------------------------------------------------------- requests

    def request_data_stream(self, link: Link, stream_id: int, rate_hz: int, start: bool) -> None:
        """REQUEST_DATA_STREAM: one group (or all) at rate_hz, capped at the link's maximum; stop = 0 Hz.

        Ignored by a personality that does not honour it (PX4)."""
        if not self._personality.honours_request_data_stream:
            return
        rate = min(rate_hz if start else 0, LINK_RATE_MAX[link])
        self.apply_group_rates(link, stream_id, float(rate))

    def set_message_interval(self, link: Link, p1: float, p2: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL (p1 = message id, p2 = µs; −1 = off, 0 = default); returns MAV_RESULT."""
        if not (math.isfinite(p1) and math.isfinite(p2)):
            return _MSG.MAV_RESULT_DENIED
        mid = int(p1)
        if mid not in self._interval[link] and mid not in self._requestable:
            return self._personality.unknown_interval_result
        if p2 == -1.0:
            self._set_interval(link, mid, 0.0)
        elif p2 == 0.0:
            self._reset_interval(link, mid)
        elif p2 > 0.0:
            self._set_interval(link, mid, max(p2 * 1e-6, 1.0 / MAX_STREAM_RATE_HZ))
        else:
            return _MSG.MAV_RESULT_DENIED
        return _MSG.MAV_RESULT_ACCEPTED

    def _reset_interval(self, link: Link, mid: int) -> None:
        if mid == _ID_HEARTBEAT:
            self._set_interval(link, mid, 1.0)
            return
        prefix = LINK_PARAM_PREFIX[link]
        for group in self._groups:
            if mid in group.message_ids:
                hz = self._params.value(prefix + group.suffix)
                self._set_interval(link, mid, 1.0 / hz if hz > 0 else 0.0)
                return
        self._set_interval(link, mid, 0.0)  # sent only on request: its default is off

    def message_interval(self, link: Link, p1: float) -> MAVLinkMessage:
        """MAV_CMD_GET_MESSAGE_INTERVAL's MESSAGE_INTERVAL reply (−1 µs = off, 0 = not a stream here)."""
        mid = int(p1) if math.isfinite(p1) else -1
        iv = self._interval[link].get(mid)
        if iv is None:
            return _MSG.MAVLink_message_interval_message(max(0, min(65535, mid)), 0)
        return _MSG.MAVLink_message_interval_message(mid, int(round(iv * 1e6)) if iv > 0 else -1)

    def apply_param(self, name: str) -> None:
        """An SRn_* parameter changed: its group takes the new rate."""
        for link, prefix in LINK_PARAM_PREFIX.items():
            if name.startswith(prefix):
                suffix = name[len(prefix) :]
                for group in self._groups:
                    if group.suffix == suffix:
                        self.apply_group_rates(link, group.stream_id)
