"""Link faults between the real daemon and vehicle processes through a loopback UDP relay (real sockets):
blackout, loss, delay, duplication and reordering."""

import math
import socket
import threading
import time

import numpy as np
import pytest

from fcbridge.link.framing import MavCodec
from fcbridge.link.tlog import read_tlog
from support.mavlink import drain, gcs_client, wait_msg
from support.processes import daemon as _daemon
from support.processes import start_vehicle

pytestmark = [pytest.mark.loopback, pytest.mark.timeout(90)]


class UdpRelay:
    """daemon ⇄ relay ⇄ vehicle. Each datagram may be dropped, delayed, duplicated or held back one
    slot (reordered); `blackout` drops everything in both directions."""

    def __init__(self, vehicle_port: int, *, drop=0.0, dup=0.0, reorder=0.0, delay_s=0.0, seed=0):
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the daemon connects here
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.port = self.front.getsockname()[1]
        self.vehicle = ("127.0.0.1", vehicle_port)
        self.daemon = None
        self.drop, self.dup, self.reorder, self.delay_s = drop, dup, reorder, delay_s
        self.rng = np.random.default_rng(seed)
        self.blackout = False
        self.stats = {"forwarded": 0, "dropped": 0, "duplicated": 0, "reordered": 0}
        self._held = {}
        self._queue = []  # (release time, socket, data, addr)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _emit(self, sock, data, addr):
        if self.blackout or self.rng.random() < self.drop:
            self.stats["dropped"] += 1
            return
        copies = 2 if self.rng.random() < self.dup else 1
        self.stats["duplicated"] += copies - 1
        key = id(sock)
        if key in self._held:
            held = self._held.pop(key)
            out = [data] * copies + [held]  # the held datagram goes out after a newer one
        elif self.rng.random() < self.reorder:
            self._held[key] = data
            self.stats["reordered"] += 1
            return
        else:
            out = [data] * copies
        for d in out:
            self._queue.append((time.monotonic() + self.delay_s, sock, d, addr))

    def _run(self):
        import select

        while not self._stop.is_set():
            r, _, _ = select.select([self.front, self.back], [], [], 0.005)
            for s in r:
                data, addr = s.recvfrom(65535)
                if s is self.front:
                    self.daemon = addr
                    self._emit(self.back, data, self.vehicle)
                elif self.daemon is not None:
                    self._emit(self.front, data, self.daemon)
            now = time.monotonic()
            due = [q for q in self._queue if q[0] <= now]
            self._queue = [q for q in self._queue if q[0] > now]
            for _, sock, d, addr in due:
                sock.sendto(d, addr)
                self.stats["forwarded"] += 1

    def close(self):
        self._stop.set()
        self._thread.join(2)
        self.front.close()
        self.back.close()


def _targets(tlog):
    rx = MavCodec(255, 190)
    out = []
    for ts, frame in read_tlog(tlog.read_bytes()):
        for m in rx.decode(frame):
            if m.get_type() in ("SET_ATTITUDE_TARGET", "ATTITUDE"):
                out.append((ts, m))
    return out


