"""The controller daemon's protocol core: bytes and times in, MAVLink frames out, no socket and no clock inside.

``DaemonCore`` is MAVLink component 191 of the vehicle's system. Every entry point takes the daemon's clock time
``now`` (s): ``receive(data, now)`` handles one datagram (or stream chunk), ``poll(now)`` runs the periodic work
(HEARTBEAT, link checks, engagement, stream checks, asynchronous ticks) and returns an `ExitReason` when the
session is over; ``take_outgoing()`` hands the datagrams to the loop (fcbridge.daemon.loop.ControllerDaemon).
The session's state is one `Phase` (fcbridge.daemon.phase), moved by its transition table; the ticks
(fcbridge.daemon.tick_source) take fcbridge.daemon.control_path, VFR_HUD's airspeed its stall guard.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.config import Config
from fcbridge.daemon.control_path import ControlPath
from fcbridge.daemon.detect import ProfileDetector, is_vehicle_heartbeat
from fcbridge.daemon.engagement import Engagement
from fcbridge.daemon.faults import fault_counters
from fcbridge.daemon.flown_controller import FlownController
from fcbridge.daemon.gcs_params import GCS_REQUESTS, GcsParams
from fcbridge.daemon.hold import StaleHold
from fcbridge.daemon.link_budget import link_budget_for
from fcbridge.daemon.link_watch import LinkWatch
from fcbridge.daemon.options import DaemonOptions
from fcbridge.daemon.outbox import Outbox
from fcbridge.daemon.phase import Event, ExitReason, Phase, PhaseState
from fcbridge.daemon.profiles import make_profile
from fcbridge.daemon.profiles.base import Profile, autopilot_settings, vehicle_parameter, vehicle_report_warnings
from fcbridge.daemon.streams import StreamSetup
from fcbridge.daemon.telemetry_sync import IMU_MESSAGES, TELEMETRY_MESSAGES, decode_telemetry
from fcbridge.daemon.tick_source import LockstepSource, TickSource
from fcbridge.link.constants import AUTOPILOT_COMPONENT_ID, COMPANION_COMPONENT_ID
from fcbridge.link.drops import DropReason, WireValueError
from fcbridge.link.framing import MavCodec
from fcbridge.link.messages.housekeeping import statustext_to_wire
from fcbridge.summary import TickRecorder

__all__ = ["COMPONENT_ID", "VEHICLE_COMPONENT", "DaemonCore"]

_log = logging.getLogger(__name__)

COMPONENT_ID = COMPANION_COMPONENT_ID  # 191
VEHICLE_COMPONENT = AUTOPILOT_COMPONENT_ID  # 1


class DaemonCore:
    """Component 191's protocol logic; see the module docstring. ``recorder`` receives the tick rows."""

    def __init__(
        self,
        config: Config,
        options: DaemonOptions,
        *,
        wall_clock: Callable[[], float],
        recorder: TickRecorder | None = None,
    ) -> None:
        self.options = options
        self.flown = FlownController(config, options)
        self.codec = MavCodec(options.system_id or 1, COMPONENT_ID, signing=options.signing, wall_clock=wall_clock)
        self.outbox = Outbox(self.codec, budget=link_budget_for(options.connect_url, config))
        self.gcs = GcsParams(config, self.flown.gains, self.flown, self.outbox)
        self._record = recorder if recorder is not None else TickRecorder(None)
        self._settings = autopilot_settings(config)
        self.session = PhaseState()
        self.exit_reason: ExitReason | None = None
        self.target_system: int | None = options.system_id
        self.target_component = VEHICLE_COMPONENT
        self.profile: Profile | None = None
        self.engagement: Engagement | None = None
        self._vehicle_heartbeat: Any = None
        self.detector = ProfileDetector()
        self.streams: StreamSetup | None = None
        self.path = ControlPath(
            self.flown,
            self.outbox,
            self.session,
            self._record,
            ids=self._ids,
            report_hz=options.telemetry_report_hz,
            duration_s=options.duration_s,
            reboot_jump_s=config.autopilot.reboot_jump_s,
            hold=StaleHold(config.autopilot.hold_s, config.autopilot.safe_mode),
        )
        self.gcs.roll_ceiling_deg = self.path.roll_ceiling_deg
        self._next_tick_s: float | None = None
        self.link = LinkWatch(options.heartbeat_wait_s, options.link_timeout_s)
        self._goodbye_sent = False
        self.link_losses = self.dropped = self.reboots = self.foreign_ignored = 0
        if options.autopilot != "auto":
            self._set_profile(options.autopilot)

    # -- what the loop and the run read --------------------------------------------------------------
    @property
    def config(self) -> Config:
        return self.flown.config

    @property
    def phase(self) -> Phase:
        return self.session.phase

    @property
    def source(self) -> TickSource:
        return self.path.source

    @property
    def engaged_at_s(self) -> float | None:
        """The daemon's clock at the first engagement (None before)."""
        return self.path.engaged_at_s

    @property
    def targets_sent(self) -> int:
        return self.path.targets_sent

    @property
    def stale_holds(self) -> int:
        return self.path.stale_holds

    @property
    def link_up(self) -> bool:
        return self.phase not in (Phase.WAITING, Phase.EXITING)

    @property
    def lockstep(self) -> bool:
        """True when ticks follow telemetry sets (fcbridge's simulator), False on the daemon's clock."""
        return isinstance(self.source, LockstepSource)

    @property
    def record(self) -> TickRecorder:
        """The per-tick record, the last tick's row included."""
        self.finish_tick()
        return self._record

    def finish_tick(self) -> None:
        """The last control tick's record row, built off the path from telemetry to target: a driver calls it after
        sending the target (in lockstep the vehicle steps meanwhile); reading record or a later tick does it too."""
        self.path.finish_tick()

    def take_outgoing(self) -> list[tuple[bytes, ...]]:
        """The datagrams queued since the last call, in order, each as its frames (send them joined)."""
        return self.outbox.take()

    def faults(self, transport_dropped: int = 0) -> dict[str, int]:
        """The fault counters of summary.json; transport_dropped: datagrams the transport refused."""
        counts = {"link_losses": self.link_losses, "param_list_repeats": self.gcs.list_repeats, **self.path.counts()}
        return fault_counters(self.codec, transport_dropped, counts, self.flown.solver_faults())

    def _event(self, event: Event) -> None:
        self.session.fire(event)

    def _status(self, severity: int, text: str, key: str | None = None) -> None:
        self.outbox.status(severity, text, key)

    def _ids(self) -> tuple[int, int]:
        return int(self.target_system or 1), self.target_component

    # -- profile and target -------------------------------------------------------------------------
    def _set_profile(self, name: str) -> None:
        self.profile = make_profile(name, self._settings)
        self.gcs.params.int32_encoding = self.profile.int32_encoding  # FCB_MODE as the autopilot sends integers
        ap = self.config.autopilot
        self.engagement = Engagement(
            self.profile,
            auto_engage=self.options.auto_engage,
            exit_mode=ap.exit_mode,
            engage_on=ap.engage_on,
            safe_mode=ap.safe_mode,
        )
        t = self.options.telemetry
        self.path.use(self.profile, self.engagement, lockstep=self.profile.lockstep if t == "auto" else t == "lockstep")
        _log.info("autopilot profile %s, %s telemetry", name, "lockstep" if self.lockstep else "latest-sample")
        if self._vehicle_heartbeat is not None:
            self.engagement.on_heartbeat(self._vehicle_heartbeat)  # heard while the profile was unknown
        self._event(Event.PROFILE_KNOWN)
        if self.link_up:
            self._on_link_ready()

    def _choose_target(self, msg: Any, src_sys: int, src_comp: int) -> bool:
        """With no --target-system: the first autopilot heard becomes the vehicle."""
        if not is_vehicle_heartbeat(msg):
            return False
        self.target_system, self.target_component = src_sys, src_comp
        # the daemon is a component of the vehicle's system: (that system, 191) on a shared link
        self.codec.mav.srcSystem = src_sys
        _log.info("target vehicle: system %d component %d", src_sys, src_comp)
        return True

    # -- input ----------------------------------------------------------------------------------------
    def receive(self, data: bytes, now: float, *, stream: bool = False, connection: int | None = None) -> list[bytes]:
        """Decode one datagram (with ``stream``: the next chunk of a TCP or serial byte stream, from
        ``connection``) and act on every valid message; returns the valid frames (for a tlog).

        Bad input is dropped and counted, never raised.
        """
        self.outbox.heard(len(data), now)
        frames = []
        decoded = self.codec.decode_stream(data, connection=connection) if stream else self.codec.decode(data)
        for msg in decoded:
            frames.append(bytes(msg.get_msgbuf()))
            try:
                self._handle(msg, now)
            except (ValueError, TypeError, AttributeError, OverflowError) as exc:
                # a field the codec let through but the handler cannot use: drop it, keep flying
                self.codec.count_drop(DropReason.INVALID_VALUE)
                _log.debug("dropped %s: %s", msg.get_type(), exc)
        return frames

    def _handle(self, msg: Any, now: float) -> None:
        name = msg.get_type()
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if self.target_system is None and not self._choose_target(msg, src_sys, src_comp):
            return  # nothing is served before the vehicle is known: its system id is ours
        if src_sys != self.target_system:
            # a ground station (its own system id) reaches us through the vehicle's routing: only
            # requests addressed to this system are served; other vehicles are ignored
            if name in GCS_REQUESTS and getattr(msg, "target_system", -1) in (self.target_system, 0):
                self.gcs.handle_request(msg, name, src_sys, src_comp)
            else:
                self.foreign_ignored += 1
            return
        self.link.heard(now, attitude=name == "ATTITUDE")
        if self.phase is Phase.WAITING:
            self._event(Event.LINK_UP)
            self._status(6, "FCB: link to vehicle up")
            if self.profile is not None:
                self._event(Event.PROFILE_KNOWN)
            self._on_link_ready()
        from_vehicle = src_comp == self.target_component
        if name == "HEARTBEAT" and from_vehicle:
            self._vehicle_heartbeat = msg
        if self.profile is None and from_vehicle and (guess := self.detector.offer(msg, name, now)):
            self._set_profile(guess)
        if self.profile is None or self.engagement is None:
            if name in GCS_REQUESTS:
                self.gcs.handle_request(msg, name, src_sys, src_comp)
            return
        self._dispatch(self.engagement, msg, name, from_vehicle, now, src_sys, src_comp)

    def _dispatch(
        self, eng: Engagement, msg: Any, name: str, from_vehicle: bool, now: float, src_sys: int, src_comp: int
    ) -> None:
        """One message of the vehicle's system once the profile is known."""
        was_engaged, was_released, was_foreign = eng.engaged, eng.released, eng.foreign
        if name == "HEARTBEAT" and from_vehicle:
            eng.on_heartbeat(msg, now)
        elif name == "COMMAND_ACK" and from_vehicle:
            eng.on_ack(msg, now)
            if self.streams is not None:
                self.outbox.send_each(self.streams.on_ack(msg, *self._ids()))
        elif name in TELEMETRY_MESSAGES and from_vehicle:
            self._on_telemetry(msg, name, now)
        elif name in ("PARAM_VALUE", "EXTENDED_SYS_STATE", "VFR_HUD") and from_vehicle:
            self._on_vehicle_param(msg, now)
        elif name in GCS_REQUESTS:
            self.gcs.handle_request(msg, name, src_sys, src_comp)
        if eng.engaged and not was_engaged:
            self.path.engaged_since_s = now
        if eng.released and not was_released:
            mode = self.profile.mode_name(eng.custom_mode) if self.profile and eng.custom_mode is not None else "?"
            self._status(4, f"FCB: in {mode}: released, no mode cmds")
        if eng.foreign and not was_foreign:  # e.g. the pilot's GUIDED after a release: the vehicle flies level
            self._status(4, f"FCB: {self.profile.engaged_mode_name} not the daemon's: not flying")

    def _on_telemetry(self, msg: Any, name: str, now: float) -> None:
        try:
            decoded = decode_telemetry(msg)
        except (WireValueError, ValueError):
            self.codec.count_drop(DropReason.INVALID_VALUE)
            self.dropped += 1
            return
        src = self.source
        if isinstance(src, LockstepSource):
            if name in IMU_MESSAGES and name != "SCALED_IMU":
                return  # lockstep sets are ATTITUDE + GLOBAL_POSITION_INT + SCALED_IMU
            # a duplicate or a late, reordered copy of a set already acted on is never ticked twice
            tick, rebooted = src.offer(name, decoded)
            if rebooted:
                self._event(Event.REBOOT)
            if tick is not None:
                self.path.tick(tick)
            return
        if src.offer(decoded, now, self.path.estimator, update=self.phase is Phase.ENGAGED):
            self.reboots += 1
            self._event(Event.REBOOT)
            self._status(4, "FCB: autopilot rebooted: streams requested again")
            if self.streams is not None:
                self.outbox.send_each(self.streams.start(now, *self._ids()))
        if self.streams is not None:
            self.streams.on_message(int(msg.get_msgId()), now)

    def _on_vehicle_param(self, msg: Any, now: float) -> None:
        """A parameter the profile asked for at link-up (ArduPlane's limits), the landed state, the airspeed."""
        if msg.get_type() == "VFR_HUD" and math.isfinite(msg.airspeed):
            self.path.on_airspeed(float(msg.airspeed), now)  # the stall guard's airspeed
        if self.profile is None:
            return
        if (is_param := msg.get_type() == "PARAM_VALUE") and (parameter := vehicle_parameter(self.profile, msg)):
            self.path.on_parameter(*parameter)
        for text in vehicle_report_warnings(self.profile, msg):
            self._status(4, text, key=text)
        if is_param:  # the profile may clip the roll tighter now (the autopilot's limit): FCB_ROLL_MAX follows
            self.gcs.follow_roll_ceiling()

    def _on_link_ready(self) -> None:
        """Link up (or back) with a known profile: ask for the streams and the profile's parameters."""
        if self.profile is None or self.lockstep:
            return  # lockstep with fcbridge's simulator: its telemetry follows the exchange
        ap = self.config.autopilot
        rate = self.outbox.telemetry_rate(ap.telemetry_rate_hz, ap.min_telemetry_rate_hz)
        wanted = {
            mavlink.MAVLINK_MSG_ID_ATTITUDE: rate,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: rate,
            self.profile.imu_message_id: rate,
        }
        if self.streams is None:
            self.streams = StreamSetup(wanted, ap.min_telemetry_rate_hz)
        ts, tc = self._ids()
        self.outbox.send_each(self.streams.start(self.outbox.now, ts, tc))
        self.outbox.send_each(self.path.stall_requests(ts, tc))
        for pid in (*self.profile.parameter_names, *self.profile.safety.parameter_names):
            self.outbox.send(mavlink.MAVLink_param_request_read_message(ts, tc, pid.encode(), -1))
        if self.engagement is not None:
            self.engagement.on_link_up(self.outbox.now)

    # -- periodic work --------------------------------------------------------------------------------
    def next_wakeup(self, now: float) -> float:
        """The latest daemon-clock time the loop should call poll() again."""
        t = now + 0.05
        if self._next_tick_s is not None:
            t = min(t, self._next_tick_s)
        return t

    def poll(self, now: float) -> ExitReason | None:
        """Periodic work; returns why the session is over, once it is (and on every later call)."""
        self.outbox.now = now
        if self.exit_reason is None:
            self.exit_reason = self._poll(now)
            if self.exit_reason is not None:
                self._event(Event.FINISH)
        return self.exit_reason

    def _poll(self, now: float) -> ExitReason | None:
        self.link.start(now)
        self.outbox.heartbeat(now)
        if self.phase is Phase.WAITING and self.link.gave_up(now):
            o = self.options
            _log.error("no MAVLink traffic from vehicle %s within %.1f s", o.connect_url, o.heartbeat_wait_s)
            return ExitReason.NO_VEHICLE
        if self.link_up and self.link.timed_out(now):
            self._event(Event.LINK_LOST)
            self.link_losses += 1
            self.path.on_link_lost()
            _log.warning("link to vehicle lost (%.1f s without a message)", self.link.timeout_s)
            if self.engaged_at_s is not None and self.options.duration_s > 0:
                return ExitReason.COMPLETED if self.path.done() else ExitReason.LINK_LOST
        if self.profile is None and (guess := self.detector.poll(now)):
            self._set_profile(guess)
        if self.link_up and self.engagement is not None:
            self.outbox.send_each(self.engagement.requests(now, *self._ids()))
        if self.streams is not None and self.link_up:
            self.outbox.send_each(self.streams.poll(now, *self._ids()))
            for w in self.streams.take_warnings():
                _log.warning("%s", w)
                self._status(4, w)
        self.gcs.poll_designs()
        if not self.lockstep and self.profile is not None:
            self._run_ticks(now)
        return ExitReason.COMPLETED if self.path.done() else None

    def _run_ticks(self, now: float) -> None:
        dt = self.config.scenario.dt_s
        if self._next_tick_s is None:
            self._next_tick_s = now
        if now >= self._next_tick_s:
            if self.link_up or self.path.hold.since is not None:
                self.path.tick_latest(now, self.config.autopilot.stale_after_s)
            # a late loop skips missed ticks instead of bunching them
            self._next_tick_s = max(self._next_tick_s + dt, now + 0.5 * dt)

    def shutdown(self) -> None:
        """Queue the goodbye: the exit mode (where the profile commands one; never a disarm) and a STATUSTEXT."""
        self.finish_tick()
        if self._goodbye_sent:
            return
        self._goodbye_sent, self.exit_reason = True, self.exit_reason or ExitReason.STOPPED
        self._event(Event.FINISH)
        eng = self.engagement
        if eng is not None and self.engaged_at_s is not None:
            req = eng.exit_request(*self._ids())
            if req is not None:
                cmd, mode = req
                self.outbox.send(cmd)
                self._status(5, f"FCB: stopping: vehicle set to {mode}")
        self.outbox.send(statustext_to_wire(4, "FCB: controller stopping"))
