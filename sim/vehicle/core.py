"""The vehicle core: sans-IO state and driver API of the simulated autopilot, delegating to its collaborators."""

# A little over 400 lines: VehicleCore's docstring is the one description of the lockstep protocol
# and of the SYS_STATUS error fields, which both ends of the link rely on.

from __future__ import annotations

import collections
import enum
import logging
import math
import time
from collections.abc import Callable
from dataclasses import fields

from fcbridge.link.constants import mavlink
from fcbridge.link.framing import CodecCounters, DropReason, MavCodec, MAVLinkMessage, WireValueError
from fcbridge.link.messages.housekeeping import named_value_float_from_wire
from fcbridge.link.messages.targets import attitude_target_from_wire
from fcbridge.link.params import ParamTable
from sim.plants.aircraft import AircraftState, AttitudeCommand, SimAircraft
from sim.vehicle.commands import CommandHandler
from sim.vehicle.config import Link, VehicleConfig, vehicle_param_definitions
from sim.vehicle.guided import GuidedLimits, GuidedTargets, angle_target_from_wire
from sim.vehicle.personalities import Personality, TargetHandling, get_personality
from sim.vehicle.pitch_loop import load_factor_for_pitch, loiter_bank_rad
from sim.vehicle.report import VehicleCounters
from sim.vehicle.routing import Outbox, Outgoing, Router
from sim.vehicle.streams import LockstepPhase, StreamScheduler
from sim.vehicle.telemetry import Telemetry

__all__ = ["VehicleCore"]

