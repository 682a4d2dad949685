"""Tests for sim.vehicle: the core driven synchronously, and the real vehicle process over loopback UDP.

The process tests talk to ``python -m sim.serve`` with pymavlink's mavutil (an independent client)
and, once, with the real MAVProxy as docs/design.md §7 describes.
"""

from __future__ import annotations

import json
import math
import socket
import threading
import time
from typing import Any

import numpy as np
import pytest

from fcbridge.config import ConfigError
from fcbridge.link.constants import PlaneMode
from fcbridge.link.framing import MavCodec
from fcbridge.link.messages.housekeeping import NamedValueFloat, named_value_float_to_wire
from fcbridge.link.messages.targets import attitude_target_to_wire
from fcbridge.link.messages.telemetry import global_position_from_wire
from fcbridge.link.tlog import read_tlog
from sim.plants.kinematic import KinematicAircraft, KinematicAircraftConfig
from sim.vehicle.config import VehicleConfig
from sim.vehicle.core import VehicleCore
from sim.vehicle.links import Link, StreamRates
from support.mavlink import ack, companion_client, drain, gcs_client, q_roll, wait_msg
from support.mavproxy import MAVPROXY, mavproxy, quit_mavproxy, until_shown
from support.processes import ServeProc as Vehicle
from support.processes import wait_until

# -------------------------------------------------------------------------------- core, in process


class Harness:
    """A VehicleCore with a GCS codec and a daemon codec, and explicit clocks."""

    def __init__(self, **cfg: Any) -> None:
        cfg.setdefault("companion_url", "udpin:127.0.0.1:0")
        cfg.setdefault("gcs_url", "udpout:127.0.0.1:9")
        self.config = VehicleConfig(**cfg)
        self.aircraft = KinematicAircraft(KinematicAircraftConfig())
        self.core = VehicleCore(self.config, self.aircraft, wall_clock_unix=lambda: 1_700_000_000.0)
        self.gcs = MavCodec(255, 190)
        self.daemon = MavCodec(1, 191)
        self.rx = {Link.GCS: MavCodec(255, 190), Link.COMPANION: MavCodec(1, 191)}
        self.boot_s = 0.0
        self.wall_s = 100.0

    def decode(self, out) -> list[tuple[Link, Any]]:
        return [(o.link, m) for o in out for m in self.rx[o.link].decode(o.frame)]

    def send(self, link: Link, msg) -> list[tuple[Link, Any]]:
        codec = self.gcs if link is Link.GCS else self.daemon
        return self.decode(self.core.receive(link, codec.encode(msg), boot_s=self.boot_s, wall_s=self.wall_s))

    def command(self, link: Link, cmd: int, *params: float, target=(1, 1)):
        p = list(params) + [0.0] * (7 - len(params))
        codec = self.gcs if link is Link.GCS else self.daemon
        return self.send(link, codec.mav.command_long_encode(target[0], target[1], cmd, 0, *p))

    def service(self) -> list[tuple[Link, Any]]:
        return self.decode(self.core.service(boot_s=self.boot_s, wall_s=self.wall_s))

    def engage(self) -> None:
        self.command(Link.GCS, 400, 1)
        self.command(Link.GCS, 176, 1, 15)
        assert self.core.engaged

    def target(self, t_ms: int, roll: float, nz: float, gamma: float | None = None):
        g = self.core.reported_flight_path_rad if gamma is None else gamma
        return attitude_target_to_wire(
            time_boot_ms=t_ms,
            roll_rad=roll,
            pitch_rad=0.0,
            yaw_rad=0.0,
            load_factor=nz,
            flight_path_rad=g,
            airspeed_m_s=25.0,
        )


def types(msgs, link=None) -> list[str]:
    return [m.get_type() for lk, m in msgs if link is None or lk is link]


def texts(msgs) -> list[str]:
    return [m.text for _, m in msgs if m.get_type() == "STATUSTEXT"]


def test_core_heartbeat_reports_type_autopilot_and_mode_flags():
    h = Harness()
    hb = [m for _, m in h.service() if m.get_type() == "HEARTBEAT"][0]
    assert (hb.type, hb.autopilot, hb.custom_mode) == (1, 3, 0)  # FIXED_WING, ARDUPILOTMEGA, MANUAL
    assert hb.base_mode & 1 and not hb.base_mode & 128
    h.engage()
    h.wall_s += 1.0
    hb = [m for _, m in h.service() if m.get_type() == "HEARTBEAT"][0]
    assert hb.custom_mode == 15 and hb.base_mode & (1 | 8 | 16 | 128) == (1 | 8 | 16 | 128)


def test_core_target_ignored_when_not_guided_with_rate_limited_statustext():
    h = Harness()
    out = h.send(Link.COMPANION, h.target(0, 0.3, 1.0))
    assert texts(out) == ["Target ignored: not armed", "Target ignored: not armed"]  # both links
    assert texts(h.send(Link.COMPANION, h.target(0, 0.3, 1.0))) == []  # rate-limited
    h.command(Link.GCS, 400, 1)
    h.wall_s += 2.0
    assert "Target ignored: mode MANUAL, not GUIDED" in texts(h.send(Link.COMPANION, h.target(0, 0.3, 1.0)))
    c = h.core.counters()
    assert c.targets_ignored == 3 and c.targets_accepted == 0
    assert h.core.current_command().roll_rad == 0.0


