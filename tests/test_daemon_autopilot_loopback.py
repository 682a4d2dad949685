"""Loopback test of the daemon process against a scripted ArduPlane-like autopilot over UDP, in real time."""

import heapq
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from support.mavlink_peer import PeerConfig, ScriptedAutopilot

pytestmark = pytest.mark.loopback
REPO = Path(__file__).resolve().parents[1]


# the harness's own loop stalled this long (a loaded machine): the daemon rightly held on stale telemetry and
# the peer then flew the backlog of targets at once, so the flight says nothing about the daemon (stale_after_s 0.3 s)
HARNESS_STALL_S = 0.2


def _fly(
    autopilot: str, log_path: Path, *, silent_after_targets: int | None = None
) -> tuple[int, str, ScriptedAutopilot, float]:
    """One real-time flight of the daemon process against the scripted peer: (exit code, daemon log, peer, the
    longest gap between two iterations of this loop after the first target). silent_after_targets: the peer
    falls silent for good (a lost link) once it has received that many targets."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    port = sock.getsockname()[1]
    log = open(log_path, "w")  # noqa: SIM115 - closed below
    d = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "fcbridge.cli",
            "-v",
            "daemon",
            "--connect",
            f"udpout:127.0.0.1:{port}",
            "--engage",
            "--duration",
            "14",
            "--heartbeat-wait",
            "30",
            "--set",
            "scenario.course0_deg=60",
            "--set",
            "scenario.flight_path0_deg=8",
            "--set",
            "scenario.roll0_deg=20",
        ],
        cwd=REPO,
        stdout=log,
        stderr=subprocess.STDOUT,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    peer = ScriptedAutopilot(
        PeerConfig(
            autopilot=autopilot,
            armed=False,
            latency_s=(0.0, 0.0),
            initial_mode=5 if autopilot == "ardupilot" else 3 << 16,
        )
    )
    queue: list[tuple[float, int, bytes]] = []
    seq, addr, last, stall = 0, None, None, 0.0
    try:
        deadline = time.monotonic() + 75.0
        while d.poll() is None and time.monotonic() < deadline:
            now = time.monotonic()
            if last is not None and peer.targets:
                stall = max(stall, now - last)
            last = now
            if silent_after_targets is not None and len(peer.targets) >= silent_after_targets:
                peer.silent = True
                queue.clear()  # nothing already queued reaches the daemon either
            while True:
                try:
                    data, addr = sock.recvfrom(65536)
                except BlockingIOError:
                    break
                if peer.silent:
                    continue
                for at, reply in peer.receive(data, now):
                    heapq.heappush(queue, (at, seq, reply))
                    seq += 1
            if addr is not None:  # the daemon speaks first; the peer answers where it heard it
                for at, out in peer.step(now):
                    heapq.heappush(queue, (at, seq, out))
                    seq += 1
                while queue and queue[0][0] <= now:
                    sock.sendto(heapq.heappop(queue)[2], addr)
            time.sleep(0.002)
        rc = d.wait(timeout=10)
    finally:
        if d.poll() is None:
            d.kill()
            d.wait()
        log.close()
        sock.close()
    return rc, log_path.read_text(), peer, stall


@pytest.mark.timeout(90)
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_the_daemon_process_flies_a_scripted_autopilot_on_its_own_clock(autopilot, tmp_path):
    rc, text, peer, stall = _fly(autopilot, tmp_path / "daemon.log")
    if stall > HARNESS_STALL_S:  # this machine, not the daemon, disturbed the flight: fly it once more
        rc, text, peer, stall = _fly(autopilot, tmp_path / "daemon-again.log")
    assert rc == 0, text[-3000:]
    assert f"autopilot profile {autopilot}" in text and "engaged" in text
    asked = {int(x[1]) for _, k, x in peer.log if k == "command" and x[0] == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL}
    assert mavlink.MAVLINK_MSG_ID_ATTITUDE in asked and mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT in asked
    h = np.array(peer.history)
    tail = h[h[:, 0] >= h[-1, 0] - 4.0]
    chi, gamma = np.degrees(np.abs(tail[:, 1])).max(), np.degrees(np.abs(tail[:, 2])).max()
    assert chi < 2.0 and gamma < 1.0, (chi, gamma, f"harness stall {stall:.3f} s", text[-2000:])
    # targets streamed at the control rate, far inside ArduPlane's 3 s (and PX4's 0.5 s) timeouts
    times = np.array([t for t, _ in peer.targets])
    assert np.diff(times[times > times[0] + 3.0]).max() < 0.3, f"harness stall {stall:.3f} s"
    assert math.isfinite(peer.chi)


@pytest.mark.timeout(90)
def test_a_timed_flight_ends_with_a_clear_message_when_the_link_is_lost(tmp_path):
    rc, text, peer, _ = _fly("ardupilot", tmp_path / "daemon.log", silent_after_targets=300)
    assert peer.silent and "engaged" in text
    assert rc == 1, text[-3000:]
    assert "was lost after engagement" in text and "without --duration the daemon waits" in text, text[-2000:]
    # it ended on the lost link (0.5 s after the silence), not at the end of its 14 s
    assert "daemon stopping" in text and "FCB: stopping" not in text, text[-2000:]
