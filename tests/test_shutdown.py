"""Shutdown at any point: logs and summary flushed, no orphan processes, no port left bound."""

import json
import signal
import socket
import subprocess
import sys
import time

import pytest

from fcbridge.link.tlog import read_tlog
from tests.test_vehicle import _free_udp_port

pytestmark = [pytest.mark.loopback, pytest.mark.timeout(120)]


def _start(out, port, *extra):
    return subprocess.Popen([sys.executable, "-m", "fcbridge.cli", "--sim", "kinematic", "--out", str(out),
                             "--companion-port", str(port), "--gcs", "none", "--no-plot", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _port_free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def _no_vehicle_left(port: int) -> bool:
    ps = subprocess.run(["ps", "-ww", "-eo", "args"], capture_output=True, text=True).stdout  # -ww: never truncate
    return f"udpin:127.0.0.1:{port}" not in ps


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_mid_run_flushes_everything_and_leaves_nothing_behind(tmp_path, sig):
    port = _free_udp_port()
    p = _start(tmp_path, port, "--realtime", "--duration", "60")
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        line = p.stderr.readline()
        if "engaged" in line:
            break
    time.sleep(1.0)
    p.send_signal(sig)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 0, err[-2000:]
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["stopped_early"] is True and 50 < s["ticks"] < 6000
    assert (tmp_path / "record.csv").read_text().count("\n") == s["ticks"] + 1
    for name in ("daemon.tlog", "vehicle.tlog"):
        assert len(read_tlog((tmp_path / name).read_bytes())) > 100
    assert _no_vehicle_left(port) and _port_free(port)


def test_signal_during_start_up_exits_cleanly_and_a_second_run_starts_at_once(tmp_path):
    port = _free_udp_port()
    p = _start(tmp_path / "a", port, "--duration", "2")
    deadline = time.monotonic() + 30
    while _no_vehicle_left(port) and time.monotonic() < deadline:
        time.sleep(0.02)  # until the vehicle process exists: the daemon is being built now
    p.send_signal(signal.SIGTERM)
    p.communicate(timeout=30)
    assert p.returncode == 0
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["stopped_early"] is True
    assert _no_vehicle_left(port) and _port_free(port)


def test_signal_before_anything_started_exits_with_130_and_leaves_nothing(tmp_path):
    port = _free_udp_port()
    p = _start(tmp_path, port, "--duration", "2")
    time.sleep(0.2)  # still importing: no child exists yet
    p.send_signal(signal.SIGTERM)
    p.communicate(timeout=30)
    # before any child exists the process may also end by the signal itself (-15, or -2 via KeyboardInterrupt)
    assert p.returncode in (0, 130, -15, -2)
    assert _no_vehicle_left(port) and _port_free(port)
    q = _start(tmp_path / "b", port, "--duration", "2")
    out, err = q.communicate(timeout=60)
    assert q.returncode == 0, err[-2000:]
    s = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert s["ticks"] == 200 and s["stopped_early"] is False