def test_core_target_accepted_clipped_and_exact_nz_preferred():
    h = Harness()
    h.engage()
    h.send(Link.COMPANION, h.target(10, 2.0, 5.0))
    cmd = h.core.current_command()
    assert cmd.roll_rad == pytest.approx(math.radians(60.0)) and cmd.load_factor == pytest.approx(3.0)
    assert h.core.counters().targets_clipped == 1
    h.send(Link.COMPANION, named_value_float_to_wire(NamedValueFloat(20, "NZ_TGT", 1.23456789)))
    h.send(Link.COMPANION, h.target(20, -0.2, 1.2345, gamma=0.3))  # wrong γ: pitch-rate inversion is off
    assert h.core.current_command().load_factor == pytest.approx(1.23456789, abs=1e-6)
    h.send(Link.COMPANION, h.target(30, -0.2, 1.4))  # no NZ_TGT for t=30: inverted from the pitch rate
    assert h.core.current_command().load_factor == pytest.approx(1.4, abs=1e-5)


def test_core_attitude_target_echo_only_for_accepted_targets():
    h = Harness(gcs_rates=StreamRates(extra3_hz=10))

    def echoes() -> list[Any]:
        out = []
        for _ in range(200):
            out += [m for _, m in h.service() if m.get_type() == "ATTITUDE_TARGET"]
            h.wall_s += 0.001
        return out

    assert echoes() == []
    h.engage()
    assert echoes() == []  # engaged, but nothing accepted yet
    h.boot_s = 0.2
    h.send(Link.COMPANION, h.target(200, 0.3, 1.1))
    got = echoes()
    assert got and {m.time_boot_ms for m in got} == {200}
    assert math.atan2(2 * got[0].q[0] * got[0].q[1], 1 - 2 * got[0].q[1] ** 2) == pytest.approx(0.3, abs=1e-6)
    h.command(Link.GCS, 176, 1, 5)  # FBWA: no held target any more
    assert echoes() == []


def test_core_named_values_to_gcs_are_rate_limited_per_name():
    h = Harness(gcs_named_value_max_hz=10.0)
    fwd = 0
    for i in range(100):  # 100 Hz for 1 s
        h.wall_s += 0.01
        out = h.send(Link.COMPANION, named_value_float_to_wire(NamedValueFloat(i * 10, "NZ_TGT", 1.0)))
        fwd += types(out, Link.GCS).count("NAMED_VALUE_FLOAT")
        out = h.send(Link.COMPANION, h.daemon.mav.statustext_encode(6, b"tick"))
        assert types(out, Link.GCS) == ["STATUSTEXT"]  # never capped
    assert 9 <= fwd <= 11 and h.core.counters().forward_rate_limited == 100 - fwd


def test_core_per_axis_timeout_falls_back_to_wings_level_with_statustext():
    h = Harness(target_timeout_s=0.5)
    h.engage()
    h.boot_s = 1.0
    h.send(Link.COMPANION, h.target(1000, 0.4, 1.3))
    roll_only = h.target(1300, 0.4, 1.3)
    roll_only.type_mask = 5 | 2  # pitch rate ignored: the n_z axis is not refreshed
    h.boot_s = 1.3
    h.send(Link.COMPANION, roll_only)
    h.boot_s = 1.6
    out = h.service()
    assert texts(out).count("Nz target timeout: holding path") == 2
    cmd = h.core.current_command()
    assert cmd.roll_rad == pytest.approx(0.4, abs=1e-6)
    assert cmd.load_factor == pytest.approx(math.cos(h.aircraft.state().flight_path_rad))
    h.boot_s = 1.9
    assert "Roll target timeout: wings level" in texts(h.service())
    assert h.core.current_command().roll_rad == 0.0
    assert h.core.counters().target_timeouts == 2


def test_core_routing_between_links():
    h = Harness()
    hb = h.daemon.mav.heartbeat_encode(18, 8, 0, 0, 4)
    out = h.send(Link.COMPANION, hb)
    assert types(out, Link.GCS) == ["HEARTBEAT"] and out[0][1].get_srcComponent() == 191
    out = h.send(Link.COMPANION, h.target(0, 0.0, 1.0))
    assert "SET_ATTITUDE_TARGET" not in types(out, Link.GCS)
    out = h.send(Link.GCS, h.gcs.mav.param_request_list_encode(1, 191))
    assert types(out) == ["PARAM_REQUEST_LIST"] and out[0][0] is Link.COMPANION
    out = h.send(Link.GCS, h.gcs.mav.param_request_list_encode(1, 0))  # broadcast: both answer
    assert types(out, Link.COMPANION) == ["PARAM_REQUEST_LIST"] and "PARAM_VALUE" in types(out, Link.GCS)
    out = h.command(Link.GCS, 400, 1, target=(1, 191))
    assert types(out) == ["COMMAND_LONG"] and not h.core.armed
    out = h.command(Link.GCS, 400, 1, target=(3, 1))
    assert out == [] and h.core.counters().wrong_target == 1
    ack = h.daemon.mav.command_ack_encode(400, 0, 0, 0, 255, 190)
    assert types(h.send(Link.COMPANION, ack), Link.GCS) == ["COMMAND_ACK"]
    assert h.core.counters().wrong_target == 1


