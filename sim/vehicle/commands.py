"""Commands: arming, modes, COMMAND_LONG / COMMAND_INT, SET_MODE, the parameter protocol and MISSION_REQUEST_LIST."""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable, Mapping
from typing import Protocol

from fcbridge.link.constants import PlaneMode, mavlink
from fcbridge.link.framing import MavCodec, MAVLinkMessage
from fcbridge.link.messages.ftp import ftp_reply_to_wire
from fcbridge.link.params import ParamResult, ParamTable
from sim.vehicle.config import VehicleConfig
from sim.vehicle.counters import VehicleCounters
from sim.vehicle.guided import GuidedTargets
from sim.vehicle.links import Link
from sim.vehicle.routing import Outbox
from sim.vehicle.streams import StreamScheduler
from sim.vehicle.telemetry import Telemetry

__all__ = ["CommandHandler", "ModeRules"]

_log = logging.getLogger(__name__)
_MSG = mavlink
_OK, _DENIED, _UNSUPPORTED = _MSG.MAV_RESULT_ACCEPTED, _MSG.MAV_RESULT_DENIED, _MSG.MAV_RESULT_UNSUPPORTED


def _command_params(msg: MAVLinkMessage) -> list[float]:
    """param1..7 of COMMAND_LONG, or param1..4 and x, y, z of COMMAND_INT."""
    p = [float(getattr(msg, f"param{i}")) for i in range(1, 5)]
    if msg.get_type() == "COMMAND_LONG":
        return p + [float(msg.param5), float(msg.param6), float(msg.param7)]
    return p + [float(msg.x), float(msg.y), float(msg.z)]


class ModeRules(Protocol):
    """What the command handler asks of the personality: its modes, how a request names one, and the answers.

    guided_mode: targets are flown when armed in it. manual_mode: the pilot's. unknown_mode_result: MAV_RESULT
    for a mode it does not know. boot_mode(configured): the mode at boot (fcbridge: the configured one).
    mode_from_command: (param1, param2, param3) of MAV_CMD_DO_SET_MODE → mode, None if unknown.
    mode_from_set_mode: (base_mode, custom_mode) of SET_MODE → mode, None if unknown.
    """

    guided_mode: enum.IntEnum
    manual_mode: enum.IntEnum
    unknown_mode_result: int

    def boot_mode(self, configured: PlaneMode) -> enum.IntEnum: ...

    def mode_from_command(self, p1: float, p2: float, p3: float) -> enum.IntEnum | None: ...

    def mode_from_set_mode(self, base: int, custom: int) -> enum.IntEnum | None: ...