_log = logging.getLogger(__name__)
_MSG = mavlink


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
        self._p: Personality = get_personality(config.autopilot)
        self._aircraft = aircraft
        self._codecs = {
            link: MavCodec(config.system_id, config.component_id, signing=config.signing, wall_clock=wall_clock_unix)
            for link in Link
        }
        self._params = ParamTable(
            vehicle_param_definitions(config),
            validators={
                "NZ_LIM_MIN": lambda v, cur: None if v < cur["NZ_LIM_MAX"] else "must be < NZ_LIM_MAX",
                "NZ_LIM_MAX": lambda v, cur: None if v > cur["NZ_LIM_MIN"] else "must be > NZ_LIM_MIN",
            },
        )
        self._n: dict[str, int] = {f.name: 0 for f in fields(VehicleCounters)}
        self._boot_s = 0.0
        state = aircraft.state()
        self._cruise_m_s = config.cruise_airspeed_m_s if config.cruise_airspeed_m_s is not None else state.airspeed_m_s
        # the collaborators: a personality would swap telemetry, streams, targets or commands
        self._outbox = Outbox(config, self._codecs, frame_sink=frame_sink)
        self._router = Router(config, self._outbox, self._n)
        self._telemetry = Telemetry(config, state, wall_clock_unix=wall_clock_unix)
        self._streams = StreamScheduler(config, self._params)
        self._guided = GuidedTargets()
        self._commands = CommandHandler(
            config,
            outbox=self._outbox,
            codecs=self._codecs,
            counts=self._n,
            params=self._params,
            streams=self._streams,
            guided=self._guided,
            telemetry=self._telemetry,
            message_for=self._message,
            mode_gate=self._mode_gate,
        )
        self._setpoints_s: collections.deque[float] = collections.deque(maxlen=3)  # PX4's offboard signal
        self._companion_rx_wall: float | None = None
        self._companion_lost = False
        self._lockstep_active = False
        self._lockstep_suspended = False  # timed out while engaged: real time until re-engaged
        self._awaiting_ms: int | None = None
        self._lockstep_ready = False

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
        return self._companion_lost

    @property
    def awaiting_time_boot_ms(self) -> int | None:
        return self._awaiting_ms

    @property
    def lockstep_ready(self) -> bool:
        """The awaited lockstep target has arrived: step now."""
        return self._lockstep_ready

    @property
    def time_boot_ms(self) -> int:
        """The vehicle time of the latest input, as time_boot_ms reports it."""
        return self._ms(self._boot_s)

    def counters(self) -> VehicleCounters:
        return VehicleCounters(**self._n)

    def note_realtime_overrun(self) -> None:
        """The real-time driver fell too far behind the wall clock and resynchronised."""
        self._n["realtime_overruns"] += 1

    def codec_counters(self) -> dict[str, CodecCounters]:
        return {link.value: c.counters() for link, c in self._codecs.items()}

    def current_command(self) -> AttitudeCommand:
        """The command the inner loops would hold now (targets, or the wings-level fallback)."""
        return self._command(self._boot_s)

    @staticmethod
    def _ms(boot_s: float) -> int:
        return int(round(boot_s * 1000.0))

    def _set_clock(self, boot_s: float, wall_s: float) -> None:
        self._boot_s = boot_s
        self._outbox.wall_s = wall_s
        self._streams.set_wall(wall_s)
        self._telemetry.parked = not self.armed

    @property
    def _wall_s(self) -> float:
        return self._outbox.wall_s

    def _phase(self) -> LockstepPhase:
        if self._lockstep_active:
            return LockstepPhase.STEPPING
        if self._lockstep_suspended and self.engaged:
            return LockstepPhase.FALLBACK
        return LockstepPhase.IDLE

    # ---------------------------------------------------------------- telemetry

    def _message(self, link: Link, msg_id: int) -> MAVLinkMessage | None:
        """The telemetry message msg_id as it goes out on link now (None if there is none to send)."""
        tm, ms = self._telemetry, self._ms(self._boot_s)
        tm.parked = not self.armed
        if msg_id == _MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            msg = tm.position(ms)
            if link is Link.COMPANION:
                tm.note_reported_position(msg)
            return msg
        if msg_id == _MSG.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            return self._attitude_target_msg()
        if msg_id == _MSG.MAVLINK_MSG_ID_SYS_STATUS:
            return tm.sys_status(
                self.mode, self.armed, {lk: c.counters() for lk, c in self._codecs.items()}, self._n, self._boot_s
            )
        if msg_id == _MSG.MAVLINK_MSG_ID_HEARTBEAT:
            return tm.heartbeat(self.mode, self.armed)
        if msg_id == _MSG.MAVLINK_MSG_ID_SYSTEM_TIME:
            return tm.system_time(ms)
        if msg_id == _MSG.MAVLINK_MSG_ID_ATTITUDE:
            return tm.attitude(ms)
        if msg_id == _MSG.MAVLINK_MSG_ID_SCALED_IMU:
            return tm.imu(ms)
        if msg_id == _MSG.MAVLINK_MSG_ID_VFR_HUD:
            return tm.hud(self.armed)
        if msg_id == _MSG.MAVLINK_MSG_ID_HOME_POSITION:
            return tm.home(self._boot_s)
        if msg_id == _MSG.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return tm.autopilot_version()
        return self._extra_message(msg_id, ms)

    def _extra_message(self, msg_id: int, ms: int) -> MAVLinkMessage | None:
        """The messages beyond the lockstep protocol's: the other IMU forms and what ground stations ask for."""
        tm, boot_s = self._telemetry, self._boot_s
        if msg_id == _MSG.MAVLINK_MSG_ID_RAW_IMU:
            return tm.raw_imu(boot_s)
        if msg_id == _MSG.MAVLINK_MSG_ID_HIGHRES_IMU:
            return tm.highres_imu(boot_s)
        if msg_id == _MSG.MAVLINK_MSG_ID_GPS_RAW_INT:
            return tm.gps_raw_int(boot_s)
        if msg_id == _MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return tm.local_position(ms)
        if msg_id == _MSG.MAVLINK_MSG_ID_BATTERY_STATUS:
            return tm.battery_status(boot_s)
        if msg_id == _MSG.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return tm.extended_sys_state(self.armed)
        return None

    def _attitude_target_msg(self) -> MAVLinkMessage | None:
        """The echo of the held target: only once a target was accepted in this GUIDED engagement.

        It carries the command actually applied (clipped, or the per-axis fallback) and the
        time_boot_ms of the last accepted target.
        """
        g = self._guided
        if not self._p.echo_attitude_target or not self.engaged or g.time_boot_ms is None:
            return None
        return self._telemetry.attitude_target(g.time_boot_ms, self._command(self._boot_s), g.pitch_rad, g.yaw_rad)

    def _run_streams(self) -> None:
        for link, mid in self._streams.take_due(self._phase()):
            msg = self._message(link, mid)
            if msg is not None:
                self._outbox.send(link, msg)

    def next_service_wall(self) -> float:
        """The earliest wall time at which ``service`` has a stream message due."""
        return self._streams.next_due(self._phase())

    # ---------------------------------------------------------------- targets and timeouts

    def _command(self, boot_s: float) -> AttitudeCommand:
        if self._p.targets is not TargetHandling.ROLL_LOAD:
            return self._angle_command(boot_s)
        level_nz = math.cos(self._aircraft.state().flight_path_rad)
        return self._guided.command(
            boot_s,
            engaged=self.engaged,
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
        roll_limit = math.radians(p.value("ROLL_LIMIT_DEG"))
        loiter = loiter_bank_rad(self._cruise_m_s, p.value(pers.loiter_radius_param))  # type: ignore[arg-type]
        roll_t, pitch_t = 0.0, 0.0
        if self.armed and self.mode is pers.guided_mode:
            angles, timeout = self._guided.angles, self._forced_timeout()
            roll = angles.current("roll", boot_s, timeout)
            pitch = angles.current("pitch", boot_s, timeout)
            roll_t = loiter if roll is None else roll
            pitch_t = 0.0 if pitch is None else pitch
        elif self.armed and self.mode in pers.loiter_modes:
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
        t = self._p.forced_timeout_s
        return self._params.value("GUID_TIMEOUT") if t is None else t

    def _check_target_timeouts(self) -> None:
        if self._p.offboard_loss_param is not None:
            self._check_offboard_loss()
        if not self.engaged:
            return
        if self._p.targets is not TargetHandling.ROLL_LOAD:
            # ArduPlane drops stale forced angles silently and navigates again; counted only
            self._n["target_timeouts"] += len(self._guided.angles.expire(self._boot_s, self._forced_timeout()))
            return
        for text in self._guided.expire(self._boot_s, self._params.value("GUID_TIMEOUT")):
            self._n["target_timeouts"] += 1
            self._outbox.statustext(_MSG.MAV_SEVERITY_WARNING, text)

    # ---------------------------------------------------------------- PX4 offboard signal

    def _offboard_signal(self) -> bool:
        """PX4's offboard signal: a setpoint within COM_OF_LOSS_T, and the last three faster than 2 Hz."""
        t = self._setpoints_s
        return (
            len(t) == t.maxlen
            and self._boot_s - t[-1] <= self._params.value(self._p.offboard_loss_param)  # type: ignore[arg-type]
            and t[-1] - t[0] < 1.0
        )

    def _mode_gate(self, mode: enum.IntEnum) -> str | None:
        """PX4 refuses OFFBOARD without an offboard signal (modeCheck.cpp: "No offboard signal")."""
        if self._p.offboard_loss_param is not None and mode is self._p.guided_mode and not self._offboard_signal():
            return "Offboard not available: No offboard signal"
        return None

    def _check_offboard_loss(self) -> None:
        """In OFFBOARD, COM_OF_LOSS_T without a setpoint: the COM_OBL_RC_ACT failsafe mode."""
        if self.mode is not self._p.guided_mode:
            return
        last = self._setpoints_s[-1] if self._setpoints_s else -math.inf
        if self._boot_s - last <= self._params.value(self._p.offboard_loss_param):  # type: ignore[arg-type]
            return
        action = int(self._params.value("COM_OBL_RC_ACT"))
        mode = self._p.failsafe_mode(action)  # type: ignore[misc]
        self._n["target_timeouts"] += 1
        _log.info("offboard lost: failsafe %s", mode.name)
        self._outbox.statustext(_MSG.MAV_SEVERITY_CRITICAL, f"Failsafe: offboard lost, {mode.name}"[:50])
        self._commands.change_mode(mode)

    def _check_companion(self) -> None:
        if self._companion_rx_wall is None or self._companion_lost:
            return
        if self._wall_s - self._companion_rx_wall > self._params.value("CMP_TIMEOUT"):
            self._companion_lost = True
            self._n["companion_link_losses"] += 1
            _log.info("companion link lost")
            self._outbox.statustext(_MSG.MAV_SEVERITY_WARNING, "Companion link lost")

    def _heard_companion(self) -> None:
        self._companion_rx_wall = self._wall_s
        if self._companion_lost:
            self._companion_lost = False
            _log.info("companion link regained")
            self._outbox.statustext(_MSG.MAV_SEVERITY_INFO, "Companion link regained")

    # ---------------------------------------------------------------- public driver interface

    def service(self, *, boot_s: float, wall_s: float) -> list[Outgoing]:
        """Periodic work: target timeouts, companion link loss, due stream messages; then the bookkeeping
        the frames already sent left for later (the tlog writes, the reported γ): see ``flush_log``."""
        self._set_clock(boot_s, wall_s)
        self._check_target_timeouts()
        self._check_companion()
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
        state = self._aircraft.step(self._command(boot_s), dt_s)
        self._telemetry.update(state)
        self._n["physics_steps"] += 1
        return self._outbox.take()

    def set_lockstep_active(self, active: bool) -> None:
        """Lockstep stepping on or off (the driver decides; the core adapts streams and targets)."""
        self._lockstep_active = active
        if active:
            self._lockstep_suspended = False
        else:
            self._awaiting_ms = None
            self._lockstep_ready = False

    def begin_lockstep_step(self, time_boot_ms: int, *, wall_s: float) -> list[Outgoing]:
        """Send the telemetry set for time_boot_ms on the companion link and await its target."""
        self._set_clock(time_boot_ms / 1000.0, wall_s)
        self._awaiting_ms = int(time_boot_ms)
        self._lockstep_ready = False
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
        self._awaiting_ms = None
        self._lockstep_ready = False
        self._n["lockstep_steps"] += 1

    def shutdown(self, reason: str) -> list[Outgoing]:
        """Last words on both links: the ground station and the daemon learn the vehicle is going away."""
        self._outbox.statustext(_MSG.MAV_SEVERITY_WARNING, f"Vehicle stopping: {reason}"[:50])
        self.flush_log()
        return self._outbox.take()

    def lockstep_timeout(self, *, boot_s: float, wall_s: float) -> list[Outgoing]:
        """The awaited target never came: wings level, say so, and leave lockstep."""
        self._set_clock(boot_s, wall_s)
        waited = self._awaiting_ms
        self.set_lockstep_active(False)
        self._lockstep_suspended = True
        self._guided.clear()
        self._n["lockstep_timeouts"] += 1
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
                self._heard_companion()
            if self._router.route(link, msg):
                self._handle(link, msg)
        return self._outbox.take()

    # ---------------------------------------------------------------- handlers

    def _handle(self, link: Link, msg: MAVLinkMessage) -> None:
        kind, cmds = msg.get_type(), self._commands
        if kind == "SET_ATTITUDE_TARGET":
            self._on_target(link, msg)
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

    def _on_target(self, link: Link, msg: MAVLinkMessage) -> None:
        """SET_ATTITUDE_TARGET: refused unless engaged, valid and (in lockstep) for the awaited time; else held."""
        self._n["targets_received"] += 1
        if self._p.targets is not TargetHandling.ROLL_LOAD:
            self._on_angle_target(link, msg)
            return
        if not self.engaged:
            self._n["targets_ignored"] += 1
            why = "not armed" if not self.armed else f"mode {self.mode.name}, not GUIDED"
            self._outbox.statustext(_MSG.MAV_SEVERITY_WARNING, f"Target ignored: {why}", key="target_ignored")
            return
        try:
            tgt = attitude_target_from_wire(
                msg, flight_path_rad=self._telemetry.reported_gamma, airspeed_m_s=self._cruise_m_s
            )
        except WireValueError as exc:
            self._codecs[link].count_drop(DropReason.INVALID_VALUE)
            self._n["targets_invalid"] += 1
            self._outbox.statustext(
                _MSG.MAV_SEVERITY_WARNING, f"Target rejected: {exc.field} {exc.why}"[:50], key="target_invalid"
            )
            return
        if self._lockstep_active and (self._awaiting_ms is None or tgt.time_boot_ms != self._awaiting_ms):
            self._n["targets_stale"] += 1
            return
        p = self._params
        limits = GuidedLimits(math.radians(p.value("ROLL_LIMIT_DEG")), p.value("NZ_LIM_MIN"), p.value("NZ_LIM_MAX"))
        if self._guided.accept(tgt, limits, self._boot_s):
            self._n["targets_clipped"] += 1
        self._n["targets_accepted"] += 1
        if self._lockstep_active:
            self._lockstep_ready = True

    def _on_angle_target(self, link: Link, msg: MAVLinkMessage) -> None:
        """SET_ATTITUDE_TARGET as ArduPlane / PX4 take it: stored only in the guided mode, dropped silently otherwise.

        ArduPlane stores it armed or not (a disarmed plane does not fly it); every valid PX4 setpoint counts
        as the offboard signal, in any mode.
        """
        try:
            tgt = angle_target_from_wire(msg, self._p.targets)
        except WireValueError:
            self._codecs[link].count_drop(DropReason.INVALID_VALUE)
            self._n["targets_invalid"] += 1
            return
        if self._p.offboard_loss_param is not None:
            self._setpoints_s.append(self._boot_s)
        if self.mode is not self._p.guided_mode:
            self._n["targets_ignored"] += 1
            return
        self._guided.angles.accept(tgt, self._boot_s)
        if tgt.thrust is not None:
            self._telemetry.throttle = tgt.thrust
        self._n["targets_accepted"] += 1
