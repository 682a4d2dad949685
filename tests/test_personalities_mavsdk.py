"""MAVSDK (the native v4 core) as ground station on the ardupilot and px4 personalities: identity, health, missions, parked state."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mavsdk import Autopilot, ComponentType, Configuration, ConnectionResult, Mavsdk
from mavsdk.plugins.mission_raw.mission_raw import MissionRaw
from mavsdk.plugins.param.param import Param
from mavsdk.plugins.telemetry.telemetry import Telemetry

from support.mavsdk_calls import free_udp_port, select_component, within
from support.processes import wait_until

pytestmark = [pytest.mark.loopback, pytest.mark.timeout(120)]

REPO = Path(__file__).resolve().parents[1]


def _start(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )


def _start_vehicle(autopilot: str, gcs_port: int, procs: list[subprocess.Popen]) -> dict[str, str]:
    """`python -m sim.serve` with that personality pushing to the ground station's port; its READY ports."""
    vehicle = _start(
        [
            "-m",
            "sim.serve",
            "--autopilot",
            autopilot,
            "--listen",
            "udpin:127.0.0.1:0",
            "--gcs",
            f"udpout:127.0.0.1:{gcs_port}",
        ]
    )
    procs.append(vehicle)
    line = vehicle.stdout.readline()  # type: ignore[union-attr]
    assert line.startswith("READY "), line
    return json.loads(line[6:])


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in reversed(procs):
        p.terminate()
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)


@pytest.mark.parametrize("autopilot, expected", [("ardupilot", Autopilot.ARDUPILOT), ("px4", Autopilot.PX4)])
def test_mavsdk_sees_a_healthy_parked_vehicle_of_that_autopilot_with_an_empty_mission(autopilot, expected):
    port = free_udp_port()
    instance = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    procs: list[subprocess.Popen] = []
    try:
        assert instance.add_any_connection(f"udpin://127.0.0.1:{port}") == ConnectionResult.SUCCESS
        _start_vehicle(autopilot, port, procs)
        system = within(25.0, "first_autopilot", lambda: instance.first_autopilot(20.0))
        assert system is not None and system.autopilot_type() == expected
        telemetry = Telemetry(system)
        within(10.0, "set_rate_position", lambda: telemetry.set_rate_position(5.0))
        within(10.0, "set_rate_in_air", lambda: telemetry.set_rate_in_air(2.0))
        wait_until(telemetry.health_all_ok, 10.0, "health_all_ok")
        time.sleep(1.0)
        # PX4's air start (SIM_LANDED 0) reports in the air armed or not; the others on the ground before arming
        assert not telemetry.armed() and telemetry.in_air() == (autopilot == "px4")
        vel = telemetry.velocity_ned()
        assert (vel.north_m_s, vel.east_m_s, vel.down_m_s) == (0.0, 0.0, 0.0)  # parked before arming
        assert within(30.0, "download_mission", MissionRaw(system).download_mission) == []
    finally:
        instance.destroy()
        _stop(procs)


@pytest.mark.parametrize("autopilot, vehicle_int", [("ardupilot", "SR0_EXTRA1"), ("px4", "NAV_RCL_ACT")])
def test_mavsdk_sets_integer_parameters_of_the_vehicle_and_the_controller_as_that_autopilot_encodes_them(
    autopilot, vehicle_int
):
    # MAVSDK encodes an integer for every component of a PX4 system bytewise and of an ArduPilot one by C cast:
    # FCB_MODE on component 191 must be read the same way as the autopilot's own integers
    port = free_udp_port()
    instance = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    procs: list[subprocess.Popen] = []
    try:
        assert instance.add_any_connection(f"udpin://127.0.0.1:{port}") == ConnectionResult.SUCCESS
        companion = _start_vehicle(autopilot, port, procs)["companion"].split(":", 1)[1]
        procs.append(_start(["-m", "fcbridge.cli", "daemon", "--connect", f"udpout:{companion}"]))
        system = within(25.0, "first_autopilot", lambda: instance.first_autopilot(20.0))
        assert system is not None
        wait_until(lambda: 191 in system.component_ids(), 30.0, "component 191 seen by MAVSDK")
        param = Param(system)
        select_component(param, 1)
        if autopilot == "px4":  # PX4's NAV_RCL_ACT default (Return), as sent bytewise
            assert within(15.0, "get NAV_RCL_ACT", lambda: param.get_param_int(vehicle_int)) == 2
        within(15.0, f"set {vehicle_int}", lambda: param.set_param_int(vehicle_int, 3))
        assert within(15.0, f"get {vehicle_int}", lambda: param.get_param_int(vehicle_int)) == 3
        select_component(param, 191)
        assert within(15.0, "get FCB_MODE", lambda: param.get_param_int("FCB_MODE")) == 0
        within(15.0, "set FCB_MODE", lambda: param.set_param_int("FCB_MODE", 1))  # fixed K
        assert within(15.0, "get FCB_MODE", lambda: param.get_param_int("FCB_MODE")) == 1
    finally:
        instance.destroy()
        _stop(procs)
