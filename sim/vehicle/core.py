"""The vehicle core: sans-IO state and driver API of the simulated autopilot, delegating to its collaborators."""

from __future__ import annotations

import enum
import logging
import time
from collections.abc import Callable

from fcbridge.link.constants import mavlink
from fcbridge.link.drops import CodecCounters, DropReason, WireValueError
from fcbridge.link.framing import MavCodec, MAVLinkMessage
from fcbridge.link.messages.housekeeping import named_value_float_from_wire
from fcbridge.link.params import ParamTable
from sim.plants.aircraft import AircraftState, AttitudeCommand, SimAircraft
from sim.vehicle.commands import CommandHandler
from sim.vehicle.companion_link import CompanionLinkWatch
from sim.vehicle.config import VehicleConfig
from sim.vehicle.counters import VehicleCounters
from sim.vehicle.guided import GuidedTargets
from sim.vehicle.links import Link
from sim.vehicle.lockstep import LockstepState
from sim.vehicle.messages import VehicleMessages, boot_ms
from sim.vehicle.param_table import vehicle_params
from sim.vehicle.personalities import personality_for
from sim.vehicle.personalities.base import Personality
from sim.vehicle.routing import Outbox, Outgoing, Router
from sim.vehicle.streams import LockstepPhase, StreamScheduler
from sim.vehicle.targeting import TargetContext
from sim.vehicle.telemetry import Telemetry

__all__ = ["VehicleCore"]

_log = logging.getLogger(__name__)
_MSG = mavlink


def _link_codecs(config: VehicleConfig, wall_clock_unix: Callable[[], float]) -> dict[Link, MavCodec]:
    """One MAVLink codec per link, all with the vehicle's ids and signing."""
    return {
        link: MavCodec(config.system_id, config.component_id, signing=config.signing, wall_clock=wall_clock_unix)
        for link in Link
    }