def test_core_commands_answered():
    h = Harness()
    assert [m.result for _, m in h.command(Link.GCS, 31010) if m.get_type() == "COMMAND_ACK"] == [3]
    out = h.command(Link.GCS, 512, 148)
    assert types(out) == ["COMMAND_ACK", "AUTOPILOT_VERSION"] and out[1][1].capabilities & 8192
    assert types(h.command(Link.GCS, 410)) == ["COMMAND_ACK", "HOME_POSITION"]
    assert [m.result for _, m in h.command(Link.GCS, 512, 9999)] == [2]  # DENIED
    assert [m.result for _, m in h.command(Link.GCS, 176, 1, 99)] == [2]
    assert [m.result for _, m in h.command(Link.GCS, 400, math.nan)] == [2]
    out = h.send(Link.GCS, h.gcs.mav.set_mode_encode(1, 1, 5))
    assert h.core.mode is PlaneMode.FBWA and [m.command for _, m in out if m.get_type() == "COMMAND_ACK"] == [11]
    out = h.send(Link.GCS, h.gcs.mav.mission_request_list_encode(1, 1, 0))
    assert [(m.count, m.target_system) for _, m in out] == [(0, 255)]


def test_core_set_message_interval_and_request_data_stream():
    h = Harness(gcs_rates=StreamRates(extra1_hz=10))

    def count(msg_type: str, seconds: float) -> int:
        n, t_end = 0, h.wall_s + seconds
        while h.wall_s < t_end - 1e-9:
            n += types(h.service(), Link.GCS).count(msg_type)
            h.wall_s += 0.001
        return n

    h.service()
    assert abs(count("ATTITUDE", 1.0) - 10) <= 1
    h.command(Link.GCS, 511, 30, 20000)  # ATTITUDE every 20 ms
    assert abs(count("ATTITUDE", 1.0) - 50) <= 1
    h.command(Link.GCS, 511, 30, -1)
    assert count("ATTITUDE", 0.5) == 0
    h.send(Link.GCS, h.gcs.mav.request_data_stream_encode(1, 1, 10, 4, 1))  # EXTRA1 at 4 Hz
    assert abs(count("ATTITUDE", 1.0) - 4) <= 1
    out = h.command(Link.GCS, 510, 30)
    assert [m.interval_us for _, m in out if m.get_type() == "MESSAGE_INTERVAL"] == [250000]


def test_core_stream_rate_parameter_applies():
    h = Harness()
    out = h.send(Link.GCS, h.gcs.mav.param_set_encode(1, 1, b"SR0_EXTRA1", 2.0, 6))
    assert [m.param_value for lk, m in out if lk is Link.GCS and m.get_type() == "PARAM_VALUE"] == [2.0]
    n = 0
    for _ in range(2000):
        n += types(h.service(), Link.GCS).count("ATTITUDE")
        h.wall_s += 0.001
    assert abs(n - 4) <= 1


def test_core_load_factor_limits_clamp_to_ranges_that_cannot_cross():
    # the NZ_LIM_* ranges are the config's, which keep trim (1 g) strictly between them
    h = Harness()
    out = h.send(Link.GCS, h.gcs.mav.param_set_encode(1, 1, b"NZ_LIM_MAX", 1.0, 9))
    assert {m.param_value for lk, m in out if m.get_type() == "PARAM_VALUE"} == {float(np.float32(1.01))}
    out = h.send(Link.GCS, h.gcs.mav.param_set_encode(1, 1, b"NZ_LIM_MIN", 1.0, 9))
    assert {m.param_value for lk, m in out if m.get_type() == "PARAM_VALUE"} == {float(np.float32(0.99))}
    assert h.core.params.value("NZ_LIM_MIN") < h.core.params.value("NZ_LIM_MAX")


def run_lockstep_in_process(seed: int, steps: int, noise: float) -> tuple[list[bytes], Any]:
    """A synthetic daemon (P on χ and γ) flying the core in lockstep, no sockets."""
    from sim.vehicle.config import NoiseConfig

    h = Harness(lockstep=True, noise=NoiseConfig(seed=seed, attitude_std_rad=noise, velocity_std_m_s=noise))
    h.engage()
    h.core.set_lockstep_active(True)
    t_ms, log = 0, []
    for _ in range(steps):
        out = h.core.begin_lockstep_step(t_ms, wall_s=h.wall_s)
        log.extend(o.frame for o in out)
        msgs = h.decode(out)
        assert [m.time_boot_ms for _, m in msgs] == [t_ms] * 3
        pos = global_position_from_wire([m for _, m in msgs if m.get_type() == "GLOBAL_POSITION_INT"][0])
        roll = float(np.clip(-1.0 * pos.course_rad, -1.0, 1.0))
        nz = float(np.clip(math.cos(pos.flight_path_rad) - 1.0 * pos.flight_path_rad, 0.0, 3.0))
        h.boot_s = t_ms / 1000.0
        h.send(Link.COMPANION, named_value_float_to_wire(NamedValueFloat(t_ms, "NZ_TGT", nz)))
        h.send(Link.COMPANION, h.target(t_ms, roll, nz, gamma=pos.flight_path_rad))
        assert h.core.lockstep_ready
        h.core.step_physics(0.01, boot_s=h.boot_s, wall_s=h.wall_s)
        t_ms += h.config.control_period_ms
        h.core.finish_lockstep_step(t_ms)
    return log, h.aircraft.state()


