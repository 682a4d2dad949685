"""`fcbridge daemon --connect tcp:...` against a small TCP MAVLink server in the test (the way ArduPilot
SITL serves its TCP ports): the daemon connects, sees the link come up, and reconnects after a restart."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fcbridge.link.framing import MavCodec
from fcbridge.link.transports.tcp import TcpServer

pytestmark = pytest.mark.loopback

ROOT = Path(__file__).resolve().parents[1]


class HeartbeatAutopilot:
    """A TCP server speaking as system 1, component 1: a HEARTBEAT every 0.1 s, and it reads back."""

    def __init__(self, url: str) -> None:
        self.link = TcpServer(url)
        self.codec = MavCodec(1, 1)
        self.rx = MavCodec(255, 190)
        self.seen: list = []
        self._last_hb = 0.0

    def pump(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            now = time.monotonic()
            if now - self._last_hb >= 0.1 and self.link.peer is not None:
                self._last_hb = now
                self.link.send(self.codec.encode(self.codec.mav.heartbeat_encode(1, 3, 129, 0, 4)))
            d = self.link.recv(timeout_s=0.02)
            if d is not None:
                self.seen += self.rx.decode_stream(d.data, connection=d.connection)

    def wait_for(self, pred, seconds: float) -> bool:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.pump(0.05)
            if pred():
                return True
        return False

    def statustexts(self) -> list[str]:
        return [m.text for m in self.seen if m.get_type() == "STATUSTEXT"]

    def daemon_heartbeats(self) -> int:
        return sum(1 for m in self.seen if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191)


def _daemon(port: int) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "fcbridge.cli",
            "daemon",
            "--connect",
            f"tcp:127.0.0.1:{port}",
            "--heartbeat-wait",
            "20",
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _stop(proc: subprocess.Popen) -> tuple[int, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return proc.returncode, err


@pytest.mark.timeout(90)
def test_daemon_over_tcp_sees_the_link_come_up_and_reconnects_after_a_restart():
    ap = HeartbeatAutopilot("tcpin:127.0.0.1:0")
    port = ap.link.local_address[1]
    proc = _daemon(port)
    try:
        # the daemon's import and controller set-up take a few seconds on a loaded machine
        assert ap.wait_for(lambda: any("link to vehicle up" in t for t in ap.statustexts()), 45.0), _stop(proc)[1][
            -2000:
        ]
        assert ap.wait_for(lambda: ap.daemon_heartbeats() >= 1, 5.0)
        assert proc.poll() is None
        # the autopilot restarts on the same port: the daemon is back within 2 s and heartbeats again
        ap.link.close()
        time.sleep(1.5)
        ap.link = TcpServer(f"tcpin:127.0.0.1:{port}")
        before = ap.daemon_heartbeats()
        t0 = time.monotonic()
        assert ap.wait_for(lambda: ap.link.connection == 1, 2.0)
        assert time.monotonic() - t0 < 2.0
        assert ap.wait_for(lambda: ap.daemon_heartbeats() > before, 3.0)
        assert proc.poll() is None
        assert ap.rx.counters().dropped["bad_crc"] == 0
    finally:
        rc, err = _stop(proc)
        ap.link.close()
    assert rc == 0, err[-2000:]


@pytest.mark.timeout(90)
# xdist: one worker runs the CPU-bound child-process tests (bench, floods) one after another
@pytest.mark.xdist_group("cpu_bound_loopback")
def test_a_flood_of_garbage_and_foreign_frames_over_tcp_does_not_stop_the_daemons_heartbeat():
    ap = HeartbeatAutopilot("tcpin:127.0.0.1:0")
    proc = _daemon(ap.link.local_address[1])
    try:
        assert ap.wait_for(lambda: ap.daemon_heartbeats() >= 1, 45.0), _stop(proc)[1][-2000:]
        rng = np.random.default_rng(3)
        foreign = MavCodec(77, 42)
        junk = [
            foreign.encode(foreign.mav.set_attitude_target_encode(0, 1, 1, 5, [1, 0, 0, 0], 0, 9.0, 0, 0.5)),
            foreign.encode(foreign.mav.heartbeat_encode(6, 8, 0, 0, 4)),
        ]
        before = ap.daemon_heartbeats()
        sent = 0
        end = time.monotonic() + 4.0
        while time.monotonic() < end:
            chunk = b"".join(
                junk[int(rng.integers(2))]
                if rng.random() < 0.5
                else rng.integers(0, 256, size=200, dtype=np.uint8).tobytes()
                for _ in range(20)
            )
            if ap.link.send(chunk):  # as fast as the daemon drains the socket
                sent += len(chunk)
            ap.pump(0.0)
        ap.wait_for(lambda: False, 1.0)
        assert sent > 1_000_000  # ≥ 250 kB/s of hostile input
        # the heartbeat is sent from the control loop: ≈ 1 Hz through the flood means the loop kept going
        assert ap.daemon_heartbeats() - before >= 3
        assert proc.poll() is None
    finally:
        rc, err = _stop(proc)
        ap.link.close()
    assert rc == 0, err[-2000:]


@pytest.mark.timeout(120)
@pytest.mark.xdist_group("cpu_bound_loopback")
def test_a_vehicle_restarted_under_the_daemon_is_heard_released_and_never_armed():
    # the restarted vehicle is disarmed in MANUAL: someone else's act, whatever the daemon saw of the restart (a
    # link loss, or a reconnect inside the link timeout); before, a reconnect after a link loss was answered by
    # a mode and an arm command sent before the vehicle's first HEARTBEAT
    from support.processes import Proc, ServeProc, child_env

    args = ("--plant", "kinematic", "--gcs", "none", "--realtime")
    first = ServeProc(*args, "--listen", "tcpin:127.0.0.1:0")
    port = first.companion_port
    argv = ["daemon", "--connect", f"tcp:127.0.0.1:{port}", "--engage", "--heartbeat-wait", "30"]
    d = Proc([sys.executable, "-m", "fcbridge.cli", *argv], env=child_env())
    second = None
    try:
        d.wait_text("FCB: engaged", 45.0)
        time.sleep(3.0)
        assert first.report()["counters"]["targets_accepted"] > 100
        mark = d.mark()
        second = ServeProc(*args, "--listen", f"tcpin:127.0.0.1:{port}")
        d.wait_text(r"FCB: (in MANUAL|disarmed): released", 15.0, start=mark)
        time.sleep(2.0)
        new = second.report()
        assert new["counters"]["commands"] == 0, new["counters"]  # neither a mode nor an arm command
        assert "FCB: engaged" not in d.text[mark:] and "re-engaged" not in d.text[mark:]
    finally:
        d.stop(15.0)
        for v in (first, second):
            if v is not None:
                v.stop()
