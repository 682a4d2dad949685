"""Targets in, command out: SET_ATTITUDE_TARGET as the personality reads it, its timeouts, and what the aircraft flies."""

from __future__ import annotations

import collections
import enum
import math
from collections.abc import Mapping

from fcbridge.link.constants import mavlink
from fcbridge.link.drops import DropReason, WireValueError
from fcbridge.link.framing import MavCodec, MAVLinkMessage
from fcbridge.link.messages.targets import attitude_target_from_wire
from fcbridge.link.params import ParamTable
from sim.plants.aircraft import AttitudeCommand, SimAircraft
from sim.vehicle.commands import CommandHandler
from sim.vehicle.config import Link
from sim.vehicle.counters import VehicleCounters
from sim.vehicle.guided import GuidedLimits, GuidedTargets, angle_target_from_wire
from sim.vehicle.lockstep import LockstepState
from sim.vehicle.personalities.base import Personality, TargetHandling
from sim.vehicle.pitch_loop import load_factor_for_pitch, loiter_bank_rad
from sim.vehicle.routing import Outbox
from sim.vehicle.telemetry import Telemetry

__all__ = ["TargetHandler"]

_MSG = mavlink


class TargetHandler:
    """Takes SET_ATTITUDE_TARGET, times the held targets out and gives the AttitudeCommand the aircraft flies.

    The fcbridge personality takes roll and load-factor targets only when engaged (and, in lockstep, only for
    the awaited time), holds them per axis for GUID_TIMEOUT and falls back to wings level. The angle
    personalities (ArduPlane, PX4) take angles from q in their guided mode and fly them through the pitch
    loop, else navigate by themselves; PX4's setpoints also make its offboard signal (COM_OF_LOSS_T).
    Every time is the vehicle time ``boot_s`` of the current input.
    """

    def __init__(
        self,
        personality: Personality,
        *,
        aircraft: SimAircraft,
        params: ParamTable,
        guided: GuidedTargets,
        commands: CommandHandler,
        telemetry: Telemetry,
        outbox: Outbox,
        codecs: Mapping[Link, MavCodec],
        counts: VehicleCounters,
        lockstep: LockstepState,
        cruise_m_s: float,
    ) -> None:
        self._p = personality
        self._aircraft = aircraft
        self._params = params
        self._guided = guided
        self._commands = commands
        self._telemetry = telemetry
        self._outbox = outbox
        self._codecs = codecs
        self._n = counts
        self._lockstep = lockstep
        self._cruise_m_s = cruise_m_s
        self._setpoints_s: collections.deque[float] = collections.deque(maxlen=3)  # PX4's offboard signal

    # ---------------------------------------------------------------- the command flown

    def command(self, boot_s: float) -> AttitudeCommand:
        """The command the inner loops hold at boot_s (targets, or the personality's fallback)."""
        if self._p.targets is not TargetHandling.ROLL_LOAD:
            return self._angle_command(boot_s)
        level_nz = math.cos(self._aircraft.state().flight_path_rad)
        return self._guided.command(
            boot_s,
            engaged=self._commands.engaged,
            timeout_s=self._params.value("GUID_TIMEOUT"),
            level_load_factor=level_nz,
            airspeed_m_s=self._cruise_m_s,
        )

    def _angle_command(self, boot_s: float) -> AttitudeCommand:
        """An angle personality's command: the fresh targets in guided mode, else its own navigation.

        Navigation is simplified to two behaviours: circling at the loiter bank (loiter modes, and ArduPlane
        GUIDED once its targets are older than 3 s) or wings level at pitch 0. The pitch becomes n_z through
        the pitch loop, clipped to NZ_LIM_MIN / NZ_LIM_MAX; roll is the plant's to follow.
        """
        p, pers, s = self._params, self._p, self._aircraft.state()
        armed, mode = self._commands.armed, self._commands.mode
        roll_limit = math.radians(p.value("ROLL_LIMIT_DEG"))
        loiter = loiter_bank_rad(self._cruise_m_s, p.value(pers.loiter_radius_param))  # type: ignore[arg-type]
        roll_t, pitch_t = 0.0, 0.0
        if armed and mode is pers.guided_mode:
            angles, timeout = self._guided.angles, self._forced_timeout()
            roll = angles.current("roll", boot_s, timeout)
            pitch = angles.current("pitch", boot_s, timeout)
            roll_t = loiter if roll is None else roll
            pitch_t = 0.0 if pitch is None else pitch
        elif armed and mode in pers.loiter_modes:
            roll_t = loiter
        pmax, pmin = pers.pitch_limit_params  # type: ignore[misc]
        roll_c = min(roll_limit, max(-roll_limit, roll_t))
        pitch_c = min(math.radians(p.value(pmax)), max(math.radians(p.value(pmin)), pitch_t))
        nz = load_factor_for_pitch(
            pitch_c, s.pitch_rad, s.flight_path_rad, roll_c, s.airspeed_m_s, p.value(pers.pitch_tc_param)
        )  # type: ignore[arg-type]
        nz = min(p.value("NZ_LIM_MAX"), max(p.value("NZ_LIM_MIN"), nz))
        return AttitudeCommand(roll_rad=roll_c, load_factor=nz, airspeed_m_s=self._cruise_m_s)

    def _forced_timeout(self) -> float:
        """How long an angle target is flown: the personality's own hold (ArduPlane's 3 s), else GUID_TIMEOUT."""
        t = self._p.forced_timeout_s
        return self._params.value("GUID_TIMEOUT") if t is None else t

    # ---------------------------------------------------------------- timeouts

    def expire(self, boot_s: float) -> None:
        """Time out the held targets older than their timeout (counted; STATUSTEXT per axis for fcbridge)."""
        if not self._commands.engaged:
            return
        if self._p.targets is not TargetHandling.ROLL_LOAD:
            # ArduPlane drops stale forced angles silently and navigates again; counted only
            self._n.target_timeouts += len(self._guided.angles.expire(boot_s, self._forced_timeout()))
            return
        for text in self._guided.expire(boot_s, self._params.value("GUID_TIMEOUT")):
            self._n.target_timeouts += 1
            self._outbox.statustext(_MSG.MAV_SEVERITY_WARNING, text)

    # ---------------------------------------------------------------- PX4 offboard signal

    def _offboard_signal(self, boot_s: float) -> bool:
        """PX4's offboard signal: a setpoint within COM_OF_LOSS_T, and the last three faster than 2 Hz."""
        t = self._setpoints_s
        return (
            len(t) == t.maxlen
            and boot_s - t[-1] <= self._params.value(self._p.offboard_loss_param)  # type: ignore[arg-type]
            and t[-1] - t[0] < 1.0
        )

    def mode_refusal(self, mode: enum.IntEnum, boot_s: float) -> str | None:
        """PX4 refuses OFFBOARD without an offboard signal (modeCheck.cpp: "No offboard signal")."""
        if (
            self._p.offboard_loss_param is not None
            and mode is self._p.guided_mode
            and not self._offboard_signal(boot_s)
        ):
            return "Offboard not available: No offboard signal"
        return None

    def offboard_failsafe(self, boot_s: float) -> enum.IntEnum | None:
        """In OFFBOARD, COM_OF_LOSS_T without a setpoint: the COM_OBL_RC_ACT failsafe mode to enter (else None)."""
        if self._commands.mode is not self._p.guided_mode:
            return None
        last = self._setpoints_s[-1] if self._setpoints_s else -math.inf
        if boot_s - last <= self._params.value(self._p.offboard_loss_param):  # type: ignore[arg-type]
            return None
        action = int(self._params.value("COM_OBL_RC_ACT"))
        return self._p.failsafe_mode(action)  # type: ignore[misc]

    # ---------------------------------------------------------------- SET_ATTITUDE_TARGET

    def on_target(self, link: Link, msg: MAVLinkMessage, boot_s: float) -> None:
        """SET_ATTITUDE_TARGET: refused unless engaged, valid and (in lockstep) for the awaited time; else held."""
        self._n.targets_received += 1
        if self._p.targets is not TargetHandling.ROLL_LOAD:
            self._on_angle_target(link, msg, boot_s)
            return
        cmds = self._commands
        if not cmds.engaged:
            self._n.targets_ignored += 1
            why = "not armed" if not cmds.armed else f"mode {cmds.mode.name}, not GUIDED"
            self._outbox.statustext(_MSG.MAV_SEVERITY_WARNING, f"Target ignored: {why}", key="target_ignored")
            return
        try:
            tgt = attitude_target_from_wire(
                msg, flight_path_rad=self._telemetry.reported_gamma, airspeed_m_s=self._cruise_m_s
            )
        except WireValueError as exc:
            self._codecs[link].count_drop(DropReason.INVALID_VALUE)
            self._n.targets_invalid += 1
            self._outbox.statustext(
                _MSG.MAV_SEVERITY_WARNING, f"Target rejected: {exc.field} {exc.why}"[:50], key="target_invalid"
            )
            return
        lockstep = self._lockstep
        if lockstep.active and (lockstep.awaiting_ms is None or tgt.time_boot_ms != lockstep.awaiting_ms):
            self._n.targets_stale += 1
            return
        p = self._params
        limits = GuidedLimits(math.radians(p.value("ROLL_LIMIT_DEG")), p.value("NZ_LIM_MIN"), p.value("NZ_LIM_MAX"))
        if self._guided.accept(tgt, limits, boot_s):
            self._n.targets_clipped += 1
        self._n.targets_accepted += 1
        if lockstep.active:
            lockstep.ready = True

    def _on_angle_target(self, link: Link, msg: MAVLinkMessage, boot_s: float) -> None:
        """SET_ATTITUDE_TARGET as ArduPlane / PX4 take it: stored only in the guided mode, dropped silently otherwise.

        ArduPlane stores it armed or not (a disarmed plane does not fly it); every valid PX4 setpoint counts
        as the offboard signal, in any mode.
        """
        try:
            tgt = angle_target_from_wire(msg, self._p.targets)
        except WireValueError:
            self._codecs[link].count_drop(DropReason.INVALID_VALUE)
            self._n.targets_invalid += 1
            return
        if self._p.offboard_loss_param is not None:
            self._setpoints_s.append(boot_s)
        if self._commands.mode is not self._p.guided_mode:
            self._n.targets_ignored += 1
            return
        self._guided.angles.accept(tgt, boot_s)
        if tgt.thrust is not None:
            self._telemetry.throttle = tgt.thrust
        self._n.targets_accepted += 1