def test_core_lockstep_is_bit_reproducible_from_its_seed():
    log1, s1 = run_lockstep_in_process(seed=3, steps=150, noise=0.01)
    log2, s2 = run_lockstep_in_process(seed=3, steps=150, noise=0.01)
    log3, s3 = run_lockstep_in_process(seed=4, steps=150, noise=0.01)
    assert log1 == log2 and s1 == s2
    assert log1 != log3
    assert s1.time_s == pytest.approx(1.5)
    assert abs(s1.flight_path_rad) < math.pi / 4  # the synthetic loop is pulling γ down


def test_core_lockstep_ignores_targets_for_other_times():
    h = Harness(lockstep=True)
    h.engage()
    h.core.set_lockstep_active(True)
    h.core.begin_lockstep_step(500, wall_s=h.wall_s)
    h.send(Link.COMPANION, h.target(490, 0.1, 1.0))
    assert not h.core.lockstep_ready and h.core.counters().targets_stale == 1
    h.send(Link.COMPANION, h.target(500, 0.1, 1.0))
    assert h.core.lockstep_ready


def test_core_writes_its_frame_sink_after_the_lockstep_set_in_send_and_receive_order():
    h = Harness(lockstep=True, gcs_url=None)
    sunk: list[bytes] = []
    h.core = VehicleCore(h.config, h.aircraft, wall_clock_unix=lambda: 1_700_000_000.0, frame_sink=sunk.append)
    h.engage()
    h.service()
    before = len(sunk)
    h.core.set_lockstep_active(True)
    out = h.core.begin_lockstep_step(500, wall_s=h.wall_s)
    assert len(sunk) == before  # nothing written before the set is sent
    incoming = [
        h.daemon.encode(named_value_float_to_wire(NamedValueFloat(500, "NZ_TGT", 1.1))),
        h.daemon.encode(h.target(500, 0.1, 1.1, gamma=0.0)),
    ]
    h.core.receive(Link.COMPANION, b"".join(incoming), boot_s=0.5, wall_s=h.wall_s)
    assert h.core.lockstep_ready and len(sunk) == before
    # targets are inverted with the γ of the position just sent (decoded when first needed)
    gpi = [m for lk, m in h.decode(out) if m.get_type() == "GLOBAL_POSITION_INT"][0]
    assert h.core.reported_flight_path_rad == global_position_from_wire(gpi).flight_path_rad
    h.core.step_physics(0.01, boot_s=0.5, wall_s=h.wall_s)
    stream = h.core.service(boot_s=0.51, wall_s=h.wall_s)
    assert sunk[before:] == [o.frame for o in out] + incoming + [o.frame for o in stream]


def _companion_heartbeat(h: Harness) -> list[str]:
    return texts(h.send(Link.COMPANION, h.daemon.mav.heartbeat_encode(18, 8, 0, 0, 4)))


def test_core_companion_link_loss_and_regain():
    h = Harness(companion_timeout_s=1.0)
    h.send(Link.COMPANION, named_value_float_to_wire(NamedValueFloat(0, "TAU", 0.1)))
    h.wall_s += 1.5  # a companion that streams without heartbeats: CMP_TIMEOUT
    assert "Companion link lost" in texts(h.service())
    assert h.core.companion_lost
    assert "Companion link regained" in _companion_heartbeat(h)