def test_two_second_blackout_falls_back_and_resumes_without_a_jump(mavutil, procs, tmp_path):
    gcs, gport = gcs_client(mavutil)
    v = start_vehicle(realtime=True, gcs_url=f"udpout:127.0.0.1:{gport}")
    procs.append(v)
    relay = UdpRelay(v.companion_port)
    tlog = tmp_path / "daemon.tlog"
    d = _daemon(relay.port, "--engage", "--tlog", str(tlog))
    procs.append(d)
    try:
        wait_msg(gcs, "STATUSTEXT", timeout=20.0, src_comp=191, cond=lambda m: "engaged" in m.text)
        time.sleep(1.5)  # fly a while: the roll target is far from wings level now
        relay.blackout = True
        t0 = time.monotonic()
        st = wait_msg(gcs, "STATUSTEXT", timeout=3.0, cond=lambda m: "timeout" in m.text.lower())
        assert time.monotonic() - t0 < 0.5 + 0.3, st.text  # the 0.5 s per-axis timeout, plus delivery
        # wings level well within the 2 s blackout
        wait_msg(gcs, "ATTITUDE", timeout=1.5, cond=lambda m: abs(m.roll) < math.radians(3))
        time.sleep(max(0.0, 2.0 - (time.monotonic() - t0)))
        relay.blackout = False
        wait_msg(gcs, "STATUSTEXT", timeout=5.0, src_comp=191, cond=lambda m: "re-engaged" in m.text)
        time.sleep(1.0)
    finally:
        d.stop(10.0)
        relay.close()
    assert "link to vehicle lost" in d.text
    # around the gap: the first target after it starts at the attitude the vehicle reports (bumpless)
    seq = _targets(tlog)
    tgts = [(ts, m) for ts, m in seq if m.get_type() == "SET_ATTITUDE_TARGET"]
    gaps = [i for i in range(1, len(tgts)) if tgts[i][0] - tgts[i - 1][0] > 1.0]
    assert len(gaps) == 1
    first_after = tgts[gaps[0]]
    att_before = [m for ts, m in seq if m.get_type() == "ATTITUDE" and ts <= first_after[0]][-1]
    q = first_after[1].q
    roll_cmd = math.atan2(2 * (q[0] * q[1] + q[2] * q[3]), 1 - 2 * (q[1] ** 2 + q[2] ** 2))
    assert abs(roll_cmd - att_before.roll) <= math.radians(60) * 0.02 + 1e-3


def test_lossy_duplicating_reordering_link_keeps_control_finite_and_converging(mavutil, procs, tmp_path):
    gcs, gport = gcs_client(mavutil)
    v = start_vehicle(realtime=True, gcs_url=f"udpout:127.0.0.1:{gport}")
    procs.append(v)
    relay = UdpRelay(v.companion_port, drop=0.05, dup=0.05, reorder=0.05, delay_s=0.002, seed=3)
    tlog = tmp_path / "daemon.tlog"
    d = _daemon(relay.port, "--engage", "--tlog", str(tlog))
    procs.append(d)
    try:
        # the daemon's own log, not its STATUSTEXT: that one message crosses the 5 %-loss relay once
        d.wait_text("engaged, controller running", timeout=20.0)
        time.sleep(8.0)
    finally:
        d.stop(10.0)
        relay.close()
    assert relay.stats["dropped"] > 0 and relay.stats["duplicated"] > 0 and relay.stats["reordered"] > 0
    tg = [m for _, m in _targets(tlog) if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert len(tg) > 300
    assert all(all(math.isfinite(c) for c in m.q) and math.isfinite(m.body_pitch_rate) for m in tg)
    # never two targets for one telemetry time (duplicates and late copies are not acted on twice)
    times = [m.time_boot_ms for m in tg]
    assert len(times) == len(set(times))
    late = [m for m in drain(gcs, 0.3) if m.get_type() == "ATTITUDE"]
    att = late[-1]
    assert abs(att.roll) < math.radians(45) and math.isfinite(att.yaw), d.text[-3000:]


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_a_vehicle_at_its_default_1_hz_before_the_stream_request_is_not_lost_every_second(procs, autopilot):
    # ArduPlane sends its stream groups at 1 Hz until the daemon asks for more (once it knows the autopilot):
    # the 0.5 s link timeout made the link flap lost / up each second while it waited
    v = start_vehicle(realtime=True, autopilot=autopilot)
    procs.append(v)
    d = _daemon(v.companion_port, "--autopilot", "auto", "--engage")
    procs.append(d)
    d.wait_text(r"FCB: engaged", 30.0)
    time.sleep(1.0)
    assert "link to vehicle lost" not in d.text, d.text[-2000:]
    assert d.text.count("FCB: link to vehicle up") == 1, d.text[-2000:]
