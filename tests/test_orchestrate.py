"""fcbridge.orchestrate: the vehicle process starts, announces its ports and stops cleanly; RunOptions and the
defaults are the values the CLI flies with."""

import socket
import time

import pytest

from fcbridge.orchestrate import defaults
from fcbridge.orchestrate.options import RunOptions
from fcbridge.orchestrate.sim_entry import SERVE, module_argv
from fcbridge.orchestrate.vehicle_process import VehicleArgs, VehicleProcess, VehicleStartError


def test_defaults_are_the_mavproxy_and_companion_ports():
    assert defaults.GCS_URL == "udpout:127.0.0.1:14550"
    assert defaults.COMPANION_LISTEN_URL == "udpin:127.0.0.1:14560"
    assert defaults.COMPANION_CONNECT_URL == "udpout:127.0.0.1:14560"
    assert defaults.companion_listen_url(0) == "udpin:127.0.0.1:0"


def test_the_daemon_and_the_vehicle_default_to_the_same_urls():
    # their own defaults sit below orchestrate in the layers; this keeps them equal to the one place
    from fcbridge.daemon.options import DaemonOptions
    from sim.vehicle.config import VehicleConfig

    assert DaemonOptions().connect_url == defaults.COMPANION_CONNECT_URL
    assert VehicleConfig().companion_url == defaults.COMPANION_LISTEN_URL
    assert VehicleConfig().gcs_url == defaults.GCS_URL


def test_run_options_pass_the_scenario_on_and_are_frozen():
    opts = RunOptions(config_path="sim/plants/jsbsim.toml", overrides=("scenario.seed=7", "limits.roll_max_deg=30"))
    assert opts.config_args() == [
        "--config",
        "sim/plants/jsbsim.toml",
        "--set",
        "scenario.seed=7",
        "--set",
        "limits.roll_max_deg=30",
    ]
    assert RunOptions().config_args() == []
    with pytest.raises(AttributeError):
        opts.plant = "jsbsim"  # type: ignore[misc]


def test_vehicle_argv_carries_every_option():
    argv = VehicleArgs(
        plant="jsbsim",
        listen_url="udpin:127.0.0.1:0",
        gcs_url="none",
        realtime=True,
        duration_s=2.5,
        config_args=("--set", "scenario.seed=3"),
        tlog_path="v.tlog",
        report_json="r.json",
        signing_passphrase_file="pw",
    ).argv()
    assert argv[:3] == module_argv(SERVE)
    joined = " ".join(argv)
    for part in (
        "--plant jsbsim",
        "--listen udpin:127.0.0.1:0",
        "--gcs none",
        "--duration 2.5",
        "--set scenario.seed=3",
        "--realtime",
        "--tlog v.tlog",
        "--report-json r.json",
        "--signing-passphrase-file pw",
    ):
        assert part in joined
    assert "--realtime" not in VehicleArgs().argv() and "--tlog" not in VehicleArgs().argv()


def test_module_argv_refuses_a_module_that_is_not_an_entry_point():
    with pytest.raises(ValueError, match="not a sim entry point"):
        module_argv("sim.vehicle")


@pytest.mark.loopback
@pytest.mark.timeout(60)
def test_vehicle_process_announces_a_bound_companion_port_and_stops_cleanly():
    with VehicleProcess(VehicleArgs(listen_url=defaults.companion_listen_url(0), gcs_url="none")) as v:
        ports = v.start()
        assert "companion" in ports and v.companion_port > 0
        # the port is really bound by the vehicle: binding it again fails
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s, pytest.raises(OSError):
            s.bind(("127.0.0.1", v.companion_port))
        t0 = time.monotonic()
        code = v.stop()
        assert code is not None and time.monotonic() - t0 < 10.0
    assert v.poll() is not None


@pytest.mark.loopback
@pytest.mark.timeout(60)
def test_a_vehicle_that_exits_before_ready_raises_with_its_status():
    v = VehicleProcess(
        VehicleArgs(
            listen_url=defaults.companion_listen_url(0), gcs_url="none", config_args=("--set", "scenario.dt_s=-1")
        )
    )
    with pytest.raises(VehicleStartError, match="exited with status 2"):
        v.start(20.0)
    assert v.poll() == 2
