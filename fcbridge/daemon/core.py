"""The controller daemon's protocol core: bytes and times in, MAVLink frames out, no socket and no clock inside.

Module length: one class whose methods share the per-link state (the vehicle, the engagement and
scenario clock, the link timers): the lockstep and the latest-sample tick paths both read and move all
of it. The parts with state of their own (telemetry sync, engagement, streams, parameters, profiles,
the record row) live in sibling modules.

``DaemonCore`` is MAVLink component 191 of the vehicle's system. Every entry point takes the daemon's
clock time ``now`` (s) explicitly: ``receive(data, now)`` handles one datagram (or stream chunk),
``poll(now)`` runs the periodic work (HEARTBEAT, link checks, engagement, stream checks and — with
asynchronous telemetry — the control ticks) and says when the session is over; ``take_outgoing()``
hands the datagrams to send to the loop. ``fcbridge.daemon.loop.ControllerDaemon`` drives it.

Two telemetry rules (``fcbridge.daemon.telemetry_sync``):

- lockstep (fcbridge's simulator): when ATTITUDE, GLOBAL_POSITION_INT and SCALED_IMU have arrived
  with one ``time_boot_ms``, update the estimator and tick the controller; the target goes out stamped
  with that same ``time_boot_ms`` (what the simulator's lockstep waits for);
- latest sample (real autopilots): each message is taken at its own time mapped onto the daemon's
  clock, GLOBAL_POSITION_INT updates the estimator, and the control tick runs at the configured rate
  from the estimate predicted to the tick time; stale attitude or velocity holds the controller.

Before the vehicle is armed in the profile's mode the integrator tracks the measured (φ, n_z) so the
hand-over is bumpless; the scenario clock starts at engagement.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.config import Config
from fcbridge.controller import Controller
from fcbridge.daemon.engagement import Engagement
from fcbridge.daemon.gcs_params import PARAM_REQUESTS, GcsParams
from fcbridge.daemon.options import DaemonOptions
from fcbridge.daemon.profiles import (
    Profile,
    TargetInputs,
    autopilot_settings,
    make_profile,
    profile_for_heartbeat,
)
from fcbridge.daemon.profiles.ardupilot import LIMIT_PARAMS
from fcbridge.daemon.streams import StreamSetup
from fcbridge.daemon.telemetry_sync import (
    IMU_MESSAGES,
    TELEMETRY_MESSAGES,
    BootClock,
    LatestSamples,
    TripletSet,
    TripletSync,
    decode_telemetry,
)
from fcbridge.daemon.tick_record import certificate_state, certificate_statustext, is_fallback, record_row
from fcbridge.estimate import (
    EstimatorConfig,
    FlightPathEstimator,
    measurement_from_velocity,
)
from fcbridge.gains import GainSet
from fcbridge.link.constants import AUTOPILOT_COMPONENT_ID, COMPANION_COMPONENT_ID
from fcbridge.link.framing import DropReason, MavCodec, WireValueError
from fcbridge.link.messages.housekeeping import (
    NamedValueFloat,
    command_ack_to_wire,
    companion_heartbeat_to_wire,
    named_value_float_to_wire,
    statustext_to_wire,
)
from fcbridge.link.messages.telemetry import AttitudeTelemetry, PositionTelemetry
from fcbridge.link.params import ParamTable
from fcbridge.plant import FixedWingKinematic
from fcbridge.summary import TickRecorder

__all__ = ["COMPONENT_ID", "VEHICLE_COMPONENT", "DaemonCore"]

_log = logging.getLogger(__name__)

COMPONENT_ID = COMPANION_COMPONENT_ID  # 191
VEHICLE_COMPONENT = AUTOPILOT_COMPONENT_ID  # 1
# fcbridge's simulator says ArduPilot in its HEARTBEAT; its shared-stamp telemetry tells it apart, and
# an autopilot that has sent no such set within this time is taken for the real thing
_DETECT_S = 2.0
_NOT_VEHICLES = (
    mavlink.MAV_TYPE_GCS,
    mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
    mavlink.MAV_TYPE_GIMBAL,
    mavlink.MAV_TYPE_ADSB,
    mavlink.MAV_TYPE_CAMERA,
)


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
        self.gcs = GcsParams(config, options, status=self._status, send=self._send)
        self.codec = MavCodec(options.system_id or 1, COMPONENT_ID, signing=options.signing, wall_clock=wall_clock)
        self._record = recorder if recorder is not None else TickRecorder(None)
        # the last tick's record row, built by finish_tick() once its target is on the wire
        self._pending_row: tuple | None = None
        self.estimator = FlightPathEstimator(self.plant, EstimatorConfig())
        self._settings = autopilot_settings(config)
        self._out: list[tuple[bytes, ...]] = []
        self._now = 0.0
        self._start: float | None = None
        self._init_vehicle(options, config.autopilot.reboot_jump_s)
        self._init_engagement()
        self._init_link()
        self._init_counters()
        if options.autopilot != "auto":
            self._set_profile(options.autopilot)

    def _init_vehicle(self, options: DaemonOptions, reboot_jump_s: float) -> None:
        """The vehicle: (system, component) once known, its profile once known, its telemetry."""
        self.target_system: int | None = options.system_id
        self.target_component = VEHICLE_COMPONENT
        self.profile: Profile | None = None
        self.engagement: Engagement | None = None
        self._detect_since: float | None = None
        self._vehicle_heartbeat: Any = None
        self._detect = TripletSync()
        self._lockstep = False
        self.triplets = TripletSync()
        self.samples = LatestSamples()
        self.boot_clock = BootClock(reboot_jump_s=reboot_jump_s)
        self.streams: StreamSetup | None = None
        self._limits: dict[str, float] = {}

    def _init_engagement(self) -> None:
        """Engagement and the scenario clock."""
        self._engaged_boot_ms: int | None = None  # lockstep: start of the scenario clock (first engagement)
        self.engaged_at_s: float | None = None  # the daemon's clock at the first engagement
        self._active = False  # engaged now (False again after a link loss until re-engaged)
        # when the vehicle last became armed and in mode: (re-)engagement waits for telemetry newer than this
        self._engaged_since_s = -math.inf
        self._last_tick_ms: int | None = None
        self._last_tick_s: float | None = None
        self._next_tick_s: float | None = None
        self._last_source = "solver"
        self._last_cert: str | None = None  # the certificate state last told to the ground station

    def _init_link(self) -> None:
        """The link's timers and state (rate-limited STATUSTEXTs, last receive, loss, heartbeat)."""
        self._last_text: dict[str, float] = {}
        self._last_rx = -math.inf
        self._lost_at: float | None = None
        self._last_hb = -math.inf
        self._last_report = -math.inf
        self._link_up = False
        self._exit_done = False

    def _init_counters(self) -> None:
        """The fault and traffic counters of summary.json."""
        self.link_losses = 0
        self.hold_ticks = 0
        self.invalid_estimates = 0
        self.stale_holds = 0
        self.dropped = 0
        self.targets_sent = 0
        self.reboots = 0
        self.foreign_ignored = 0

    # -- what the loop and the run read --------------------------------------------------------------
    @property
    def config(self) -> Config:
        return self.gcs.config

    @property
    def controller(self) -> Controller:
        return self.gcs.controller

    @property
    def gains(self) -> GainSet:
        return self.gcs.gains

    @property
    def params(self) -> ParamTable:
        return self.gcs.params

    @property
    def plant(self) -> FixedWingKinematic:
        return self.gcs.plant

    @property
    def link_up(self) -> bool:
        return self._link_up

    @property
    def stale_sets(self) -> int:
        return self.triplets.stale_sets

    @property
    def lockstep(self) -> bool:
        """True when ticks follow telemetry sets (fcbridge's simulator), False on the daemon's clock."""
        return self._lockstep

    @property
    def record(self) -> TickRecorder:
        """The per-tick record, the last tick's row included."""
        self.finish_tick()
        return self._record

    def finish_tick(self) -> None:
        """Book-keeping of the last control tick (its record row), kept off the path from telemetry to
        target: a driver calls it after sending the target, so that in lockstep the vehicle is already
        stepping while the row is built. Reading ``record`` or any later tick does it too."""
        row, self._pending_row = self._pending_row, None
        if row is not None:
            self._record.append(record_row(*row))

    def take_outgoing(self) -> list[tuple[bytes, ...]]:
        """The datagrams queued since the last call, in order, each as its frames (send them joined)."""
        out, self._out = self._out, []
        return out

    def faults(self, transport_dropped: int = 0) -> dict[str, int]:
        """The fault counters of summary.json; transport_dropped: datagrams the transport refused."""
        dropped = dict(self.codec.counters().dropped)
        out = {
            "rejected_unsigned": int(dropped.get("bad_signature", 0)),
            "malformed": int(
                sum(v for k, v in dropped.items() if k not in ("bad_signature", "invalid_value", "non_finite"))
            ),
            "dropped": int(dropped.get("invalid_value", 0) + dropped.get("non_finite", 0) + transport_dropped),
            "link_losses": self.link_losses,
            "hold_ticks": self.hold_ticks,
            "invalid_estimates": self.invalid_estimates,
            "stale_sets": self.stale_sets,
        }
        out.update(self.gcs.solver_faults())
        return out

    # -- output ---------------------------------------------------------------------------------------
    def _send(self, msg: Any) -> None:
        self._send_many([msg])

    def _send_many(self, msgs: list[Any]) -> None:
        """Encode messages into one datagram (MAVLink frames may share a datagram)."""
        self._out.append(tuple(self.codec.encode(m) for m in msgs))

    def _status(self, severity: int, text: str, key: str | None = None) -> None:
        """STATUSTEXT (≤ 50 chars); with a key, at most one per second of that kind (a flood of bad
        requests must not become a flood of messages)."""
        if key is not None:
            if self._now - self._last_text.get(key, -math.inf) < 1.0:
                return
            self._last_text[key] = self._now
        _log.info("%s", text)
        self._send(statustext_to_wire(severity, text[:50]))

    def _heartbeat(self, now: float) -> None:
        if now - self._last_hb >= 1.0:
            self._last_hb = now
            self._send(companion_heartbeat_to_wire())

    # -- profile and target -------------------------------------------------------------------------
    def _set_profile(self, name: str) -> None:
        self.profile = make_profile(name, self._settings)
        self.engagement = Engagement(
            self.profile, auto_engage=self.options.auto_engage, exit_mode=self.config.autopilot.exit_mode
        )
        t = self.options.telemetry
        self._lockstep = self.profile.lockstep if t == "auto" else t == "lockstep"
        _log.info("autopilot profile %s, %s telemetry", name, "lockstep" if self._lockstep else "latest-sample")
        if self._vehicle_heartbeat is not None:
            self.engagement.on_heartbeat(self._vehicle_heartbeat)  # heard while the profile was unknown
        if self._link_up:
            self._on_link_ready()

    def _choose_target(self, msg: Any, src_sys: int, src_comp: int) -> bool:
        """With no --target-system: the first autopilot heard becomes the vehicle."""
        if (
            msg.get_type() != "HEARTBEAT"
            or int(msg.autopilot) == mavlink.MAV_AUTOPILOT_INVALID
            or int(msg.type) in _NOT_VEHICLES
        ):
            return False
        self.target_system, self.target_component = src_sys, src_comp
        # the daemon is a component of the vehicle's system: (that system, 191) on a shared link
        self.codec.mav.srcSystem = src_sys
        _log.info("target vehicle: system %d component %d", src_sys, src_comp)
        return True

    def _detect_profile(self, msg: Any, name: str, now: float) -> None:
        """``--autopilot auto``: PX4 or ArduPilot from the HEARTBEAT; fcbridge's simulator by its stamps."""
        if name == "HEARTBEAT":
            guess = profile_for_heartbeat(int(msg.autopilot))
            if guess != "ardupilot":
                self._set_profile(guess)
            elif self._detect_since is None:
                self._detect_since = now
        elif name in TELEMETRY_MESSAGES and self._detect_since is not None:
            try:
                decoded = decode_telemetry(msg)
            except (WireValueError, ValueError):
                return
            if name in ("ATTITUDE", "GLOBAL_POSITION_INT", "SCALED_IMU") and self._detect.offer(name, decoded):
                self._set_profile("fcbridge")

    def _target_inputs(
        self, boot_ms: int, u: np.ndarray, att: AttitudeTelemetry, gamma: float, dt_s: float
    ) -> TargetInputs:
        return TargetInputs(
            time_boot_ms=boot_ms,
            roll_cmd_rad=float(u[0]),
            load_factor_cmd=float(u[1]),
            roll_rad=float(att.roll_rad),
            pitch_rad=float(att.pitch_rad),
            yaw_rad=float(att.yaw_rad),
            flight_path_rad=float(gamma),
            airspeed_m_s=self.plant.airspeed_m_s,
            dt_s=dt_s,
            target_system=int(self.target_system or 1),
            target_component=self.target_component,
        )

    def _send_target(
        self, boot_ms: int, u: np.ndarray, att: AttitudeTelemetry, gamma: float, dt_s: float | None = None
    ) -> None:
        if not np.isfinite(u).all() or self.profile is None:
            return  # never put a non-finite target on the wire
        try:
            msgs = self.profile.targets(self._target_inputs(boot_ms, u, att, gamma, dt_s or self.config.scenario.dt_s))
        except ValueError:
            return
        # one datagram with every frame: half the syscalls (and wake-ups) per tick of the exchange
        self._send_many(msgs)
        self.targets_sent += 1
        if self.engagement is not None:
            self.engagement.note_target_sent(self._now)

    # -- input ----------------------------------------------------------------------------------------
    def receive(self, data: bytes, now: float, *, stream: bool = False, connection: int | None = None) -> list[bytes]:
        """Decode one datagram (with ``stream``: the next chunk of a TCP or serial byte stream, from
        ``connection``) and act on every valid message; returns the valid frames (for a tlog).

        Bad input is dropped and counted, never raised.
        """
        self._now = now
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
            if name in (*PARAM_REQUESTS, "COMMAND_LONG") and getattr(msg, "target_system", -1) in (
                self.target_system,
                0,
            ):
                self._handle_request(msg, name, src_sys, src_comp)
            else:
                self.foreign_ignored += 1
            return
        self._last_rx = now
        if not self._link_up:
            self._link_up, self._lost_at = True, None
            self._status(6, "FCB: link to vehicle up")
            self._on_link_ready()
        from_vehicle = src_comp == self.target_component
        if name == "HEARTBEAT" and from_vehicle:
            self._vehicle_heartbeat = msg
        if self.profile is None:
            if from_vehicle:
                self._detect_profile(msg, name, now)
            if self.profile is None:
                if name in (*PARAM_REQUESTS, "COMMAND_LONG"):
                    self._handle_request(msg, name, src_sys, src_comp)
                return
        eng = self.engagement
        assert eng is not None  # set with the profile
        was_engaged = eng.engaged
        if name == "HEARTBEAT" and from_vehicle:
            eng.on_heartbeat(msg)
        elif name == "COMMAND_ACK" and from_vehicle:
            eng.on_ack(msg)
            if self.streams is not None:
                self._send_list(self.streams.on_ack(msg, *self._target_ids()))
        elif name in TELEMETRY_MESSAGES and from_vehicle:
            self._on_telemetry(msg, name, now)
        elif name == "PARAM_VALUE" and from_vehicle:
            self._on_vehicle_param(msg)
        elif name in (*PARAM_REQUESTS, "COMMAND_LONG"):
            self._handle_request(msg, name, src_sys, src_comp)
        if eng.engaged and not was_engaged:
            self._engaged_since_s = now

    def _target_ids(self) -> tuple[int, int]:
        return int(self.target_system or 1), self.target_component

    def _send_list(self, msgs: list[Any]) -> None:
        for m in msgs:
            self._send(m)

    def _handle_request(self, msg: Any, name: str, src_sys: int, src_comp: int) -> None:
        """Parameter protocol and commands addressed to component 191 (or broadcast, for params)."""
        if name == "COMMAND_LONG":
            if msg.target_component == COMPONENT_ID:
                self._send(
                    command_ack_to_wire(
                        msg.command, mavlink.MAV_RESULT_UNSUPPORTED, target_system=src_sys, target_component=src_comp
                    )
                )
            return
        if getattr(msg, "target_component", COMPONENT_ID) not in (COMPONENT_ID, 0):
            return
        self.gcs.handle(msg, name)

    def _on_telemetry(self, msg: Any, name: str, now: float) -> None:
        try:
            decoded = decode_telemetry(msg)
        except (WireValueError, ValueError):
            self.codec.count_drop(DropReason.INVALID_VALUE)
            self.dropped += 1
            return
        if self._lockstep:
            if name in IMU_MESSAGES and name != "SCALED_IMU":
                return  # lockstep sets are ATTITUDE + GLOBAL_POSITION_INT + SCALED_IMU
            # a duplicate or a late, reordered copy of a set already acted on is never ticked twice
            st = self.triplets.offer(name, decoded)
            if st is not None:
                self._tick_lockstep(st)
            return
        self._on_sample(msg, decoded, now)

    def _on_vehicle_param(self, msg: Any) -> None:
        """The autopilot's roll and pitch limits (ArduPlane), when it answers the reads at link-up."""
        pid = msg.param_id.decode(errors="replace") if isinstance(msg.param_id, bytes) else str(msg.param_id)
        pid = pid.rstrip("\x00")
        if pid not in LIMIT_PARAMS or not math.isfinite(msg.param_value) or self.profile is None:
            return
        which, scale = LIMIT_PARAMS[pid]
        self._limits[which] = math.radians(float(msg.param_value) * scale)
        self.profile.set_limits(self._limits.get("roll"), self._limits.get("pitch_min"), self._limits.get("pitch_max"))
        _log.info("autopilot limit %s = %g", pid, msg.param_value)
        lim = self.config.limits.roll_max_deg
        if which == "roll" and math.degrees(self._limits["roll"]) < lim - 1e-6:
            self._status(
                4, f"FCB: autopilot roll limit {math.degrees(self._limits['roll']):.0f} < {lim:g} deg", key="roll_limit"
            )

    def _on_link_ready(self) -> None:
        """Link up (or back) with a known profile: ask for the streams and, for ArduPlane, the limits."""
        if self.profile is None or self._lockstep:
            return  # lockstep with fcbridge's simulator: its telemetry follows the exchange
        ap = self.config.autopilot
        rate = ap.telemetry_rate_hz
        wanted = {
            mavlink.MAVLINK_MSG_ID_ATTITUDE: rate,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: rate,
            self.profile.imu_message_id: rate,
        }
        if self.streams is None:
            self.streams = StreamSetup(wanted, ap.min_telemetry_rate_hz)
        ts, tc = self._target_ids()
        self._send_list(self.streams.start(self._now, ts, tc))
        for pid in getattr(self.profile, "limit_params", ()):
            self._send(mavlink.MAVLink_param_request_read_message(ts, tc, pid.encode(), -1))

    # -- lockstep ticks -------------------------------------------------------------------------------
    def _tick_lockstep(self, st: TripletSet) -> None:
        if self._done():
            return  # the scenario is flown: record exactly duration / dt ticks
        boot_ms, att, pos, imu = st.time_boot_ms, st.attitude, st.position, st.imu
        eng = self.engagement
        engaged = eng is not None and eng.engaged
        # time relative to the hand-over: dt = (t_k − t_{k−1}) must round identically in every run
        t0_ms = self._engaged_boot_ms if self._engaged_boot_ms is not None else boot_ms
        if boot_ms < t0_ms:  # the vehicle rebooted: its clock starts again, and so does the scenario
            self._engaged_boot_ms, t0_ms = None, boot_ms
            self._active = False
        meas = measurement_from_velocity(
            (boot_ms - t0_ms) / 1000.0, pos.v_north_m_s, pos.v_east_m_s, pos.v_down_m_s, att.roll_rad, imu.load_factor
        )
        est = self.estimator.update(meas) if self._active and engaged else None
        u_meas = np.array([att.roll_rad, imu.load_factor])
        if not engaged:
            self._track_measured(u_meas)
            u, gamma = self.controller.command, pos.flight_path_rad
            self._send_target(boot_ms, u, att, gamma)
            return
        if not self._active:
            # restart the estimator at the hand-over: its pre-arm history depends on wall-clock
            # timing, and a lockstep run must be reproducible from its seed
            try:
                est = self.estimator.reset(meas)
            except ValueError:
                return
            first = self._engaged_boot_ms is None
            if first:
                self._engaged_boot_ms = boot_ms
            self._engage_now(first, u_meas, att, pos)
            self._last_tick_ms = None
        if est is None or not est.valid:
            self.invalid_estimates += 1
            self._status(4, "FCB: no valid estimate: no target sent", key="estimate")
            return  # stale estimate: send nothing, the vehicle's target timeout takes over
        dt = self.config.scenario.dt_s
        if self._last_tick_ms is not None and 0.5 * dt <= (boot_ms - self._last_tick_ms) / 1000.0 <= 2.0 * dt:
            dt = (boot_ms - self._last_tick_ms) / 1000.0  # real time: the period actually elapsed
        self._last_tick_ms = boot_ms
        t = (boot_ms - self._engaged_boot_ms) / 1000.0  # type: ignore[operator]
        self._control(boot_ms, t, est, dt, att, pos)

    def _track_measured(self, u_meas: np.ndarray) -> None:
        """Not engaged: track the measured input until the vehicle hands over (again); no integrator
        runs meanwhile, so nothing winds up during a link loss."""
        if self._active:
            mode = "GUIDED" if self.profile is None else self.profile.engaged_mode_name
            self._status(4, f"FCB: vehicle not in {mode}/armed: controller holding")
        self._active = False
        self.controller.reset(u_meas)

    def _engage_now(self, first: bool, u_meas: np.ndarray, att: AttitudeTelemetry, pos: PositionTelemetry) -> None:
        if first:
            self.engaged_at_s = self._now
        self._active = True
        self.controller.reset(u_meas)
        if self.profile is not None:
            self.profile.reset(att.pitch_rad, pos.flight_path_rad)
        self._status(6, "FCB: engaged, controller running" if first else "FCB: re-engaged, resuming bumpless")

    def _control(
        self, boot_ms: int, t: float, est: Any, dt: float, att: AttitudeTelemetry, pos: PositionTelemetry
    ) -> None:
        """One controller tick on the estimate, its target on the wire, its row in the record."""
        tk = self.controller.tick(est.state, est.rate, dt)
        if not tk.ok:
            self.hold_ticks += 1
        if tk.source != self._last_source and is_fallback(tk.source):
            self._status(4, f"FCB: fallback engaged ({tk.source}, {tk.status})"[:50], key="fallback")
        self._last_source = tk.source
        cert = certificate_state(tk, self.controller.region is not None)
        if cert != self._last_cert:
            self._last_cert = cert
            # the kinematic model's certificate; what is flown is always K + ΔK, certified or not
            self._status(*certificate_statustext(cert), key="certificate")
        self._send_target(boot_ms, tk.u, att, pos.flight_path_rad, dt)
        self.finish_tick()  # a row still pending (the driver did not call finish_tick) keeps its order
        self._pending_row = (t, est.state, tk, self.controller.reference.copy(), pos.course_rad, pos.flight_path_rad)
        if self._now - self._last_report >= 1.0 / self.options.telemetry_report_hz:
            self._last_report = self._now
            for nm, val in (
                ("TAU", tk.tau),
                ("DK_NORM", float(np.linalg.norm(tk.delta_k))),
                ("SOLVE_MS", 1e3 * tk.solve_time_s),
                ("KP11", float(self.controller.gains.K[0, 0])),
            ):
                if math.isfinite(val):
                    self._send(named_value_float_to_wire(NamedValueFloat(boot_ms, nm, float(val))))

    # -- latest-sample telemetry ----------------------------------------------------------------------
    def _on_sample(self, msg: Any, decoded: Any, now: float) -> None:
        cs = self.boot_clock.map(int(decoded.time_boot_ms), now)
        if cs.rebooted:
            self._on_reboot()
        if self.streams is not None:
            self.streams.on_message(int(msg.get_msgId()), now)
        if not self.samples.offer(decoded, cs.time_s):
            return  # older than the one kept (reordered): the estimator never goes back in time
        if isinstance(decoded, PositionTelemetry) and self._active and self.samples.attitude is not None:
            self.estimator.update(self._measurement(cs.time_s))

    def _measurement(self, time_s: float) -> Any:
        pos, att = self.samples.position, self.samples.attitude
        assert pos is not None and att is not None
        return measurement_from_velocity(
            time_s, pos.v_north_m_s, pos.v_east_m_s, pos.v_down_m_s, att.roll_rad, self.samples.load_factor
        )

    def _on_reboot(self) -> None:
        self.reboots += 1
        self.samples.clear()
        self._active = False
        self._status(4, "FCB: autopilot rebooted: streams requested again")
        if self.streams is not None:
            self._send_list(self.streams.start(self._now, *self._target_ids()))

    def _tick_latest(self, now: float) -> None:
        """One control tick at ``now`` on the daemon's clock (asynchronous telemetry)."""
        att, pos = self.samples.attitude, self.samples.position
        if att is None or pos is None or self._done():
            return
        eng = self.engagement
        engaged = eng is not None and eng.engaged
        stale = self.samples.stale(now, self.config.autopilot.stale_after_s)
        if stale is not None:
            if engaged or self._active:
                self.stale_holds += 1
                self._status(4, f"FCB: {stale} stale: holding", key="stale")
            # resume from the measurement once fresh again (bumpless, like a re-engagement)
            self._active = False
            return
        u_meas = np.array([att.roll_rad, self.samples.load_factor])
        boot_ms = self.boot_clock.to_boot_ms(now)
        dt = self.config.scenario.dt_s
        if not engaged or (not self._active and not self._fresh_since_engaged()):
            self._track_measured(u_meas)
            self._send_target(boot_ms, self.controller.command, att, pos.flight_path_rad, dt)
            return
        if not self._active:
            try:
                self.estimator.reset(self._measurement(self.samples.position_s))
            except ValueError:
                return
            self._engage_now(self.engaged_at_s is None, u_meas, att, pos)
            self._last_tick_s = None
        est = self.estimator.predict_to(now, u_meas)
        if not est.valid:
            self.invalid_estimates += 1
            self._status(4, "FCB: no valid estimate: no target sent", key="estimate")
            return
        if self._last_tick_s is not None and 0.5 * dt <= now - self._last_tick_s <= 2.0 * dt:
            dt = now - self._last_tick_s  # the period actually elapsed on the daemon's clock
        self._last_tick_s = now
        self._control(boot_ms, now - float(self.engaged_at_s), est, dt, att, pos)  # type: ignore[arg-type]

    def _fresh_since_engaged(self) -> bool:
        """Attitude, velocity (and IMU, if it comes) all sampled after the vehicle became armed and in mode:
        an arming can move what the vehicle reports (a simulator starts its scenario there), and
        engaging on a sample from before it would start the controller from a state that is gone."""
        smp = self.samples
        times = [smp.attitude_s, smp.position_s] + ([smp.imu_s] if smp.imu is not None else [])
        return min(times) > self._engaged_since_s

    # -- periodic work --------------------------------------------------------------------------------
    def next_wakeup(self, now: float) -> float:
        """The latest daemon-clock time the loop should call poll() again."""
        t = now + 0.05
        if self._next_tick_s is not None:
            t = min(t, self._next_tick_s)
        return t

    def poll(self, now: float) -> int | None:
        """Periodic work; returns an exit code when the session is over (0 done, 3 no vehicle, 4 lost)."""
        self._now = now
        if self._start is None:
            self._start = now
        self._heartbeat(now)
        waited_since = self._start if self._lost_at is None else self._lost_at
        if not self._link_up and now - waited_since > self.options.heartbeat_wait_s:
            _log.error(
                "no MAVLink traffic from vehicle %s within %.1f s",
                self.options.connect_url,
                self.options.heartbeat_wait_s,
            )
            return 3
        if self._link_up and now - self._last_rx > self.options.link_timeout_s:
            self._link_up, self._lost_at = False, now
            self.link_losses += 1
            if self.engagement is not None:
                self.engagement.on_link_lost()
            _log.warning("link to vehicle lost (%.1f s without a message)", self.options.link_timeout_s)
            if self.engaged_at_s is not None and self.options.duration_s > 0:
                return 0 if self._done() else 4
        if self.profile is None and self._detect_since is not None and now - self._detect_since > _DETECT_S:
            self._set_profile("ardupilot")
        if self._link_up and self.engagement is not None:
            self._send_list(self.engagement.requests(now, *self._target_ids()))
        if self.streams is not None and self._link_up:
            self._send_list(self.streams.poll(now, *self._target_ids()))
            for w in self.streams.take_warnings():
                _log.warning("%s", w)
                self._status(4, w)
        if not self._lockstep and self.profile is not None:
            self._run_ticks(now)
        if self._done():
            return 0
        return None

    def _run_ticks(self, now: float) -> None:
        dt = self.config.scenario.dt_s
        if self._next_tick_s is None:
            self._next_tick_s = now
        if now >= self._next_tick_s:
            if self._link_up:
                self._tick_latest(now)
            # a late loop skips missed ticks instead of bunching them
            self._next_tick_s = max(self._next_tick_s + dt, now + 0.5 * dt)

    def _done(self) -> bool:
        """The scenario is flown: duration / dt ticks recorded, or (real time, where a tick can be lost
        to a dropped datagram) the vehicle's clock has covered the duration since engagement."""
        d = self.options.duration_s
        if d <= 0:
            return False
        n = round(d / self.config.scenario.dt_s)
        if self._record.count + (self._pending_row is not None) >= n:
            return True
        if not self._lockstep:
            return self.engaged_at_s is not None and self._now - self.engaged_at_s >= d
        e, last = self._engaged_boot_ms, self.triplets.last_set_ms
        return e is not None and last is not None and last - e >= round(1000 * d)

    def shutdown(self) -> None:
        """Queue the goodbye: the exit mode (real autopilots; never a disarm) and a STATUSTEXT."""
        self.finish_tick()
        if self._exit_done:
            return
        self._exit_done = True
        eng = self.engagement
        if (
            eng is not None
            and self.profile is not None
            and self.profile.name != "fcbridge"
            and self.engaged_at_s is not None
        ):
            req = eng.exit_request(*self._target_ids())
            if req is not None:
                cmd, mode = req
                self._send(cmd)
                self._status(5, f"FCB: stopping: vehicle set to {mode}")
        self._send(statustext_to_wire(4, "FCB: controller stopping"))
