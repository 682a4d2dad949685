"""A scripted ArduPlane- or PX4-like MAVLink peer and a fake-clock session that drives a DaemonCore against it, without sockets.

The peer is deliberately not fcbridge's simulator: every message is stamped when it is sent, on its own
jittered schedule; streams start at a low default rate (4 Hz) until SET_MESSAGE_INTERVAL or
REQUEST_DATA_STREAM asks for more; SET_ATTITUDE_TARGET is taken as forced roll and pitch angles for 3 s
(ArduPlane GUIDED) or as attitude + thrust in OFFBOARD (PX4). Its aircraft: the paper's point-mass
kinematics with the load factor made by incidence (n_z = (θ − γ)/α₀) and first-order roll and pitch
attitude loops, so a load-factor command has to go through the daemon's pitch outer loop.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.daemon.phase import ExitReason
from fcbridge.link.framing import MavCodec
from fcbridge.link.geometry import euler_from_quaternion
from fcbridge.link.params import Int32Encoding, int32_to_wire

__all__ = ["PeerConfig", "ScriptedAutopilot", "Session", "run_session"]

G = 9.81
_ATT, _GPI = mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
_GROUPS = {
    mavlink.MAV_DATA_STREAM_EXTRA1: (_ATT,),
    mavlink.MAV_DATA_STREAM_POSITION: (_GPI,),
    mavlink.MAV_DATA_STREAM_RAW_SENSORS: (
        mavlink.MAVLINK_MSG_ID_RAW_IMU,
        mavlink.MAVLINK_MSG_ID_SCALED_IMU,
        mavlink.MAVLINK_MSG_ID_HIGHRES_IMU,
    ),
}


@dataclass
class PeerConfig:
    """What kind of autopilot the peer plays and how badly its link behaves."""

    autopilot: str = "ardupilot"  # or "px4"
    system_id: int = 1
    component_id: int = 1
    default_rate_hz: float = 4.0
    refuse_set_message_interval: bool = False
    ignore_rate_requests: bool = False
    telemetry_loss: float = 0.0
    jitter_s: float = 0.004
    latency_s: tuple[float, float] = (0.001, 0.015)
    boot_ms0: int = 123_456
    airspeed_m_s: float = 25.0
    course0_deg: float = 60.0
    flight_path0_deg: float = 8.0
    roll0_deg: float = 20.0
    incidence0_rad: float = 0.06
    attitude_time_constant_s: float = 0.4
    roll_limit_cd: int = 4500
    seed: int = 1
    initial_mode: int = 5  # FBWA (ArduPlane) / 0x30000 POSCTL (PX4)
    armed: bool = True
    # like our simulated vehicle: attitude reported level (φ = θ = 0) until armed, when the scenario starts
    parked_until_armed: bool = False
    # more parameters it answers PARAM_REQUEST_READ for (name → value: an int as INT32), beside LIM_ROLL_CD
    params: dict[str, float] = field(default_factory=lambda: {"FENCE_ACTION": 0.0})
    # PX4: EXTENDED_SYS_STATE with each HEARTBEAT, in the air unless ``landed`` (a plane still on the ground)
    landed: bool = False


@dataclass
class _Stream:
    interval_s: float
    next_s: float


@dataclass
class ScriptedAutopilot:
    """The peer: ``receive(data, now)`` takes the daemon's datagrams; ``step(now)`` returns (deliver_at, bytes)."""

    MAX_STEP_S = 0.005  # the aircraft's largest integration step (a class constant, not a field)

    cfg: PeerConfig
    codec: MavCodec = field(init=False)
    rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        c = self.cfg
        self.codec = MavCodec(c.system_id, c.component_id)
        self.rng = np.random.default_rng(c.seed)
        self.chi, self.gamma = math.radians(c.course0_deg), math.radians(c.flight_path0_deg)
        self.phi = math.radians(c.roll0_deg)
        self.theta = self.gamma + c.incidence0_rad / math.cos(self.phi)
        self.armed = c.armed
        self.mode = c.initial_mode
        self.forced: tuple[float, float, float] | None = None  # (roll, pitch, time)
        self.boot_origin_s: float | None = None  # set at the first step: the session's clock origin
        self.boot_ms0 = c.boot_ms0
        self.t: float | None = None
        self.imu_id = (
            mavlink.MAVLINK_MSG_ID_RAW_IMU if c.autopilot == "ardupilot" else mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
        )
        self.streams: dict[int, _Stream] = {}
        self.next_hb = 0.0  # relative to the first step
        self.log: list[tuple[float, str, Any]] = []  # (time, kind, detail) of what the daemon asked
        self.targets: list[tuple[float, Any]] = []
        self.history: list[tuple[float, float, float]] = []  # (t, χ, γ)
        self.offboard_refused = 0
        self.silent = False  # the link is cut both ways (a radio out of range)

    # -- modes -------------------------------------------------------------------------------------
    @property
    def engaged_mode(self) -> int:
        return 15 if self.cfg.autopilot == "ardupilot" else 6 << 16

    @property
    def engaged(self) -> bool:
        return self.armed and self.mode == self.engaged_mode

    def reset_streams(self, now: float) -> None:
        iv = 1.0 / self.cfg.default_rate_hz
        self.streams = {m: _Stream(iv, now + float(self.rng.uniform(0, iv))) for m in (_ATT, _GPI, self.imu_id)}

    def reboot(self, now: float) -> None:
        """time_boot_ms starts again from 0; streams back to their defaults."""
        self.boot_origin_s, self.boot_ms0 = now, 0
        self.reset_streams(now)
        self.log.append((now, "reboot", None))

    def boot_ms(self, now: float) -> int:
        return int(self.boot_ms0 + (now - (self.boot_origin_s or 0.0)) * 1000.0) % (1 << 32)

    # -- input ----------------------------------------------------------------------------------------
    def receive(self, data: bytes, now: float) -> list[tuple[float, bytes]]:
        out: list[Any] = []
        if self.silent:
            return []
        for m in self.codec.decode(data):
            kind = m.get_type()
            if getattr(m, "target_system", 0) not in (0, self.cfg.system_id):
                continue  # a shared link: addressed to another vehicle
            if kind == "COMMAND_LONG":
                out += self._command(m, now)
            elif kind == "REQUEST_DATA_STREAM":
                self.log.append((now, "request_data_stream", (m.req_stream_id, m.req_message_rate)))
                if not self.cfg.ignore_rate_requests and m.req_message_rate > 0:
                    for mid in _GROUPS.get(m.req_stream_id, ()):
                        if mid in self.streams:
                            self.streams[mid].interval_s = 1.0 / m.req_message_rate
            elif kind == "SET_ATTITUDE_TARGET":
                self.targets.append((now, m))
                if self.engaged or (self.cfg.autopilot == "px4" and self.armed):
                    roll, pitch, _ = euler_from_quaternion(m.q)
                    self.forced = (roll, pitch, now)
            elif kind == "PARAM_REQUEST_READ":
                pid = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode().rstrip("\x00")
                self.log.append((now, "param_read", pid))
                if pid in self.cfg.params:
                    out.append(self._param_value(pid, self.cfg.params[pid]))
                if pid == "LIM_ROLL_CD":
                    out.append(
                        mavlink.MAVLink_param_value_message(
                            pid.encode(), float(self.cfg.roll_limit_cd), mavlink.MAV_PARAM_TYPE_INT16, 1, 0
                        )
                    )
        return [(now + self._latency(), self.codec.encode(m)) for m in out]

    def _param_value(self, name: str, value: float) -> Any:
        """PARAM_VALUE of a configured parameter: an int as INT32, encoded as this autopilot encodes integers
        (PX4 bytewise, ArduPilot by C cast), a float as REAL32."""
        if isinstance(value, int):
            enc = Int32Encoding.BYTEWISE if self.cfg.autopilot == "px4" else Int32Encoding.C_CAST
            wire, kind = int32_to_wire(value, enc), mavlink.MAV_PARAM_TYPE_INT32
        else:
            wire, kind = float(value), mavlink.MAV_PARAM_TYPE_REAL32
        return mavlink.MAVLink_param_value_message(name.encode(), wire, kind, 1, 0)

    def _command(self, m: Any, now: float) -> list[Any]:
        cmd, res = int(m.command), mavlink.MAV_RESULT_UNSUPPORTED
        self.log.append((now, "command", (cmd, m.param1, m.param2)))
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid, us = int(m.param1), float(m.param2)
            if self.cfg.refuse_set_message_interval or mid not in self.streams:
                res = mavlink.MAV_RESULT_DENIED
            else:
                res = mavlink.MAV_RESULT_ACCEPTED
                if us > 0 and not self.cfg.ignore_rate_requests:
                    self.streams[mid].interval_s = us * 1e-6
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            mode = int(m.param2) if self.cfg.autopilot == "ardupilot" else (int(m.param2) << 16) | (int(m.param3) << 24)
            recent = [t for t, _ in self.targets if now - t < 0.5]
            if self.cfg.autopilot == "px4" and mode == self.engaged_mode and len(recent) < 2:
                res = mavlink.MAV_RESULT_DENIED  # PX4: no OFFBOARD before a setpoint stream
                self.offboard_refused += 1
            else:
                self.mode, res = mode, mavlink.MAV_RESULT_ACCEPTED
        elif cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed, res = bool(m.param1), mavlink.MAV_RESULT_ACCEPTED
        return [mavlink.MAVLink_command_ack_message(cmd, res, 0, 0, 0, 0)]

    def _latency(self) -> float:
        lo, hi = self.cfg.latency_s
        return float(self.rng.uniform(lo, hi))

    # -- the aircraft ---------------------------------------------------------------------------------
    def _advance(self, dt: float) -> None:
        if not self.engaged:
            return  # held as configured until GUIDED / OFFBOARD (the test's initial condition)
        # γ's pole is −g / (α₀ V) ≈ −6.5 /s: explicit Euler is unstable above 2 α₀ V / g ≈ 0.3 s and poor well
        # below it, so a real-time harness starved by a loaded machine advances in steps of at most MAX_STEP_S
        # (a normal 2 ms step stays one step, with the same bits)
        steps = max(1, math.ceil(dt / self.MAX_STEP_S))
        for _ in range(steps):
            self._euler(dt / steps)

    def _euler(self, dt: float) -> None:
        c = self.cfg
        phi_t, theta_t = 0.0, c.incidence0_rad  # navigation: wings level, level flight
        if self.forced is not None and self.t - self.forced[2] < 3.0:
            phi_t, theta_t = self.forced[0], self.forced[1]
        a = dt / c.attitude_time_constant_s
        self.phi += a * (phi_t - self.phi)
        self.theta += a * (theta_t - self.theta)
        nz = (self.theta - self.gamma) / c.incidence0_rad
        V = c.airspeed_m_s
        self.chi += dt * G * math.tan(self.phi) / V
        self.gamma += dt * G * (nz * math.cos(self.phi) - math.cos(self.gamma)) / V
        self.chi = math.atan2(math.sin(self.chi), math.cos(self.chi))

    @property
    def load_factor(self) -> float:
        return (self.theta - self.gamma) / self.cfg.incidence0_rad

    def _message(self, mid: int, now: float) -> Any:
        ms = self.boot_ms(now)
        if mid == _ATT:
            if self.cfg.parked_until_armed and not self.armed:
                return mavlink.MAVLink_attitude_message(ms, 0.0, 0.0, self.chi, 0, 0, 0)
            return mavlink.MAVLink_attitude_message(ms, self.phi, self.theta, self.chi, 0, 0, 0)
        if mid == _GPI:
            V = self.cfg.airspeed_m_s
            vn = V * math.cos(self.gamma) * math.cos(self.chi)
            ve = V * math.cos(self.gamma) * math.sin(self.chi)
            vd = -V * math.sin(self.gamma)
            return mavlink.MAVLink_global_position_int_message(
                ms,
                473977000,
                85455000,
                500000,
                100000,
                round(vn * 100),
                round(ve * 100),
                round(vd * 100),
                int(math.degrees(self.chi) % 360 * 100),
            )
        nz = self.load_factor
        us = self.boot_ms0 * 1000 + int((now - (self.boot_origin_s or 0.0)) * 1e6)
        if mid == mavlink.MAVLINK_MSG_ID_RAW_IMU:
            return mavlink.MAVLink_raw_imu_message(us, 0, 0, round(-nz * 1000), 0, 0, 0, 0, 0, 0)
        return mavlink.MAVLink_highres_imu_message(us, 0.0, 0.0, -nz * 9.80665, 0, 0, 0, 0, 0, 0, 1013.0, 0, 0, 20.0, 0)

    def step(self, now: float) -> list[tuple[float, bytes]]:
        """Advance the aircraft to ``now`` and emit what is due, each with its delivery time."""
        out: list[tuple[float, bytes]] = []
        if self.t is None:
            self.t, self.boot_origin_s, self.next_hb = now, now, now + self.next_hb
            self.reset_streams(now)
        self._advance(now - self.t)
        self.t = now
        self.history.append((now, self.chi, self.gamma))
        if self.silent:
            return out
        if now >= self.next_hb:
            self.next_hb = now + 1.0
            ap = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA if self.cfg.autopilot == "ardupilot" else mavlink.MAV_AUTOPILOT_PX4
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            hb = mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_FIXED_WING, ap, base, self.mode, mavlink.MAV_STATE_ACTIVE, 3
            )
            out.append((now + self._latency(), self.codec.encode(hb)))
            if self.cfg.autopilot == "px4":
                landed = mavlink.MAV_LANDED_STATE_ON_GROUND if self.cfg.landed else mavlink.MAV_LANDED_STATE_IN_AIR
                ess = mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)
                out.append((now + self._latency(), self.codec.encode(ess)))
        for mid, s in self.streams.items():
            if now < s.next_s:
                continue
            s.next_s = now + s.interval_s + float(self.rng.uniform(-self.cfg.jitter_s, self.cfg.jitter_s))
            if self.rng.random() < self.cfg.telemetry_loss:
                continue
            out.append((now + self._latency(), self.codec.encode(self._message(mid, now))))
        return out


