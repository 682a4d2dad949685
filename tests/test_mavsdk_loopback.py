"""MAVSDK (the native v4 core) as a second real ground station on the simulated vehicle and the controller daemon."""

import json
import math
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from mavsdk import (
    Autopilot,
    ComponentType,
    Configuration,
    ConnectionResult,
    Mavsdk,
    Vehicle,
)
from mavsdk.plugins.info.info import Info
from mavsdk.plugins.mission_raw.mission_raw import MissionRaw
from mavsdk.plugins.param.param import Param
from mavsdk.plugins.telemetry.telemetry import Telemetry

from support.mavsdk_calls import free_udp_port, select_component, within

# one xdist worker for the module: the MAVSDK session fixture is then started once, not once per worker
pytestmark = [pytest.mark.loopback, pytest.mark.timeout(240), pytest.mark.xdist_group("test_mavsdk_loopback")]

REPO = Path(__file__).resolve().parents[1]
EARTH_RADIUS_M = 6_371_000.0


def _wait_until(timeout_s: float, what: str, predicate: Callable[[], bool], poll_s: float = 0.1) -> float:
    """Poll until predicate() holds; returns the seconds it took."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if predicate():
            return time.monotonic() - t0
        time.sleep(poll_s)
    raise AssertionError(f"{what}: not within {timeout_s} s")


class _Child:
    """A child process whose merged output is collected by a thread, so reads never block the test."""

    def __init__(self, argv: list[str]) -> None:
        self.p = subprocess.Popen(
            argv,
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            bufsize=1,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.text = ""
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.text += line
            self.lines.put(line)

    def wait_line(self, prefix: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                line = self.lines.get(timeout=remaining)
            except queue.Empty:
                break
            if line.startswith(prefix):
                return line
        raise AssertionError(f"no line starting {prefix!r} within {timeout_s} s; output:\n{self.text[-3000:]}")

    def stop(self, timeout_s: float = 10.0) -> None:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
        try:
            self.p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait(timeout=5.0)


@dataclass
class _Samples:
    """Telemetry callbacks land here from MAVSDK's callback thread, stamped on arrival."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    by_topic: dict[str, list[tuple[float, Any]]] = field(default_factory=dict)

    def add(self, topic: str, value: Any) -> None:
        with self.lock:
            self.by_topic.setdefault(topic, []).append((time.monotonic(), value))

    def since(self, topic: str, t0: float) -> list[tuple[float, Any]]:
        with self.lock:
            return [(t, v) for t, v in self.by_topic.get(topic, []) if t >= t0]


@dataclass
class Session:
    """One vehicle, one daemon and one MAVSDK ground station, shared by the tests of this module."""

    mavsdk: Mavsdk
    system: Any
    telemetry: Telemetry
    samples: _Samples
    pre_arm_window: tuple[float, float]
    timings_s: dict[str, float]


def _subscribe(telemetry: Telemetry, samples: _Samples) -> None:
    topics = (
        "position",
        "velocity_ned",
        "attitude_euler",
        "in_air",
        "armed",
        "raw_gps",
        "battery",
        "position_velocity_ned",
        "health_all_ok",
    )
    for topic in topics:
        getattr(telemetry, f"subscribe_{topic}")(lambda value, _ud, topic=topic: samples.add(topic, value))