class VehicleCore:
    """The vehicle's logic, synchronous and socket-free; every input carries its own times.

    The vehicle has two links, as a flight controller with a companion computer does: the companion
    link (``udpin``, default 127.0.0.1:14560) where the fcbridge daemon connects, and the ground-station
    link (``udpout``, default 127.0.0.1:14550) where MAVProxy / QGroundControl listen. It streams
    telemetry at per-link rates (REQUEST_DATA_STREAM, SET_MESSAGE_INTERVAL), answers commands,
    missions and parameters, accepts SET_ATTITUDE_TARGET only when armed in GUIDED, falls back per axis
    to wings level when targets stop, and routes between its links like an autopilot.

    ``VehicleCore`` is synchronous: every method takes the vehicle time ``boot_s`` (what
    ``time_boot_ms`` reports, which lockstep advances by exact control periods) and the wall time
    ``wall_s`` (stream rates, link-loss and lockstep timeouts) explicitly, and returns the frames to
    send; it never touches a socket. ``run_vehicle`` drives it in real time or in lockstep.

    Lockstep protocol (``lockstep=True``), once armed in GUIDED:

    1. the vehicle sends ATTITUDE, GLOBAL_POSITION_INT and SCALED_IMU, all with ``time_boot_ms = T``,
       on the companion link (and nothing else of those three to the companion while stepping);
    2. the daemon sends NAMED_VALUE_FLOAT ``NZ_TGT`` (optional, exact n_z) and then
       SET_ATTITUDE_TARGET, both with ``time_boot_ms = T`` copied from the telemetry;
    3. on that SET_ATTITUDE_TARGET the vehicle steps the aircraft by exactly one control period and
       repeats with ``T + period_ms``. Targets with any other time are ignored (counted as stale).

    If no matching target arrives within ``lockstep_timeout_s`` of wall time, the vehicle treats it as
    link loss: wings level, STATUSTEXT, and it carries on in real time until GUIDED is re-engaged.
    Before arming (and while not GUIDED) the aircraft holds its initial state and the vehicle runs on
    the wall clock so a GCS and the daemon can connect.

    ``receive`` handles one datagram from a link, ``service`` runs the periodic work (streams,
    timeouts, link loss), ``step_physics`` advances the aircraft, and the lockstep methods run the
    exchange described above. Each returns the frames to send.

    SYS_STATUS error fields: errors_comm = every dropped input (bad frames on both links, wrong
    target ids, refused targets); errors_count1 / errors_count2 = bad frames on the companion / GCS
    link; errors_count3 = wrong target ids; errors_count4 = targets ignored, invalid or stale.

    Personalities (``config.autopilot``, sim/vehicle/personalities/): everything above is the fcbridge
    personality. ``ardupilot`` and ``px4`` fly in real time only and read SET_ATTITUDE_TARGET as those
    autopilots do: angles from q (ArduPlane GUIDED, held 3 s, then it circles at the WP_LOITER_RAD bank;
    PX4 OFFBOARD, held until COM_OF_LOSS_T without setpoints switches to the COM_OBL_RC_ACT failsafe mode).
    Their pitch target goes through a first-order pitch attitude loop (pitch_loop) that gives the plants
    their load factor. Before arming, every personality reports the aircraft parked (Telemetry.parked).
    """

    def __init__(
        self,
        config: VehicleConfig,
        aircraft: SimAircraft,
        *,
        wall_clock_unix: Callable[[], float] = time.time,
        frame_sink: Callable[[bytes], None] | None = None,
    ) -> None:
        self._cfg = config
        self._p: Personality = personality_for(config)
        self._aircraft = aircraft
        self._codecs = _link_codecs(config, wall_clock_unix)
        self._params = vehicle_params(config, self._p)
        self._n = VehicleCounters()
        self._boot_s = 0.0
        state = aircraft.state()
        self._cruise_m_s = config.cruise_airspeed_m_s if config.cruise_airspeed_m_s is not None else state.airspeed_m_s
        self._outbox = Outbox(config, self._codecs, frame_sink=frame_sink)
        self._router = Router(config, self._outbox, self._n)
        self._telemetry = Telemetry(config, state, self._p, wall_clock_unix=wall_clock_unix)
        self._streams = StreamScheduler(config, self._params, self._p)
        self._guided = GuidedTargets()
        self._commands = CommandHandler(
            config,
            self._p,
            outbox=self._outbox,
            codecs=self._codecs,
            counts=self._n,
            params=self._params,
            streams=self._streams,
            guided=self._guided,
            telemetry=self._telemetry,
            message_for=self._message,
            mode_gate=self._mode_gate,
            own_command=lambda msg: self._targets.on_command(msg),
        )
        self._lockstep = LockstepState()
        self._targets = self._p.target_behaviour(self._target_context(aircraft))
        self._messages = VehicleMessages(
            echo_attitude_target=self._p.echo_attitude_target,
            telemetry=self._telemetry,
            commands=self._commands,
            targets=self._targets,
            guided=self._guided,
            codecs=self._codecs,
            counts=self._n,
        )
        self._companion = CompanionLinkWatch(outbox=self._outbox, params=self._params, counts=self._n, log=_log)

    def _target_context(self, aircraft: SimAircraft) -> TargetContext:
        """What the personality's target behaviour reads and writes."""
        return TargetContext(
            aircraft=aircraft,
            params=self._params,
            guided=self._guided,
            commands=self._commands,
            telemetry=self._telemetry,
            outbox=self._outbox,
            codecs=self._codecs,
            counts=self._n,
            lockstep=self._lockstep,
            cruise_m_s=self._cruise_m_s,
            home_altitude_m=self._cfg.home_altitude_m,
        )

    # ---------------------------------------------------------------- state

    @property
    def config(self) -> VehicleConfig:
        return self._cfg

    @property
    def params(self) -> ParamTable:
        return self._params

    @property
    def armed(self) -> bool:
        return self._commands.armed

    @property
    def mode(self) -> enum.IntEnum:
        """The personality's mode (PlaneMode / ArduPlaneMode / Px4Mode; the value is HEARTBEAT.custom_mode)."""
        return self._commands.mode

    @property
    def personality(self) -> Personality:
        return self._p

    @property
    def engaged(self) -> bool:
        """Armed in GUIDED: targets are accepted (and lockstep steps)."""
        return self._commands.engaged

    @property
    def aircraft_state(self) -> AircraftState:
        return self._aircraft.state()

    @property
    def reported_flight_path_rad(self) -> float:
        """γ as last reported to the companion (decoded from the wire): targets are inverted with it."""
        return self._telemetry.reported_gamma

    @property
    def companion_lost(self) -> bool:
        return self._companion.lost

    @property
    def awaiting_time_boot_ms(self) -> int | None:
        return self._lockstep.awaiting_ms

    @property
    def lockstep_ready(self) -> bool:
        """The awaited lockstep target has arrived: step now."""
        return self._lockstep.ready

    @property
    def time_boot_ms(self) -> int:
        """The vehicle time of the latest input, as time_boot_ms reports it."""
        return boot_ms(self._boot_s)

    def counters(self) -> VehicleCounters:
        return self._n.snapshot()

    def note_realtime_overrun(self) -> None:
        """The real-time driver fell too far behind the wall clock and resynchronised."""
        self._n.realtime_overruns += 1

    def codec_counters(self) -> dict[str, CodecCounters]:
        return {link.value: c.counters() for link, c in self._codecs.items()}

    def current_command(self) -> AttitudeCommand:
        """The command the inner loops would hold now (targets, or the wings-level fallback)."""
        return self._targets.command(self._boot_s)

    def _set_clock(self, boot_s: float, wall_s: float) -> None:
        self._boot_s = boot_s
        self._outbox.wall_s = wall_s
        self._streams.set_wall(wall_s)
        self._telemetry.parked = not self.armed

    def _phase(self) -> LockstepPhase:
        lockstep = self._lockstep
        if lockstep.active:
            return LockstepPhase.STEPPING
        if lockstep.suspended and self.engaged:
            return LockstepPhase.FALLBACK
        return LockstepPhase.IDLE

    # ---------------------------------------------------------------- telemetry

    def _message(self, link: Link, msg_id: int) -> MAVLinkMessage | None:
        """The telemetry message msg_id as it goes out on link now (None if there is none to send)."""
        return self._messages.message(link, msg_id, self._boot_s)

    def _run_streams(self) -> None:
        message, boot_s = self._messages.message, self._boot_s
        for link, mid in self._streams.take_due(self._phase()):
            msg = message(link, mid, boot_s)
            if msg is not None:
                self._outbox.send(link, msg)

    def next_service_wall(self) -> float:
        """The earliest wall time at which ``service`` has a stream message due."""
        return self._streams.next_due(self._phase())

    # ---------------------------------------------------------------- target timeouts

    def _check_target_timeouts(self) -> None:
        self._check_failsafe()
        self._targets.expire(self._boot_s)

    def _mode_gate(self, mode: enum.IntEnum) -> str | None:
        """The target handler's refusal of a mode (PX4's OFFBOARD without an offboard signal), or None."""
        return self._targets.mode_refusal(mode, self._boot_s)

    def _check_failsafe(self) -> None:
        """The autopilot's own mode change (PX4: offboard lost → the COM_OBL_RC_ACT mode; RC loss), told."""
        fs = self._targets.failsafe(self._boot_s)
        if fs is None:
            return
        _log.info("%s: failsafe %s", fs.reason, fs.mode.name)
        self._outbox.statustext(_MSG.MAV_SEVERITY_CRITICAL, f"Failsafe: {fs.reason}, {fs.mode.name}"[:50])
        self._commands.change_mode(fs.mode)

    # ---------------------------------------------------------------- public driver interface

    def service(self, *, boot_s: float, wall_s: float) -> list[Outgoing]:
        """Periodic work: target timeouts, companion link loss, due stream messages; then the bookkeeping
        the frames already sent left for later (the tlog writes, the reported γ): see ``flush_log``."""
        self._set_clock(boot_s, wall_s)
        self._check_target_timeouts()
        self._companion.check()
        self._run_streams()
        self.flush_log()
        return self._outbox.take()

    def flush_log(self) -> None:
        """Write every frame sent and received so far to the frame sink (the tlog), in order.

        The other methods leave that to this one (``service`` and ``shutdown`` call it) so that a driver
        sends first: in lockstep the daemon waits for the telemetry set. It also decodes the γ last reported
        to the companion, which the next target needs.
        """
        self._telemetry.settle_reported()
        self._outbox.flush_log()

    def step_physics(self, dt_s: float, *, boot_s: float, wall_s: float) -> list[Outgoing]:
        """Advance the aircraft by dt_s holding the command valid at boot_s (the step's start)."""
        self._set_clock(boot_s, wall_s)
        self._check_target_timeouts()
        state = self._aircraft.step(self._targets.command(boot_s), dt_s)
        self._targets.advance(dt_s, boot_s)
        self._telemetry.update(state)
        self._n.physics_steps += 1
        return self._outbox.take()

    def set_lockstep_active(self, active: bool) -> None:
        """Lockstep stepping on or off (the driver decides; the core adapts streams and targets)."""
        self._lockstep.set_active(active)

    def begin_lockstep_step(self, time_boot_ms: int, *, wall_s: float) -> list[Outgoing]:
        """Send the telemetry set for time_boot_ms on the companion link and await its target."""
        self._set_clock(time_boot_ms / 1000.0, wall_s)
        self._lockstep.await_target(time_boot_ms)
        tm = self._telemetry
        self._outbox.send(Link.COMPANION, tm.attitude(time_boot_ms))
        gpi = tm.position(time_boot_ms)
        tm.note_reported_position(gpi)
        self._outbox.send(Link.COMPANION, gpi)
        self._outbox.send(Link.COMPANION, tm.imu(time_boot_ms))
        return self._outbox.take()

    def finish_lockstep_step(self, next_time_boot_ms: int) -> None:
        """The step for the awaited time is done; vehicle time is now next_time_boot_ms."""
        self._boot_s = next_time_boot_ms / 1000.0
        self._lockstep.step_done()
        self._n.lockstep_steps += 1

    def shutdown(self, reason: str) -> list[Outgoing]:
        """Last words on both links: the ground station and the daemon learn the vehicle is going away."""
        self._outbox.statustext(_MSG.MAV_SEVERITY_WARNING, f"Vehicle stopping: {reason}"[:50])
        self.flush_log()
        return self._outbox.take()

    def lockstep_timeout(self, *, boot_s: float, wall_s: float) -> list[Outgoing]:
        """The awaited target never came: wings level, say so, and leave lockstep."""
        self._set_clock(boot_s, wall_s)
        waited = self._lockstep.suspend()
        self._guided.clear()
        self._n.lockstep_timeouts += 1
        _log.info("lockstep: no target for t=%s ms, falling back to wings level in real time", waited)
        self._outbox.statustext(_MSG.MAV_SEVERITY_WARNING, "Lockstep target timeout: wings level, real time")
        return self._outbox.take()

    def receive(
        self,
        link: Link,
        datagram: bytes,
        *,
        boot_s: float,
        wall_s: float,
        stream: bool = False,
        connection: int | None = None,
    ) -> list[Outgoing]:
        """Decode one datagram (or, with ``stream``, the next chunk of a byte stream) from ``link``, route and
        handle its messages; ``connection`` numbers the stream's connection so a reconnect drops a partial frame."""
        self._set_clock(boot_s, wall_s)
        outbox = self._outbox
        to_sink = outbox.frame_sink is not None
        codec = self._codecs[link]
        for msg in codec.decode_stream(datagram, connection=connection) if stream else codec.decode(datagram):
            if to_sink:
                outbox.log(bytes(msg.get_msgbuf()))
            if link is Link.COMPANION:
                self._companion.heard(heartbeat=msg.get_msgId() == _MSG.MAVLINK_MSG_ID_HEARTBEAT)
            if self._router.route(link, msg):
                self._handle(link, msg)
        return self._outbox.take()

    # ---------------------------------------------------------------- handlers

    def _handle(self, link: Link, msg: MAVLinkMessage) -> None:
        kind, cmds = msg.get_type(), self._commands
        if kind == "SET_ATTITUDE_TARGET":
            self._targets.on_target(link, msg, self._boot_s)
        elif kind == "NAMED_VALUE_FLOAT":
            try:
                self._guided.note_named_value(named_value_float_from_wire(msg))
            except WireValueError:
                self._codecs[link].count_drop(DropReason.INVALID_VALUE)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            cmds.on_command(link, msg, boot_s=self._boot_s)
        elif kind == "SET_MODE":
            cmds.on_set_mode(link, msg)
        elif kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            cmds.on_param(link, msg)
        elif kind in ("MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_CLEAR_ALL"):
            cmds.on_mission_upload(link, msg)
        elif kind == "REQUEST_DATA_STREAM":
            self._streams.request_data_stream(
                link, int(msg.req_stream_id), int(msg.req_message_rate), bool(int(msg.start_stop))
            )
        elif kind == "MISSION_REQUEST_LIST":
            cmds.on_mission_request_list(link, msg)
        elif kind == "FILE_TRANSFER_PROTOCOL":
            cmds.on_ftp(link, msg)