def test_a_companion_that_only_heartbeats_is_not_lost_every_second_but_after_three_missed():
    # a released daemon sends its 1 Hz HEARTBEAT and nothing else: with CMP_TIMEOUT 0.8 s the link flapped
    # lost / regained each second, two STATUSTEXT a second on the ground station
    h = Harness(companion_timeout_s=0.8)
    h.send(Link.COMPANION, named_value_float_to_wire(NamedValueFloat(0, "TAU", 0.1)))
    said = []
    for _ in range(10):
        said += _companion_heartbeat(h)
        for _ in range(10):
            h.wall_s += 0.1
            said += texts(h.service())
    assert not any("Companion link" in t for t in said) and not h.core.companion_lost
    h.wall_s += 1.1  # 2.1 s after the last heartbeat: overdue
    assert "Companion link lost" in texts(h.service())
    assert "Companion link regained" in _companion_heartbeat(h)
    # streaming with heartbeats, then silent: told once the heartbeat is overdue, within HEARTBEAT_GRACE_S
    for _ in range(5):
        h.wall_s += 0.1
        h.send(Link.COMPANION, named_value_float_to_wire(NamedValueFloat(0, "TAU", 0.1)))
    h.wall_s += 1.6  # 2.1 s after the heartbeat, 1.6 s after the last frame
    assert "Companion link lost" in texts(h.service())


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(control_rate_hz=-5.0), "control_rate_hz"),
        (dict(control_rate_hz=300.0), "whole number of ms"),
        (dict(physics_rate_hz=150.0), "physics_rate_hz"),
        (dict(companion_url="tcpout:1.2.3.4:5"), "companion_url"),
        (dict(load_factor_min=1.0, load_factor_max=1.0), "load_factor_min"),
        (dict(target_timeout_s=math.nan), "target_timeout_s"),
        (dict(gcs_rates=StreamRates(extra1_hz=500)), "gcs_rates"),
    ],
)
def test_config_validation_names_the_bad_key(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        VehicleConfig(**kwargs)


# -------------------------------------------------------------------------------- vehicle process


@pytest.mark.loopback
@pytest.mark.timeout(40)
def test_process_heartbeat_commands_params_and_rates(mavutil, procs):
    gcs, gport = gcs_client(mavutil)
    v = Vehicle("--realtime", "--listen", "udpin:127.0.0.1:0", "--gcs", f"udpout:127.0.0.1:{gport}")
    procs.append(v)
    hb = wait_msg(gcs, "HEARTBEAT")
    assert (
        hb.type == mavutil.mavlink.MAV_TYPE_FIXED_WING and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    )
    assert hb.custom_mode == 0 and hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    gcs.target_system, gcs.target_component = 1, 1

    gcs.mav.command_long_send(1, 1, 31010, 0, 0, 0, 0, 0, 0, 0, 0)
    assert ack(gcs, 31010).result == mavutil.mavlink.MAV_RESULT_UNSUPPORTED
    gcs.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert ack(gcs, 400).result == 0
    gcs.set_mode_apm(15)
    assert ack(gcs, 176).result == 0
    hb = wait_msg(gcs, "HEARTBEAT", cond=lambda m: m.custom_mode == 15)
    flags = mavutil.mavlink
    assert hb.base_mode & flags.MAV_MODE_FLAG_SAFETY_ARMED and hb.base_mode & flags.MAV_MODE_FLAG_GUIDED_ENABLED
    assert hb.base_mode & flags.MAV_MODE_FLAG_STABILIZE_ENABLED

    gcs.mav.command_long_send(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)
    assert ack(gcs, 512).result == 0
    av = wait_msg(gcs, "AUTOPILOT_VERSION")
    assert av.capabilities & flags.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    gcs.mav.command_long_send(1, 1, 410, 0, 0, 0, 0, 0, 0, 0, 0)
    home = wait_msg(gcs, "HOME_POSITION")
    assert home.latitude == pytest.approx(-353632610, abs=2)
    gcs.mav.mission_request_list_send(1, 1)
    assert wait_msg(gcs, "MISSION_COUNT").count == 0

    gcs.mav.param_request_list_send(1, 1)
    seen: dict[int, Any] = {}
    counts = set()
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        m = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
        if m is None or m.get_srcComponent() != 1:
            continue
        seen[m.param_index] = m
        counts.add(m.param_count)
        if len(seen) == m.param_count:
            break
    assert len(counts) == 1
    n = counts.pop()
    assert sorted(seen) == list(range(n)) and n >= 17
    names = {m.param_id for m in seen.values()}
    assert {
        "ROLL_LIMIT_DEG",
        "NZ_LIM_MIN",
        "NZ_LIM_MAX",
        "GUID_TIMEOUT",
        "CMP_TIMEOUT",
        "SR0_EXTRA1",
        "SR1_EXTRA1",
    } <= names

    gcs.mav.param_set_send(1, 1, b"ROLL_LIMIT_DEG", 120.0, flags.MAV_PARAM_TYPE_REAL32)
    pv = wait_msg(gcs, "PARAM_VALUE", cond=lambda m: m.param_id == "ROLL_LIMIT_DEG")
    assert pv.param_value == 80.0
    gcs.mav.param_request_read_send(1, 1, b"ROLL_LIMIT_DEG", -1)
    assert wait_msg(gcs, "PARAM_VALUE", cond=lambda m: m.param_id == "ROLL_LIMIT_DEG").param_value == 80.0
    gcs.mav.param_set_send(1, 1, b"ROLL_LIMIT_DEG", float("nan"), flags.MAV_PARAM_TYPE_REAL32)
    assert wait_msg(gcs, "PARAM_VALUE", cond=lambda m: m.param_id == "ROLL_LIMIT_DEG").param_value == 80.0

    # SET_MESSAGE_INTERVAL: ATTITUDE from the default 10 Hz to 40 Hz on this link
    def attitude_rate(seconds: float) -> float:
        msgs = [m for m in drain(gcs, seconds) if m.get_type() == "ATTITUDE"]
        return len(msgs) / seconds

    before = attitude_rate(1.0)
    gcs.mav.command_long_send(1, 1, 511, 0, 30, 25000, 0, 0, 0, 0, 0)
    assert ack(gcs, 511).result == 0
    after = attitude_rate(1.0)
    assert 6 <= before <= 14 and 30 <= after <= 50, (before, after)
    report = v.report()
    assert report["reason"] == "signal" and report["counters"]["commands_unsupported"] == 1


@pytest.mark.loopback
@pytest.mark.timeout(40)
def test_process_targets_ignored_accepted_echoed_and_timed_out(mavutil, procs):
    gcs, gport = gcs_client(mavutil)
    v = Vehicle(
        "--realtime", "--listen", "udpin:127.0.0.1:0", "--gcs", f"udpout:127.0.0.1:{gport}", "--target-timeout", "0.5"
    )
    procs.append(v)
    comp = companion_client(mavutil, v.companion_port)
    wait_msg(comp, "HEARTBEAT")
    g = 9.81

    def send_target(roll: float, nz: float, t_ms: int = 0) -> None:
        # encode the pitch rate with the γ the vehicle reports, as a daemon would
        while comp.recv_msg() is not None:
            pass
        m = comp.messages.get("GLOBAL_POSITION_INT")
        gamma = math.atan2(-m.vz, math.hypot(m.vx, m.vy)) if m is not None else math.pi / 4
        q = [math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0]
        rate = g * (nz - math.cos(gamma) * math.cos(roll)) / 25.0
        comp.mav.set_attitude_target_send(t_ms, 1, 1, 5, q, 0.0, rate, 0.0, 0.5)

    send_target(0.5, 1.0)
    st = wait_msg(comp, "STATUSTEXT", cond=lambda m: "Target ignored" in m.text)
    assert "not armed" in st.text
    wait_msg(gcs, "STATUSTEXT", cond=lambda m: "Target ignored" in m.text)

    comp.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert ack(comp, 400).result == 0
    comp.mav.command_long_send(1, 1, 176, 0, 1, 15, 0, 0, 0, 0, 0)
    assert ack(comp, 176).result == 0

    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        send_target(0.5, 1.5)
        time.sleep(0.05)
    echo = wait_msg(comp, "ATTITUDE_TARGET", cond=lambda m: abs(q_roll(m.q) - 0.5) < 1e-4)
    assert echo.type_mask == 5 and echo.thrust == pytest.approx(0.5)
    assert wait_msg(comp, "ATTITUDE").roll == pytest.approx(0.5, abs=1e-4)
    assert wait_msg(comp, "SCALED_IMU").zacc == pytest.approx(-1500, abs=15)
    send_target(1.5, 1.0)  # beyond ROLL_LIMIT_DEG = 60°
    wait_msg(comp, "ATTITUDE_TARGET", cond=lambda m: abs(q_roll(m.q) - math.radians(60.0)) < 1e-4)

    t_stop = time.monotonic()
    st = wait_msg(comp, "STATUSTEXT", timeout=3.0, cond=lambda m: "Roll target timeout" in m.text)
    assert 0.3 < time.monotonic() - t_stop < 2.0
    wait_msg(comp, "ATTITUDE", cond=lambda m: m.roll == 0.0)
    report = v.report()
    assert report["counters"]["targets_ignored"] == 1 and report["counters"]["targets_clipped"] >= 1
    assert report["counters"]["target_timeouts"] >= 1


@pytest.mark.loopback
@pytest.mark.timeout(40)
def test_process_routes_between_companion_and_gcs(mavutil, procs):
    gcs, gport = gcs_client(mavutil)
    v = Vehicle("--realtime", "--listen", "udpin:127.0.0.1:0", "--gcs", f"udpout:127.0.0.1:{gport}")
    procs.append(v)
    comp = companion_client(mavutil, v.companion_port)
    hb = wait_msg(gcs, "HEARTBEAT", src_comp=191)
    assert hb.type == mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    wait_msg(gcs, "HEARTBEAT")  # the vehicle's own learns the GCS address for sending back
    comp.mav.named_value_float_send(1234, b"NZ_TGT", 1.25)
    comp.mav.statustext_send(6, b"daemon says hi")
    comp.mav.param_value_send(b"PID_KP", 1.5, 9, 1, 0)
    comp.mav.set_attitude_target_send(0, 1, 1, 5, [1, 0, 0, 0], 0, 0, 0, 0.5)
    assert wait_msg(gcs, "NAMED_VALUE_FLOAT", src_comp=191).value == pytest.approx(1.25)
    assert wait_msg(gcs, "STATUSTEXT", src_comp=191).text == "daemon says hi"
    assert wait_msg(gcs, "PARAM_VALUE", src_comp=191).param_id == "PID_KP"

    drain(comp, 0.2)  # the unread 100 Hz companion stream fills the socket buffer: make room
    gcs.mav.param_request_list_send(1, 191)
    gcs.mav.command_long_send(1, 191, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert wait_msg(comp, "PARAM_REQUEST_LIST", src_comp=190).target_component == 191
    assert wait_msg(comp, "COMMAND_LONG", src_comp=190).command == 400
    comp.mav.command_ack_send(400, 0, 0, 0, 255, 190)
    assert wait_msg(gcs, "COMMAND_ACK", src_comp=191).command == 400
    later = drain(gcs, 0.5)
    assert not [m for m in later if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert not [m for m in later if m.get_type() == "PARAM_VALUE" and m.get_srcComponent() == 1]
    assert not [m for m in later if m.get_type() == "COMMAND_ACK" and m.get_srcComponent() == 1]
    c = v.report()["counters"]
    assert c["forwarded_to_companion"] >= 2 and c["forwarded_to_gcs"] >= 5


@pytest.mark.loopback
@pytest.mark.timeout(40)
def test_process_drops_and_counts_garbage_without_crashing(mavutil, procs):
    gcs, gport = gcs_client(mavutil)
    v = Vehicle("--realtime", "--listen", "udpin:127.0.0.1:0", "--gcs", f"udpout:127.0.0.1:{gport}")
    procs.append(v)
    comp = companion_client(mavutil, v.companion_port)
    wait_msg(comp, "HEARTBEAT")
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rng = np.random.default_rng(11)
        for _ in range(40):
            raw.sendto(
                rng.integers(0, 256, size=int(rng.integers(1, 300)), dtype=np.uint8).tobytes(),
                ("127.0.0.1", v.companion_port),
            )
        raw.sendto(b"\xfd" + bytes(range(50)), ("127.0.0.1", v.companion_port))
        raw.sendto(b"x" * 5000, ("127.0.0.1", v.companion_port))  # oversized
    finally:
        raw.close()
    # the raw socket is not the companion peer: its datagrams are dropped unparsed (counted below);
    # garbage from the peer's own socket goes through the MAVLink parser
    comp.write(b"\x00garbage" * 3)
    good = comp.mav.set_attitude_target_encode(0, 1, 1, 5, [1, 0, 0, 0], 0, 0, 0, 0.5).pack(comp.mav)
    comp.write(good[:-5])  # truncated
    bad_crc = bytearray(good)
    bad_crc[-2] ^= 0x55
    comp.write(bytes(bad_crc))
    comp.write(comp.mav.set_attitude_target_encode(0, 1, 1, 5, [float("nan"), 0, 0, 0], 0, 0, 0, 0.5).pack(comp.mav))
    comp.write(comp.mav.set_attitude_target_encode(0, 1, 1, 5, [1, 0, 0, 0], float("inf"), 0, 0, 0.5).pack(comp.mav))
    comp.mav.set_attitude_target_send(0, 7, 1, 5, [1, 0, 0, 0], 0, 0, 0, 0.5)  # wrong system
    comp.mav.command_long_send(1, 42, 400, 0, 1, 0, 0, 0, 0, 0, 0)  # wrong component
    comp.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)  # and one good one
    assert ack(comp, 400).result == 0
    status = wait_msg(gcs, "SYS_STATUS", timeout=3.0, cond=lambda m: m.errors_count3 >= 2)
    assert status.errors_count1 >= 4 and status.errors_comm >= status.errors_count1 + 2
    assert wait_msg(comp, "HEARTBEAT", cond=lambda m: m.base_mode & 128).type == 1  # alive and armed
    rep = v.report()
    dropped = rep["codec"]["companion"]["dropped"]
    assert dropped["non_finite"] == 2 and dropped["bad_crc"] >= 1 and dropped["truncated"] >= 1
    assert dropped["bad_prefix"] >= 1
    assert rep["counters"]["wrong_target"] == 2
    assert rep["transport"]["companion"]["oversized_dropped"] == 1
    assert rep["transport"]["companion"]["foreign_dropped"] >= 41


@pytest.mark.loopback
@pytest.mark.timeout(40)
def test_process_lockstep_steps_one_period_per_target_then_falls_back(mavutil, procs):
    v = Vehicle("--listen", "udpin:127.0.0.1:0", "--gcs", "none", "--lockstep", "--lockstep-timeout", "0.3")
    procs.append(v)
    comp = companion_client(mavutil, v.companion_port)
    wait_msg(comp, "HEARTBEAT")
    comp.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    ack(comp, 400)
    comp.mav.command_long_send(1, 1, 176, 0, 1, 15, 0, 0, 0, 0, 0)
    ack(comp, 176)

    def telemetry_set(timeout: float = 2.0) -> int:
        got: dict[str, int] = {}
        deadline = time.monotonic() + timeout
        while len(got) < 3:
            assert time.monotonic() < deadline, f"incomplete telemetry set {got}"
            m = comp.recv_match(type=["ATTITUDE", "GLOBAL_POSITION_INT", "SCALED_IMU"], blocking=True, timeout=0.2)
            if m is not None:
                got[m.get_type()] = m.time_boot_ms
        assert len(set(got.values())) == 1, got
        return next(iter(got.values()))

    times = []
    t = telemetry_set()
    for _ in range(60):
        times.append(t)
        comp.mav.named_value_float_send(t, b"NZ_TGT", 1.0)
        comp.mav.set_attitude_target_send(t, 1, 1, 5, [1, 0, 0, 0], 0, 0, 0, 0.5)
        t = telemetry_set()
    times.append(t)
    assert np.all(np.diff(times) == 10), np.diff(times)
    # a late, stale target does not step the aircraft
    comp.mav.set_attitude_target_send(times[-2], 1, 1, 5, [1, 0, 0, 0], 0, 0, 0, 0.5)
    st = wait_msg(comp, "STATUSTEXT", timeout=3.0, cond=lambda m: "Lockstep target timeout" in m.text)
    assert "wings level" in st.text
    a1 = wait_msg(comp, "ATTITUDE", timeout=2.0)
    time.sleep(0.5)
    drain(comp, 0.05)
    a2 = wait_msg(comp, "ATTITUDE", timeout=2.0)
    assert 300 <= a2.time_boot_ms - a1.time_boot_ms <= 1500  # real time again
    rep = v.report()
    assert rep["counters"]["lockstep_steps"] == 60 and rep["counters"]["lockstep_timeouts"] == 1
    assert rep["counters"]["targets_stale"] == 1


@pytest.mark.loopback
@pytest.mark.timeout(40)
def test_process_lockstep_duration_ends_the_run_with_report_and_tlog(mavutil, procs, tmp_path):
    tlog = tmp_path / "run.tlog"
    v = Vehicle(
        "--listen", "udpin:127.0.0.1:0", "--gcs", "none", "--lockstep", "--duration", "0.3", "--tlog", str(tlog)
    )
    procs.append(v)
    comp = companion_client(mavutil, v.companion_port)
    wait_msg(comp, "HEARTBEAT")
    comp.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    comp.mav.command_long_send(1, 1, 176, 0, 1, 15, 0, 0, 0, 0, 0)
    deadline = time.monotonic() + 10
    while v.p.poll() is None and time.monotonic() < deadline:
        m = comp.recv_match(type="SCALED_IMU", blocking=True, timeout=0.1)
        if m is not None:
            comp.mav.set_attitude_target_send(m.time_boot_ms, 1, 1, 5, [1, 0, 0, 0], 0, 0, 0, 0.5)
    line = v.wait_line("REPORT ", 5.0)
    rep = json.loads(line[len("REPORT ") :])
    assert rep["reason"] == "duration"
    assert rep["sim_time_s"] == pytest.approx(0.3) and rep["counters"]["lockstep_steps"] == 30
    assert v.p.wait(timeout=5) == 0
    frames = read_tlog(tlog.read_bytes())
    rx = MavCodec(255, 190)
    kinds = [m.get_type() for _, f in frames for m in rx.decode(f)]
    assert kinds.count("SET_ATTITUDE_TARGET") >= 30 and kinds.count("SCALED_IMU") >= 30 and "HEARTBEAT" in kinds


@pytest.mark.loopback
@pytest.mark.timeout(60)
@pytest.mark.skipif(not MAVPROXY.exists(), reason="mavproxy.py is not installed in this venv")
@pytest.mark.parametrize("autopilot", ["fcbridge", "ardupilot"])
def test_mavproxy_session_arms_sets_guided_and_reads_params(procs, tmp_path, autopilot):
    v = Vehicle("--realtime", "--listen", "udpin:127.0.0.1:0", "--gcs", "udpin:127.0.0.1:0", "--autopilot", autopilot)
    procs.append(v)
    mp = mavproxy(v.gcs_port, tmp_path)
    procs.append(mp)
    try:
        mp.wait_text(r"Detected vehicle 1:1", 25.0)
        mp.wait_text(r"Received \d+ parameters", 15.0)
        assert "fence breach" not in mp.text
        mark = len(mp.text)
        mp.write("param show ROLL_LIMIT_DEG")
        mp.wait_text(r"ROLL_LIMIT_DEG\s+60(\.0+)?\b", 5.0, start=mark)
        mark = len(mp.text)
        mp.write("mode GUIDED")
        mp.wait_text(r"GUIDED", 5.0, start=mark)
        mp.write("arm throttle")
        mark2 = len(mp.text)
        mp.wait_text(r"ARMED", 10.0, start=mark2)
        mark = len(mp.text)
        mp.write("param set ROLL_LIMIT_DEG 45")
        until_shown(mp, "param show ROLL_LIMIT_DEG", r"ROLL_LIMIT_DEG\s+45(\.0+)?\b", 5.0)
        mp.write("status")
        mp.wait_text(r"HEARTBEAT", 5.0, start=mark)
        quit_mavproxy(mp, 15.0)
        mp.wait_text(r"Unloading module", 2.0)
    finally:
        if mp.p.poll() is None:
            mp.p.kill()
    rep = v.report()
    assert rep["counters"]["commands"] >= 2
    assert rep["final_state"]["time_s"] > 0.0  # armed: the aircraft flew in real time


@pytest.mark.loopback
@pytest.mark.timeout(20)
def test_run_vehicle_in_a_thread_stops_on_event_and_flushes_tlog(tmp_path):
    from sim.vehicle.pacers import run_vehicle

    tlog = tmp_path / "thread.tlog"
    stop = threading.Event()
    ready: dict[str, str] = {}
    result: list[Any] = []
    cfg = VehicleConfig(companion_url="udpin:127.0.0.1:0", gcs_url=None, tlog_path=str(tlog))
    th = threading.Thread(
        target=lambda: result.append(
            run_vehicle(cfg, KinematicAircraft(KinematicAircraftConfig()), stop=stop, on_ready=ready.update)
        )
    )
    th.start()
    wait_until(lambda: ready, 5.0, "the vehicle thread announcing its ports")
    port = int(ready["companion"].rsplit(":", 1)[1])
    daemon = MavCodec(1, 191)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.sendto(daemon.encode(daemon.mav.heartbeat_encode(18, 8, 0, 0, 4)), ("127.0.0.1", port))
        s.settimeout(2.0)
        s.recvfrom(4096)  # the vehicle answers the peer it learnt
        rx = MavCodec(255, 190)

        def vehicle_heartbeat() -> bool:  # one of its own heartbeats has gone out (and into its tlog)
            return any(m.get_type() == "HEARTBEAT" for m in rx.decode(s.recvfrom(4096)[0]))

        wait_until(vehicle_heartbeat, 5.0, "a heartbeat from the vehicle thread", interval=0.0)
    finally:
        s.close()
    stop.set()
    th.join(timeout=5)
    assert not th.is_alive()
    rep = result[0]
    assert rep.reason == "stopped" and rep.tlog_frames > 0
    kinds = [m.get_type() for _, f in read_tlog(tlog.read_bytes()) for m in MavCodec(255, 190).decode(f)]
    assert kinds.count("HEARTBEAT") >= 2 and len(kinds) == rep.tlog_frames