@pytest.fixture(scope="module")
def session():
    children: list[_Child] = []
    gcs_port = free_udp_port()
    timings: dict[str, float] = {}
    instance = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        # MAVSDK listens as a ground station does; the vehicle pushes to it (as to QGC/MAVProxy on 14550)
        result = instance.add_any_connection(f"udpin://127.0.0.1:{gcs_port}")
        assert result == ConnectionResult.SUCCESS, result
        vehicle = _Child(
            [
                sys.executable,
                "-m",
                "sim.serve",
                "--plant",
                "kinematic",
                "--realtime",
                "--listen",
                "udpin:127.0.0.1:0",
                "--gcs",
                f"udpout:127.0.0.1:{gcs_port}",
            ]
        )
        children.append(vehicle)
        ports = json.loads(vehicle.wait_line("READY ", 30.0)[len("READY ") :])
        t0 = time.monotonic()
        system = within(25.0, "first_autopilot", lambda: instance.first_autopilot(20.0))
        assert system is not None, "MAVSDK discovered no autopilot within 20 s"
        timings["discovery"] = time.monotonic() - t0
        telemetry = Telemetry(system)
        samples = _Samples()
        _subscribe(telemetry, samples)
        # MAVSDK asks for no streams by itself; a user who wants smooth telemetry sets the rates (an ArduPlane
        # defaults to 1 Hz per stream group), so the checks below do not depend on the vehicle's defaults
        within(10.0, "set_rate_attitude_euler", lambda: telemetry.set_rate_attitude_euler(10.0))
        within(10.0, "set_rate_position", lambda: telemetry.set_rate_position(5.0))
        # before arming: what a ground station sees of a vehicle that has not been engaged yet
        pre0 = time.monotonic()
        time.sleep(3.0)
        pre1 = time.monotonic()
        daemon = _Child(
            [
                sys.executable,
                "-m",
                "fcbridge.cli",
                "daemon",
                "--connect",
                "udpout:" + ports["companion"].split(":", 1)[1],
                "--engage",
            ]
        )
        children.append(daemon)
        t0 = time.monotonic()
        timings["component_191"] = _wait_until(
            40.0, "component 191 (the daemon) seen by MAVSDK", lambda: 191 in system.component_ids()
        )
        _wait_until(40.0, "vehicle armed (daemon --engage)", telemetry.armed)
        timings["armed"] = time.monotonic() - t0
        time.sleep(3.0)  # let the engaged aircraft fly a little before the in-flight checks
        yield Session(instance, system, telemetry, samples, (pre0, pre1), timings)
    finally:
        instance.destroy()
        for child in reversed(children):
            child.stop()


def _ground_track(samples: list[tuple[float, Any]]) -> tuple[float, float]:
    """Distance (m, flat earth) and time (s) between the first and last position sample."""
    (t_a, a), (t_b, b) = samples[0], samples[-1]
    north = math.radians(b.latitude_deg - a.latitude_deg) * EARTH_RADIUS_M
    east = math.radians(b.longitude_deg - a.longitude_deg) * EARTH_RADIUS_M * math.cos(math.radians(a.latitude_deg))
    return math.hypot(north, east), t_b - t_a


def test_mavsdk_discovers_an_ardupilot_fixed_wing_with_both_components(session):
    assert session.system.is_connected()
    assert session.system.autopilot_type() == Autopilot.ARDUPILOT
    assert session.system.vehicle_type() == Vehicle.FIXED_WING
    assert {1, 191} <= set(session.system.component_ids())


def test_attitude_telemetry_streams_finite_angles(session):
    t0 = time.monotonic()
    time.sleep(2.0)
    got = session.samples.since("attitude_euler", t0)
    assert len(got) >= 4, f"only {len(got)} ATTITUDE updates in 2 s"
    for _, a in got:
        assert all(math.isfinite(x) for x in (a.roll_deg, a.pitch_deg, a.yaw_deg))
        assert abs(a.roll_deg) <= 90.0 and abs(a.pitch_deg) <= 90.0


def test_position_telemetry_moves_at_the_reported_ground_speed_in_flight(session):
    t0 = time.monotonic()
    time.sleep(3.0)
    pos = session.samples.since("position", t0)
    vel = session.samples.since("velocity_ned", t0)
    assert len(pos) >= 4 and vel, (len(pos), len(vel))
    dist_m, dt_s = _ground_track(pos)
    speed = sum(math.hypot(v.north_m_s, v.east_m_s) for _, v in vel) / len(vel)
    assert speed > 5.0, speed
    # the chord of a turn is shorter than the path, and samples are stamped on arrival (jitter under load):
    # generous bounds, but a frozen position fails
    assert 0.5 * speed * dt_s <= dist_m <= 1.5 * speed * dt_s, (dist_m, dt_s, speed)


