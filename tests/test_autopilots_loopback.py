"""End to end on loopback, in real time: `fcbridge daemon --autopilot X` flies `fcbridge sim --autopilot X` (the
ArduPlane personality over TCP as SITL serves it, PX4 over UDP) from a turn away from the reference to the
references, through that autopilot's own target handling, stream rates and pitch loop."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from fcbridge.link.framing import MavCodec
from fcbridge.link.tlog import read_tlog
from support.processes import REPO, Proc, ServeProc, child_env, stop_quietly, url_port

pytestmark = [pytest.mark.loopback, pytest.mark.timeout(180)]

# a climbing right turn 60° off the reference course (issue #10's acceptance case) at the default scenario's
# disturbance, the paper's L = 0.5: the pitch outer loop's rate feed-forward and k_γ = 2 hold γ to ≈ 0.85° at
# worst over the seeds and airspeeds tests/test_autopilots_in_process.py flies (1.03° before, on loopback)
_START = (
    "--set",
    "scenario.course0_deg=60",
    "--set",
    "scenario.flight_path0_deg=8",
    "--set",
    "scenario.roll0_deg=20",
)
_FLY_S = 40.0


def _course_and_flight_path(tlog) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_s, χ, γ) of every GLOBAL_POSITION_INT the daemon received, from its tlog."""
    rx = MavCodec(255, 190)
    t, chi, gamma = [], [], []
    for stamp_s, frame in read_tlog(tlog.read_bytes()):
        for m in rx.decode(frame):
            if m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcComponent() == 1:
                t.append(stamp_s)
                chi.append(math.atan2(m.vy, m.vx))
                gamma.append(math.atan2(-m.vz, math.hypot(m.vx, m.vy)))
    return np.array(t), np.array(chi), np.array(gamma)


@pytest.mark.parametrize(
    "autopilot, listen, connect",
    [
        ("ardupilot", "tcpin:127.0.0.1:0", "tcp:127.0.0.1:{port}"),
        ("px4", "udpin:127.0.0.1:0", "udpout:127.0.0.1:{port}"),
    ],
)
def test_daemon_flies_the_autopilot_to_the_references_and_holds_them(tmp_path, autopilot, listen, connect):
    vehicle = ServeProc(
        "--autopilot",
        autopilot,
        "--realtime",
        "--listen",
        listen,
        "--gcs",
        "none",
        "--duration",
        str(_FLY_S + 30.0),
        *_START,
    )
    tlog = tmp_path / "daemon.tlog"
    daemon = None
    try:
        url = connect.format(port=url_port(vehicle.ports["companion"]))
        daemon = Proc(
            [
                sys.executable,
                "-m",
                "fcbridge.cli",
                "daemon",
                "--connect",
                url,
                "--autopilot",
                autopilot,
                "--engage",
                "--duration",
                str(_FLY_S),
                "--tlog",
                str(tlog),
                *_START,
            ],
            env=child_env(),
            cwd=REPO,
        )
        assert daemon.p.wait(timeout=_FLY_S + 60.0) == 0, daemon.text[-2000:]
    finally:
        if daemon is not None:
            stop_quietly(daemon)
        stop_quietly(vehicle)
    assert "engaged" in daemon.text, daemon.text[-2000:]
    t, chi, gamma = _course_and_flight_path(tlog)
    assert t.size > 0 and t[-1] - t[0] > _FLY_S - 5.0
    last = t >= t[-1] - 5.0
    # the references are χ = 0, γ = 0: within 2° and 1° over the last 5 s
    assert np.degrees(np.abs(chi[last])).max() < 2.0, np.degrees(chi[last]).round(2)
    assert np.degrees(np.abs(gamma[last])).max() < 1.0, np.degrees(gamma[last]).round(2)
    # and it did fly the turn back (the vehicle reports itself parked, χ = 0, until it is armed)
    assert np.degrees(np.abs(chi)).max() > 30.0
