"""Tests for fcbridge.daemon.link_budget: the link's capacity, the rates that fit it, and a daemon that keeps its
uplink inside a 57600-baud link without ever leaving a gap the autopilot's setpoint timeout would see."""

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.config import ConfigError, load_config
from fcbridge.daemon import DaemonCore, DaemonOptions
from fcbridge.daemon.link_budget import (
    TARGET_FRAME_BYTES,
    TELEMETRY_SET_BYTES,
    USABLE,
    LinkBudget,
    link_capacity_bytes_s,
)
from support.mavlink_peer import PeerConfig, ScriptedAutopilot, run_session

REPO = Path(__file__).resolve().parents[1]


def test_the_capacity_is_the_baud_over_ten_on_serial_and_configured_elsewhere():
    assert link_capacity_bytes_s("serial:/dev/ttyUSB0:57600", 0.0) == 5760.0
    assert link_capacity_bytes_s("serial:/dev/ttyUSB0:115200", 999.0) == 11520.0
    assert link_capacity_bytes_s("udpout:127.0.0.1:14550", 0.0) is None
    assert link_capacity_bytes_s("tcp:127.0.0.1:5760", 3000.0) == 3000.0
    with pytest.raises(ConfigError):
        load_config(None, ["autopilot.link_capacity_bytes_s=-1"])
    with pytest.raises(ValueError):
        LinkBudget(float("nan"), 100.0)


@pytest.mark.parametrize("baud", [57600, 115200])
def test_the_rates_fit_the_link_and_never_fall_below_the_floor(baud):
    b = LinkBudget(baud / 10.0, 100.0)
    f_t = b.telemetry_rate(25.0, 10.0)
    assert f_t * TELEMETRY_SET_BYTES <= 0.5 * USABLE * baud / 10.0 + 1e-9 or f_t == 10.0
    for k in range(300):  # 3 s of a downlink at f_t telemetry sets
        t = k * 0.01
        if k % max(1, round(100 / f_t)) == 0:
            b.down(TELEMETRY_SET_BYTES, t)
        if b.target_due():
            b.up(TARGET_FRAME_BYTES, t, target=True)
    assert (b.down_bytes_s + b.up_bytes_s) <= USABLE * baud / 10.0 * 1.05
    b.timeout_s = 0.3  # a short autopilot timeout: at least 3 targets within it
    b.down(10**6, 10.0)
    b.down(0, 11.5)  # a second with a saturated downlink: the floor, not zero
    assert b.target_rate_hz == pytest.approx(10.0)


@pytest.mark.loopback
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_on_a_57600_baud_link_the_uplink_fits_and_the_setpoint_timeout_is_never_near(autopilot):
    peer = ScriptedAutopilot(
        PeerConfig(autopilot=autopilot, armed=True, initial_mode=5 if autopilot == "ardupilot" else 3 << 16)
    )
    opts = DaemonOptions(
        autopilot="auto",
        system_id=None,
        auto_engage=True,
        enforce_solve_budget=False,
        connect_url="serial:/dev/ttyS0:57600",
    )
    core = DaemonCore(load_config(None, []), opts, wall_clock=lambda: 1.7e9)
    s = run_session(core, peer, 12.0)
    assert core.engaged_at_s is not None
    sent = [(t, len(m.get_msgbuf())) for t, m in s.daemon_frames]
    t = np.array([x for x, _ in sent])
    n = np.array([y for _, y in sent])
    late = t > t[0] + 4.0
    up_bytes_s = n[late].sum() / (t[late][-1] - t[late][0])
    assert up_bytes_s < 0.8 * 5760, up_bytes_s
    targets = np.array([x for x, m in s.daemon_frames if m.get_type() == "SET_ATTITUDE_TARGET" and x > t[0] + 4.0])
    timeout = 3.0 if autopilot == "ardupilot" else 1.0
    assert np.diff(targets).max() < timeout / 3.0 and len(targets) / (targets[-1] - targets[0]) >= 5.0
    assert any("FCB: link 5760B/s" in txt for _, txt in s.texts), s.texts


@pytest.mark.loopback
@pytest.mark.timeout(90)
@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a POSIX pseudo-terminal")
def test_the_daemon_process_on_a_57600_baud_serial_link_keeps_its_uplink_inside_it(tmp_path):
    # a pty pair stands in for the radio: the daemon on the slave at 57600 baud, a scripted PX4 on the master
    master, slave = os.openpty()
    os.set_blocking(master, False)
    log = open(tmp_path / "daemon.log", "w")  # noqa: SIM115 - closed below
    cmd = [sys.executable, "-m", "fcbridge.cli", "-v", "daemon", "--connect", f"serial:{os.ttyname(slave)}:57600"]
    cmd += ["--engage", "--duration", "12", "--heartbeat-wait", "30"]
    d = subprocess.Popen(
        cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1")
    )
    peer = ScriptedAutopilot(PeerConfig(autopilot="px4", armed=False, latency_s=(0.0, 0.0), initial_mode=3 << 16))
    parser = mavlink.MAVLink(None)
    up: list[tuple[float, int]] = []
    try:
        deadline, t0 = time.monotonic() + 60.0, None
        while d.poll() is None and time.monotonic() < deadline:
            now = time.monotonic()
            try:
                data = os.read(master, 65536)
            except (BlockingIOError, OSError):
                data = b""
            if data:
                t0 = t0 or now
                up.append((now, len(data)))
                for m in parser.parse_buffer(data) or []:
                    for _, reply in peer.receive(bytes(m.get_msgbuf()), now):
                        os.write(master, reply)
            if t0 is not None:
                for _, out in peer.step(now):
                    os.write(master, out)
            time.sleep(0.002)
        rc = d.wait(timeout=10)
    finally:
        if d.poll() is None:
            d.kill()
            d.wait()
        log.close()
        for fd in (master, slave):
            os.close(fd)
    text = (tmp_path / "daemon.log").read_text()
    assert rc == 0 and "engaged" in text, text[-3000:]
    t = np.array([x for x, _ in up])
    n = np.array([y for _, y in up])
    late = t > t[0] + 5.0
    assert n[late].sum() / (t[late][-1] - t[late][0]) < 0.8 * 5760  # the uplink within the planned 80 %
    times = np.array([x for x, _ in peer.targets])
    times = times[times > times[0] + 3.0]
    # COM_OF_LOSS_T 1 s is never near: at the lowered rate a gap is ≈ 0.03 s; half the timeout leaves room
    # for a loaded machine's scheduling stalls, while a rate lowered below what the timeout needs still fails
    assert np.diff(times).max() < 0.5
    assert "targets at" in text  # the lowered rate is said in the log