class CommandHandler:
    """Holds armed / mode and answers commands, SET_MODE, parameters and missions on the link they came from.

    Every COMMAND_LONG / COMMAND_INT gets a COMMAND_ACK (ARM_DISARM, DO_SET_MODE, REQUEST_MESSAGE,
    GET_HOME_POSITION, REQUEST_AUTOPILOT_CAPABILITIES, SET/GET_MESSAGE_INTERVAL; else UNSUPPORTED),
    followed by the requested message, if any. Arming, disarming and a mode change drop the targets.
    Mode numbers, their decoding and results are the personality's (``own_command`` answers the commands only
    one autopilot knows, None for the rest); ``mode_gate`` may refuse a mode
    (PX4's OFFBOARD without a setpoint stream) with a reason, answered TEMPORARILY_REJECTED.
    """

    def __init__(
        self,
        config: VehicleConfig,
        rules: ModeRules,
        *,
        outbox: Outbox,
        codecs: Mapping[Link, MavCodec],
        counts: VehicleCounters,
        params: ParamTable,
        streams: StreamScheduler,
        guided: GuidedTargets,
        telemetry: Telemetry,
        message_for: Callable[[Link, int], MAVLinkMessage | None],
        mode_gate: Callable[[enum.IntEnum], str | None] = lambda _mode: None,
        own_command: Callable[[MAVLinkMessage], int | None] = lambda _msg: None,
    ) -> None:
        self._outbox = outbox
        self._codecs = codecs
        self._n = counts
        self._params = params
        self._streams = streams
        self._guided = guided
        self._telemetry = telemetry
        self._message_for = message_for
        self._personality = rules
        self._mode_gate = mode_gate
        self._own_command = own_command
        self.armed = False
        self.mode: enum.IntEnum = rules.boot_mode(config.initial_mode)

    @property
    def engaged(self) -> bool:
        """Armed in the personality's guided mode (GUIDED, OFFBOARD): targets are flown (and lockstep steps)."""
        return self.armed and self.mode is self._personality.guided_mode

    def set_mode(self, base_mode: int, custom_mode: int) -> int:
        """SET_MODE (custom mode as in HEARTBEAT); returns MAV_RESULT."""
        return self._request_mode(self._personality.mode_from_set_mode(base_mode, custom_mode))

    def _request_mode(self, mode: enum.IntEnum | None) -> int:
        if mode is None:
            return self._personality.unknown_mode_result
        refused = self._mode_gate(mode) if mode is not self.mode else None
        if refused is not None:
            self._outbox.statustext(_MSG.MAV_SEVERITY_WARNING, refused, key="mode_refused")
            return _MSG.MAV_RESULT_TEMPORARILY_REJECTED
        self.change_mode(mode)
        return _OK

    def change_mode(self, mode: enum.IntEnum) -> None:
        """Enter mode (a request or the vehicle's own failsafe): the targets are dropped, STATUSTEXT says so."""
        if mode is not self.mode:
            _log.info("mode %s -> %s", self.mode.name, mode.name)
            self.mode = mode
            self._guided.clear()
            self._outbox.statustext(_MSG.MAV_SEVERITY_INFO, f"Mode {mode.name}")

    def on_set_mode(self, link: Link, msg: MAVLinkMessage) -> None:
        result = self.set_mode(int(msg.base_mode), int(msg.custom_mode))
        self._outbox.ack(link, msg, _MSG.MAVLINK_MSG_ID_SET_MODE, result)

    def _arm(self, p1: float) -> int:
        if p1 not in (0.0, 1.0):
            return _DENIED
        arm = p1 == 1.0
        if arm != self.armed:
            self.armed = arm
            self._guided.clear()
            _log.info("armed" if arm else "disarmed")
            self._outbox.statustext(_MSG.MAV_SEVERITY_INFO, "Armed" if arm else "Disarmed")
        return _OK

    def on_command(self, link: Link, msg: MAVLinkMessage, *, boot_s: float) -> None:
        """COMMAND_LONG or COMMAND_INT: act, acknowledge, then send the requested message."""
        self._n.commands += 1
        cmd = int(msg.command)
        p = _command_params(msg)
        followup: MAVLinkMessage | None = None
        if cmd == _MSG.MAV_CMD_COMPONENT_ARM_DISARM:
            result = self._arm(p[0])
        elif cmd == _MSG.MAV_CMD_DO_SET_MODE:
            result = (
                self._request_mode(self._personality.mode_from_command(p[0], p[1], p[2]))
                if math.isfinite(p[0]) and math.isfinite(p[1])
                else _DENIED
            )
        elif cmd == _MSG.MAV_CMD_REQUEST_MESSAGE:
            followup = self._message_for(link, int(p[0])) if math.isfinite(p[0]) and p[0] >= 0 else None
            result = _OK if followup is not None else _DENIED
        elif cmd == _MSG.MAV_CMD_GET_HOME_POSITION:
            followup, result = self._telemetry.home(boot_s), _OK
        elif cmd == _MSG.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            followup, result = self._telemetry.autopilot_version(), _OK
        elif cmd == _MSG.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._streams.set_message_interval(link, p[0], p[1])
        elif cmd == _MSG.MAV_CMD_GET_MESSAGE_INTERVAL:
            followup, result = self._streams.message_interval(link, p[0]), _OK
        elif (own := self._own_command(msg)) is not None:
            result = own
        else:
            result = _UNSUPPORTED
            self._n.commands_unsupported += 1
        self._outbox.ack(link, msg, cmd, result)
        if followup is not None:
            self._outbox.send(link, followup)

    def on_param(self, link: Link, msg: MAVLinkMessage) -> None:
        """PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET."""
        result = self._params.handle(msg)
        if result is not None:
            self._on_param_result(link, result)

    def _on_param_result(self, link: Link, result: ParamResult) -> None:
        for m in result.messages:
            self._outbox.send(link, m)
        for change in result.changed:
            # the other link learns of the change too
            other = Link.GCS if link is Link.COMPANION else Link.COMPANION
            self._outbox.send(other, self._params.param_value_message(change.name))
            # SRn_* apply at once; ROLL_LIMIT_DEG, NZ_LIM_*, GUID_TIMEOUT, CMP_TIMEOUT are read where used
            self._streams.apply_param(change.name)
            _log.info("param %s: %g -> %g", change.name, change.old_value, change.new_value)
        for rej in result.rejected:
            if rej.reason != "unknown parameter":
                self._outbox.statustext(
                    _MSG.MAV_SEVERITY_WARNING, f"{rej.name}: {rej.reason}"[:50], key=f"param:{rej.name}"
                )

    def on_ftp(self, link: Link, msg: MAVLinkMessage) -> None:
        """FILE_TRANSFER_PROTOCOL: the vehicle serves no files, so a request is refused (or ACKed) at once and a
        ground station falls back to the parameter protocol (fcbridge.link.messages.ftp)."""
        reply = ftp_reply_to_wire(msg)
        if reply is not None:
            self._outbox.send(link, reply)

    def on_mission_request_list(self, link: Link, msg: MAVLinkMessage) -> None:
        """No mission: MISSION_COUNT 0 (the client then sends MISSION_ACK, taken quietly)."""
        mav = self._codecs[link].mav
        self._outbox.send(
            link, mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0, int(msg.mission_type))
        )

    def on_mission_upload(self, link: Link, msg: MAVLinkMessage) -> None:
        """MISSION_COUNT (an upload) or MISSION_ITEM(_INT): refused at once with MISSION_ACK MAV_MISSION_UNSUPPORTED.

        The vehicle flies no missions; an explicit refusal lets a ground station fail fast instead of timing out.
        MISSION_CLEAR_ALL is accepted (there is nothing to clear).
        """
        kind = msg.get_type()
        result = _MSG.MAV_MISSION_ACCEPTED if kind == "MISSION_CLEAR_ALL" else _MSG.MAV_MISSION_UNSUPPORTED
        self._outbox.send(
            link,
            _MSG.MAVLink_mission_ack_message(
                msg.get_srcSystem(), msg.get_srcComponent(), result, int(getattr(msg, "mission_type", 0))
            ),
        )
