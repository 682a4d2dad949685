"""Routing: the outbox of frames per link (STATUSTEXT, acks, forwarding) and the autopilot-style router between links."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from fcbridge.link.addressing import message_target
from fcbridge.link.framing import MavCodec, MAVLinkMessage
from fcbridge.link.messages.housekeeping import command_ack_to_wire, statustext_to_wire
from sim.vehicle.config import VehicleConfig
from sim.vehicle.counters import VehicleCounters
from sim.vehicle.links import Link

__all__ = ["FORWARD_TO_GCS", "Outbox", "Outgoing", "Router"]

_log = logging.getLogger(__name__)

# messages the daemon may push to the ground station through the vehicle (docs/design.md §6)
FORWARD_TO_GCS = frozenset(
    {"HEARTBEAT", "PARAM_VALUE", "STATUSTEXT", "NAMED_VALUE_FLOAT", "COMMAND_ACK", "FILE_TRANSFER_PROTOCOL"}
)


@dataclass(frozen=True, slots=True)
class Outgoing:
    """One frame the core wants sent on one link."""

    link: Link
    frame: bytes


class Outbox:
    """Encodes the vehicle's own messages per link and collects every frame to send until taken.

    Links not open (no GCS link configured) swallow what is sent to them. ``wall_s`` is the wall time
    of the current input, which spaces repeated STATUSTEXT warnings.

    The frames for ``frame_sink`` (the tlog: every frame sent and every valid frame received) are queued in
    order and written by ``flush_log``, which the core calls once the frames are out: in lockstep the daemon
    waits for the telemetry set, not for the tlog.
    """

    def __init__(
        self,
        config: VehicleConfig,
        codecs: Mapping[Link, MavCodec],
        *,
        frame_sink: Callable[[bytes], None] | None = None,
    ) -> None:
        self._cfg = config
        self._codecs = codecs
        self.frame_sink = frame_sink
        self.links = tuple(Link) if config.gcs_url is not None else (Link.COMPANION,)
        self._out: list[Outgoing] = []
        self._log: list[bytes] = []  # frames for frame_sink, in order, until flush_log
        self._last_text: dict[str, float] = {}
        self.wall_s = -math.inf

    def take(self) -> list[Outgoing]:
        out, self._out = self._out, []
        return out

    def send(self, link: Link, msg: MAVLinkMessage) -> None:
        if link not in self.links:
            return
        frame = self._codecs[link].encode(msg)
        if self.frame_sink is not None:
            self._log.append(frame)
        self._out.append(Outgoing(link, frame))

    def log(self, frame: bytes) -> None:
        """A frame received: queued for frame_sink behind the frames sent so far."""
        if self.frame_sink is not None:
            self._log.append(frame)

    def flush_log(self) -> None:
        """Write the queued frames to frame_sink, in the order they were sent or received."""
        if self._log:
            log, self._log = self._log, []
            sink = self.frame_sink
            if sink is not None:
                for frame in log:
                    sink(frame)

    def send_both(self, msg_factory: Callable[[], MAVLinkMessage]) -> None:
        for link in Link:
            self.send(link, msg_factory())

    def forward(self, link: Link, msg: MAVLinkMessage) -> bool:
        """Pass another system's frame on unchanged (its own sequence and signature); False if link is not open."""
        if link not in self.links:
            return False
        self._out.append(Outgoing(link, bytes(msg.get_msgbuf())))
        return True

    def statustext(self, severity: int, text: str, key: str | None = None) -> None:
        """STATUSTEXT on both links; with a key, at most one per statustext_interval_s."""
        if key is not None:
            last = self._last_text.get(key)
            if last is not None and self.wall_s - last < self._cfg.statustext_interval_s:
                return
            self._last_text[key] = self.wall_s
        _log.info("STATUSTEXT %s", text)
        self.send_both(lambda: statustext_to_wire(severity, text))

    def ack(self, link: Link, msg: MAVLinkMessage, command: int, result: int) -> None:
        """COMMAND_ACK to the sender of msg."""
        self.send(
            link,
            command_ack_to_wire(
                command, result, target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent()
            ),
        )


class Router:
    """Routes as an autopilot does: GCS frames for the companion reach it, the companion's public frames reach the GCS.

    ``route`` forwards what should cross and says whether the vehicle itself should handle the frame.
    """

    def __init__(self, config: VehicleConfig, outbox: Outbox, counts: VehicleCounters) -> None:
        self._cfg = config
        self._outbox = outbox
        self._n = counts
        self._nvf_forwarded: dict[tuple[int, str], float] = {}

    def _forward(self, link: Link, msg: MAVLinkMessage) -> None:
        if self._outbox.forward(link, msg):
            if link is Link.COMPANION:
                self._n.forwarded_to_companion += 1
            else:
                self._n.forwarded_to_gcs += 1

    def _forward_allowed(self, msg: MAVLinkMessage) -> bool:
        """NAMED_VALUE_FLOAT reaches the GCS at most gcs_named_value_max_hz per (component, name).

        The daemon may publish values at the control rate (NZ_TGT with every target); a ground
        station link should not carry the control stream.
        """
        max_hz = self._cfg.gcs_named_value_max_hz
        if msg.get_type() != "NAMED_VALUE_FLOAT" or max_hz <= 0.0:
            return True
        key = (msg.get_srcComponent(), str(msg.name))
        last = self._nvf_forwarded.get(key)
        wall = self._outbox.wall_s
        if last is not None and wall - last < 1.0 / max_hz - 1e-9:
            self._n.forward_rate_limited += 1
            return False
        self._nvf_forwarded[key] = wall
        return True

    def route(self, link: Link, msg: MAVLinkMessage) -> bool:
        """Forward msg where it belongs; True if it is addressed to this vehicle (or broadcast)."""
        cfg = self._cfg
        target = message_target(msg)
        forwarded = False
        if link is Link.GCS:
            if (
                target is None
                or target.system_id == 0
                or (target.system_id == cfg.system_id and target.component_id in (0, cfg.companion_component_id))
            ):
                self._forward(Link.COMPANION, msg)
                forwarded = True
        elif msg.get_type() in FORWARD_TO_GCS:
            forwarded = True
            if self._forward_allowed(msg):
                self._forward(Link.GCS, msg)
        for_me = target is None or (
            target.system_id in (0, cfg.system_id) and target.component_id in (0, cfg.component_id)
        )
        if not for_me and not forwarded:
            self._n.wrong_target += 1
        return for_me
