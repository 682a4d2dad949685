"""Targets in, command out: the protocol of a personality's target behaviour, and fcbridge's roll + n_z targets."""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

from fcbridge.link.constants import mavlink
from fcbridge.link.drops import DropReason, WireValueError
from fcbridge.link.framing import MavCodec, MAVLinkMessage
from fcbridge.link.messages.targets import attitude_target_from_wire
from fcbridge.link.params import ParamTable
from sim.plants.aircraft import AttitudeCommand, SimAircraft
from sim.vehicle.commands import CommandHandler
from sim.vehicle.counters import VehicleCounters
from sim.vehicle.guided import GuidedLimits, GuidedTargets
from sim.vehicle.links import Link
from sim.vehicle.lockstep import LockstepState
from sim.vehicle.routing import Outbox
from sim.vehicle.telemetry import Telemetry

__all__ = ["Failsafe", "RollLoadTargets", "TargetBehaviour", "TargetContext"]

_MSG = mavlink


@dataclass(frozen=True, slots=True)
class TargetContext:
    """The vehicle's collaborators a target behaviour reads and writes (one per vehicle, built by the core)."""

    aircraft: SimAircraft
    params: ParamTable
    guided: GuidedTargets
    commands: CommandHandler
    telemetry: Telemetry
    outbox: Outbox
    codecs: Mapping[Link, MavCodec]
    counts: VehicleCounters
    lockstep: LockstepState
    cruise_m_s: float
    home_altitude_m: float  # AMSL, where NED down is 0


@dataclass(frozen=True, slots=True)
class Failsafe:
    """The autopilot's own mode change: the mode it enters and why (for the STATUSTEXT and the log)."""

    mode: enum.IntEnum
    reason: str


class TargetBehaviour(Protocol):
    """How one autopilot takes SET_ATTITUDE_TARGET, times its targets out and flies; every time is ``boot_s``."""

    def on_target(self, link: Link, msg: MAVLinkMessage, boot_s: float) -> None:
        """One SET_ATTITUDE_TARGET: validated, then held or refused (counted)."""
        ...

    def command(self, boot_s: float) -> AttitudeCommand:
        """The command the inner loops hold at boot_s (targets, or the autopilot's own fallback)."""
        ...

    def expire(self, boot_s: float) -> None:
        """Time out the held targets (counted)."""
        ...

    def mode_refusal(self, mode: enum.IntEnum, boot_s: float) -> str | None:
        """Why the autopilot refuses to enter mode now (None: it may)."""
        ...

    def failsafe(self, boot_s: float) -> Failsafe | None:
        """The mode the autopilot switches to on its own now (None: none)."""
        ...

    def rudder(self, boot_s: float) -> float:
        """The rudder deflection at boot_s as a fraction of full (−1..1, positive right; 0 = coordinated)."""
        ...

    def in_air(self, armed: bool) -> bool:
        """Reported in the air (EXTENDED_SYS_STATE.landed_state IN_AIR), else on the ground."""
        ...

    def flying(self, armed: bool) -> bool:
        """Reported flying (HEARTBEAT system_status MAV_STATE_ACTIVE), else MAV_STATE_STANDBY."""
        ...

    def advance(self, dt_s: float, boot_s: float) -> None:
        """One physics step done: the autopilot's own state (the energy model) moves on."""
        ...

    def on_command(self, msg: MAVLinkMessage) -> int | None:
        """A COMMAND_LONG / COMMAND_INT only this autopilot knows: its MAV_RESULT (None: not one of them)."""
        ...


class RollLoadTargets:
    """fcbridge's targets: roll from q and n_z from the body pitch rate (or NZ_TGT), only when engaged.

    In lockstep only the target for the awaited time is taken. Each axis is held for GUID_TIMEOUT and falls
    back (roll to wings level, n_z to the level path) with a STATUSTEXT; a refused target is told once a second.
    """

    def __init__(self, ctx: TargetContext) -> None:
        self._c = ctx

    def command(self, boot_s: float) -> AttitudeCommand:
        c = self._c
        level_nz = math.cos(c.aircraft.state().flight_path_rad)
        return c.guided.command(
            boot_s,
            engaged=c.commands.engaged,
            timeout_s=c.params.value("GUID_TIMEOUT"),
            level_load_factor=level_nz,
            airspeed_m_s=c.cruise_m_s,
        )

    def expire(self, boot_s: float) -> None:
        c = self._c
        if not c.commands.engaged:
            return
        for text in c.guided.expire(boot_s, c.params.value("GUID_TIMEOUT")):
            c.counts.target_timeouts += 1
            c.outbox.statustext(_MSG.MAV_SEVERITY_WARNING, text)

    def mode_refusal(self, mode: enum.IntEnum, boot_s: float) -> str | None:
        return None

    def failsafe(self, boot_s: float) -> Failsafe | None:
        return None

    def rudder(self, boot_s: float) -> float:
        return 0.0

    def in_air(self, armed: bool) -> bool:
        return armed

    def flying(self, armed: bool) -> bool:
        return armed

    def advance(self, dt_s: float, boot_s: float) -> None:
        return None

    def on_command(self, msg: MAVLinkMessage) -> int | None:
        return None

    def on_target(self, link: Link, msg: MAVLinkMessage, boot_s: float) -> None:
        """Refused unless engaged, valid and (in lockstep) for the awaited time; else held."""
        c = self._c
        n, cmds = c.counts, c.commands
        n.targets_received += 1
        if not cmds.engaged:
            n.targets_ignored += 1
            why = "not armed" if not cmds.armed else f"mode {cmds.mode.name}, not GUIDED"
            c.outbox.statustext(_MSG.MAV_SEVERITY_WARNING, f"Target ignored: {why}", key="target_ignored")
            return
        try:
            tgt = attitude_target_from_wire(msg, flight_path_rad=c.telemetry.reported_gamma, airspeed_m_s=c.cruise_m_s)
        except WireValueError as exc:
            c.codecs[link].count_drop(DropReason.INVALID_VALUE)
            n.targets_invalid += 1
            c.outbox.statustext(
                _MSG.MAV_SEVERITY_WARNING, f"Target rejected: {exc.field} {exc.why}"[:50], key="target_invalid"
            )
            return
        lockstep = c.lockstep
        if lockstep.active and (lockstep.awaiting_ms is None or tgt.time_boot_ms != lockstep.awaiting_ms):
            n.targets_stale += 1
            return
        p = c.params
        limits = GuidedLimits(math.radians(p.value("ROLL_LIMIT_DEG")), p.value("NZ_LIM_MIN"), p.value("NZ_LIM_MAX"))
        if c.guided.accept(tgt, limits, boot_s):
            n.targets_clipped += 1
        n.targets_accepted += 1
        if lockstep.active:
            lockstep.ready = True