def test_before_arming_the_reported_velocity_matches_the_position(session):
    pre0, pre1 = session.pre_arm_window
    pos = [s for s in session.samples.since("position", pre0) if s[0] <= pre1]
    vel = [s for s in session.samples.since("velocity_ned", pre0) if s[0] <= pre1]
    assert len(pos) >= 2 and vel, (len(pos), len(vel))
    dist_m, dt_s = _ground_track(pos)
    speed = max(math.sqrt(v.north_m_s**2 + v.east_m_s**2 + v.down_m_s**2) for _, v in vel)
    assert abs(dist_m - speed * dt_s) <= 2.0 + 0.2 * speed * dt_s, (dist_m, dt_s, speed)


def test_in_air_is_reported_while_flying(session):
    assert session.telemetry.armed()
    _wait_until(5.0, "MAVSDK in_air true while the armed vehicle flies", session.telemetry.in_air)


def test_health_is_all_ok(session):
    health = session.telemetry.health()
    assert session.telemetry.health_all_ok(), str(health)


def _all_param_names(param: Param) -> list[str]:
    every = within(30.0, "get_all_params", param.get_all_params)
    return [p.name for p in every.float_params + every.int_params + every.custom_params]


def test_parameters_of_the_autopilot_component(session):
    param = Param(session.system)
    select_component(param, 1)
    names = _all_param_names(param)
    assert names and len(names) == len(set(names)), names
    assert not any(n.startswith("FCB_") for n in names), names  # the controller's belong to 191
    floats = {p.name: p.value for p in within(30.0, "get_all_params", param.get_all_params).float_params}
    name, value = next(iter(floats.items()))
    assert within(15.0, f"get_param_float({name})", lambda: param.get_param_float(name)) == pytest.approx(value)


def test_parameters_of_the_controller_component_191(session):
    param = Param(session.system)
    select_component(param, 191)
    names = _all_param_names(param)
    assert "FCB_KP11" in names and all(n.startswith("FCB_") for n in names), names
    assert len(names) == len(set(names)), names


def test_an_empty_mission_downloads(session):
    items = within(30.0, "download_mission", MissionRaw(session.system).download_mission)
    assert items == []


def test_raw_gps_reaches_the_ground_station(session):
    session.telemetry.set_rate_raw_gps(2.0)
    t0 = time.monotonic()
    _wait_until(5.0, "a GPS_RAW_INT update", lambda: bool(session.samples.since("raw_gps", t0)))
    gps = session.samples.since("raw_gps", t0)[-1][1]
    here = session.telemetry.position()
    assert abs(gps.latitude_deg - here.latitude_deg) < 1e-3 and abs(gps.longitude_deg - here.longitude_deg) < 1e-3


def test_local_position_reaches_the_ground_station(session):
    session.telemetry.set_rate_position_velocity_ned(2.0)
    t0 = time.monotonic()
    _wait_until(5.0, "a LOCAL_POSITION_NED update", lambda: bool(session.samples.since("position_velocity_ned", t0)))
    pv = session.samples.since("position_velocity_ned", t0)[-1][1]
    assert all(math.isfinite(x) for x in (pv.position.north_m, pv.position.east_m, pv.position.down_m))


def test_battery_reports_a_plausible_state(session):
    battery = session.telemetry.battery()
    assert 0.0 < battery.voltage_v < 60.0 and 0.0 <= battery.remaining_percent <= 100.0, str(battery)


def test_the_vehicle_has_a_nonzero_hardware_uid(session):
    ident = within(15.0, "get_identification", Info(session.system).get_identification)
    assert ident.hardware_uid.strip("0") or ident.legacy_uid != 0, str(ident)