@dataclass
class Session:
    """What a run of `run_session` left behind, for the assertions."""

    peer: ScriptedAutopilot
    core: Any
    texts: list[tuple[float, str]]
    exit_reason: ExitReason | None
    daemon_frames: list[tuple[float, Any]]


def run_session(
    core: Any,
    peer: ScriptedAutopilot,
    duration_s: float,
    *,
    step_s: float = 0.002,
    t0: float = 1000.0,
    events: dict[float, Any] | None = None,
    others: tuple[Any, ...] = (),
) -> Session:
    """Drive ``core`` and ``peer`` on one fake clock for ``duration_s``; no sockets, no sleeping.

    Frames from the peer reach the core after their latency, in delivery order; the core's datagrams
    reach the peer at once. ``events``: {time since start: callable(peer, now)} (a reboot, a silence).
    ``others``: more peers on the same link (a shared link: a ground station, another vehicle); each
    has ``step(now)`` and ``receive(data, now)`` like the peer and sees every datagram of the core.
    """
    queue: list[tuple[float, int, bytes]] = []
    seq, now, rc = 0, t0, None
    texts: list[tuple[float, str]] = []
    sent: list[tuple[float, Any]] = []
    rx = MavCodec(255, 190)
    pending = sorted((events or {}).items())
    while now < t0 + duration_s:
        while pending and now - t0 >= pending[0][0]:
            pending.pop(0)[1](peer, now)
        for p in (peer, *others):
            for at, data in p.step(now):
                heapq.heappush(queue, (at, seq, data))
                seq += 1
        while queue and queue[0][0] <= now:
            core.receive(heapq.heappop(queue)[2], now)
        rc = core.poll(now)
        for frames in core.take_outgoing():
            data = b"".join(frames)
            for m in rx.decode(data):
                sent.append((now, m))
                if m.get_type() == "STATUSTEXT":
                    texts.append((now, m.text))
            for p in (peer, *others):
                for at, reply in p.receive(data, now):
                    heapq.heappush(queue, (at, seq, reply))
                    seq += 1
        if rc is not None:
            break
        now += step_s
    return Session(peer, core, texts, rc, sent)
