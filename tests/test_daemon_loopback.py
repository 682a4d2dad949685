"""Loopback tests of the controller daemon process: MAVProxy on component 191, signals, hostile input."""

import ast
import math
import os
import re
import signal
import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.link.framing import MavCodec
from fcbridge.link.tlog import read_tlog
from support.mavlink import gcs_client, named_values, named_values_so_far, tlog_messages, wait_msg
from support.mavproxy import MAVPROXY, mavproxy, quit_mavproxy, reply_to
from support.processes import daemon as _daemon
from support.processes import start_vehicle, url_port, wait_until

pytestmark = pytest.mark.loopback


def _fetch_controller_params(mp) -> None:
    """MAVProxy pointed at component 191 (the daemon), its 16 parameters fetched."""
    mp.wait_text(r"Detected vehicle 1:191", 20.0)
    reply_to(mp, "set target_component 191", r"change target_component 191", 10.0)
    reply_to(mp, "param fetch", r"Received 16 parameters", 20.0)


def _with_mavproxy(procs, tmp_path, *daemon_args: str, param_ftp: bool = False, **vehicle: str):
    """A real-time vehicle (``vehicle``: VehicleArgs fields), the daemon on its companion port and MAVProxy on its
    ground-station port, each in ``procs``: (vehicle, daemon, MAVProxy)."""
    v = start_vehicle(realtime=True, gcs_url="udpin:127.0.0.1:0", **vehicle)
    procs.append(v)
    d = _daemon(v.companion_port, *daemon_args)
    procs.append(d)
    mp = mavproxy(url_port(v.ports["gcs"]), tmp_path, param_ftp=param_ftp)
    procs.append(mp)
    return v, d, mp


@pytest.mark.timeout(120)
@pytest.mark.skipif(not MAVPROXY.exists(), reason="mavproxy.py is not installed in this venv")
def test_mavproxy_reads_and_sets_controller_parameters_on_component_191(procs, tmp_path):
    tlog = tmp_path / "daemon.tlog"
    # the ground station hands over (its GUIDED): a hand-over the daemon only takes with engage_on = any
    _, d, mp = _with_mavproxy(procs, tmp_path, "--tlog", str(tlog), "--set", "autopilot.engage_on=any")
    mp.wait_text(r"Detected vehicle 1:1", 30.0)
    mark = len(mp.text)
    mp.write("mode GUIDED")
    mp.wait_text(r"GUIDED", 10.0, start=mark)
    mark = len(mp.text)
    mp.write("arm throttle")
    mp.wait_text(r"(?i)armed|ARM_DISARM: ACCEPTED|Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED", 10.0, start=mark)
    _fetch_controller_params(mp)
    # the daemon flies (and reports) its gains once engaged; its own log, not MAVProxy's: MAVProxy prints only its
    # target component's STATUSTEXT, and the daemon may engage before the switch to 191 above
    d.wait_text(r"FCB: engaged", 20.0)
    mark = len(mp.text)
    mp.write("param show FCB_KP11")
    m = mp.wait_text(r"FCB_KP11\s+([-0-9.]+)", 10.0, start=mark)
    old = float(m.group(1))
    assert old == pytest.approx(3.774, abs=0.01)
    mark = len(mp.text)
    mp.write("param set FCB_KP11 3.0")
    mp.wait_text(r"new gains applied", 10.0, start=mark)
    mark = len(mp.text)
    mp.write("param show FCB_KP11")
    mp.wait_text(r"FCB_KP11\s+3(\.0+)?\b", 10.0, start=mark)
    # the daemon publishes the gain it flies at 5 Hz: wait until its tlog shows it flying the new one
    wait_until(
        lambda: named_values_so_far(tlog, "KP11")[-1:] == [pytest.approx(3.0, abs=1e-6)],
        10.0,
        "the daemon's tlog showing KP11 = 3.0",
    )
    quit_mavproxy(mp)
    d.stop(10.0)
    kp = named_values(tlog, "KP11")
    assert kp and kp[0] == pytest.approx(old, abs=1e-3), d.text[-3000:]
    assert kp[-1] == pytest.approx(3.0, abs=1e-6), "the daemon did not fly the gain the ground station set"
    # each report's stage-2 step holds its solve (both 0 on a tick that held)
    steps = list(zip(named_values(tlog, "STAGE2_MS"), named_values(tlog, "SOLVE_MS")))
    assert steps and all(s2 >= sv >= 0.0 for s2, sv in steps) and any(s2 > sv > 0.0 for s2, sv in steps)


@pytest.mark.timeout(120)
@pytest.mark.skipif(not MAVPROXY.exists(), reason="mavproxy.py is not installed in this venv")
def test_mavproxy_sets_fcb_mode_on_a_px4_and_reads_the_autopilots_integers_bytewise(procs, tmp_path):
    # MAVProxy decodes the autopilot's integers bytewise on a PX4 but sends component 191's by C cast (it keeps
    # the autopilot type per component): the daemon takes FCB_MODE 1.0 as 1 there and echoes it so
    _, d, mp = _with_mavproxy(procs, tmp_path, autopilot="px4")
    mp.wait_text(r"online system 1", 30.0)
    # fetched again: MAVProxy may ask before it has the autopilot's HEARTBEAT, and so decode them as C cast
    reply_to(mp, "param fetch", r"Received \d+ parameters", 20.0)
    reply_to(mp, "param show NAV_RCL_ACT", r"NAV_RCL_ACT\s+2(?![.\de])", 10.0)  # PX4's default (Return), bytewise
    _fetch_controller_params(mp)
    mark = len(mp.text)
    mp.write("param set FCB_MODE 1")
    d.wait_text(r"FCB: controller mode fixed_k", 10.0)
    mp.write("param show FCB_MODE")
    mp.wait_text(r"FCB_MODE\s+1(\.0+)?\b", 10.0, start=mark)
    assert "Failed to set FCB_MODE" not in mp.text[mark:]
    quit_mavproxy(mp)


@pytest.mark.timeout(120)
@pytest.mark.skipif(not MAVPROXY.exists(), reason="mavproxy.py is not installed in this venv")
def test_mavproxy_as_it_comes_asks_for_mavftp_first_and_is_refused_at_once(procs, tmp_path):
    _, _, mp = _with_mavproxy(procs, tmp_path, param_ftp=True)
    mp.wait_text(r"Detected vehicle 1:1", 30.0)
    # MAVProxy asks the vehicle for @PARAM/param.pck first: refused, it fetches the parameters at once, without
    # waiting out its FTP timeouts (≈ 7.5 s each, with a "request timed out" line)
    mp.wait_text(r"Received \d+ parameters", 20.0)
    assert "request timed out" not in mp.text
    mp.wait_text(r"Detected vehicle 1:191", 20.0)
    mark = len(mp.text)
    mp.write("set target_component 191")
    mp.wait_text(r"change target_component 191", 10.0, start=mark)
    mark = len(mp.text)
    mp.write("ftp list /")  # to component 191 only: the vehicle does not answer it, the daemon does
    mp.wait_text(r"opcode:129 req_opcode:(3|16) .*\[10\]", 10.0, start=mark)  # NAK of the listing: not found
    mark = len(mp.text)
    mp.write("param fetch")
    mp.wait_text(r"Received 16 parameters", 20.0, start=mark)
    assert "request timed out" not in mp.text
    quit_mavproxy(mp)


def _engaged_daemon(mavutil, procs, tmp_path):
    """A real-time vehicle and `fcbridge daemon --engage` flying it: (ground-station connection, daemon, its tlog)."""
    gcs, gport = gcs_client(mavutil)
    v = start_vehicle(realtime=True, gcs_url=f"udpout:127.0.0.1:{gport}")
    procs.append(v)
    tlog = tmp_path / "daemon.tlog"
    d = _daemon(v.companion_port, "--engage", "--tlog", str(tlog))
    procs.append(d)
    wait_msg(gcs, "STATUSTEXT", timeout=20.0, src_comp=191, cond=lambda m: "engaged" in m.text)
    return gcs, d, tlog


@pytest.mark.timeout(120)
def test_designs_a_ground_station_change_asks_for_run_while_the_daemon_flies_on(mavutil, procs, tmp_path):
    gcs, d, tlog = _engaged_daemon(mavutil, procs, tmp_path)

    def param_set(name, value):
        gcs.mav.param_set_send(1, 191, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)

    def status(text, timeout):
        return wait_msg(gcs, "STATUSTEXT", timeout=timeout, src_comp=191, cond=lambda m: text in m.text).text

    # a gain the ground station sets flies at once, uncertified, until its region is designed
    param_set("FCB_KP11", 3.2)
    status("designing a region", 10.0)
    status("region designed for these gains", 60.0)
    status("certified for d=0", 10.0)
    # a new gain bound: the gains flown so far fly on while the new ones are designed
    param_set("FCB_KMAX", 4.5)
    status("redesigning for kmax 4.5", 10.0)
    status("gains redesigned for kmax 4.5", 60.0)
    time.sleep(0.5)
    d.stop(10.0)
    rows = tlog_messages(tlog)
    texts = [(t, m.text) for t, m in rows if m.get_type() == "STATUSTEXT"]
    t0 = next(t for t, x in texts if "redesigning" in x)
    t1 = next(t for t, x in texts if "gains redesigned" in x)
    sent = [t for t, m in rows if m.get_type() == "SET_ATTITUDE_TARGET" and t0 - 0.1 <= t <= t1 + 0.1]
    assert len(sent) >= 3, (t1 - t0, len(sent))
    # a design in the loop held it for 0.5 s and more; beside it, targets keep their control period
    assert max(np.diff(sent)) < 0.25, (t1 - t0, max(np.diff(sent)))


@pytest.mark.timeout(60)
def test_stopping_the_daemon_is_noticed_by_the_vehicle_and_reported_to_the_gcs(mavutil, procs, tmp_path):
    gcs, d, tlog = _engaged_daemon(mavutil, procs, tmp_path)
    wait_msg(gcs, "ATTITUDE", timeout=3.0, cond=lambda m: abs(m.roll - math.pi / 3) > 0.05)  # it flies
    d.stop(5.0)
    assert d.p.returncode == 0, d.text
    t_stop = time.monotonic()
    st = wait_msg(
        gcs,
        "STATUSTEXT",
        timeout=5.0,
        src_comp=None,
        cond=lambda m: "lost" in m.text.lower() or "timeout" in m.text.lower(),
    )
    assert time.monotonic() - t_stop < 2.0, st.text
    # wings level: the vehicle's roll heads to zero once targets stop
    wait_msg(gcs, "ATTITUDE", timeout=4.0, cond=lambda m: abs(m.roll) < math.radians(5))
    assert tlog.stat().st_size > 0  # flushed on SIGTERM
    assert any(True for _ in read_tlog(tlog.read_bytes()))


@pytest.mark.timeout(60)
def test_garbage_to_the_daemon_is_dropped_and_no_non_finite_target_is_sent(procs, tmp_path):
    # a fake vehicle: the test owns the daemon's peer socket and feeds it hostile input
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)
    port = sock.getsockname()[1]
    d = _daemon(port, "--heartbeat-wait", "20")
    procs.append(d)
    sock.settimeout(20.0)
    _, peer = sock.recvfrom(4096)  # the daemon speaks first
    sock.settimeout(0.2)
    veh = MavCodec(1, 1)
    rx = MavCodec(255, 190)
    mav = veh.mav
    rng = np.random.default_rng(7)

    def send(msg):
        sock.sendto(veh.encode(msg), peer)

    send(mav.heartbeat_encode(1, 3, 129 | 64 | 8, 15, 4))  # fixed wing, ArduPilot, armed, GUIDED
    for _ in range(30):
        sock.sendto(rng.integers(0, 256, size=int(rng.integers(1, 400)), dtype=np.uint8).tobytes(), peer)
    frame = veh.encode(mav.attitude_encode(0, 0.1, 0, 0, 0, 0, 0))
    sock.sendto(frame[:-4], peer)  # truncated
    targets = []
    for k in range(60):
        t = 1000 + 10 * k
        bad = k % 5 == 3
        nan = float("nan") if bad else 0.0
        send(mav.attitude_encode(t, 0.2 + nan, 0.1, 0.3, 0, 0, 0))
        # every 7th set: an absurd but encodable climb rate (327 m/s down) — must not produce NaN
        send(mav.global_position_int_encode(t, 0, 0, 100000, 100000, 2400, 600, -300 if k % 7 else 32767, 0))
        send(mav.scaled_imu_encode(t, 0, 0, -1000, 0, 0, 0, 0, 0, 0))
        send(mav.named_value_float_encode(t, b"JUNK", float("inf")))
        send(mav.attitude_encode(t, float("inf"), 0, 0, 0, 0, 0) if k % 11 == 5 else mav.system_time_encode(0, t))
        deadline = time.monotonic() + 0.05
        while time.monotonic() < deadline:
            try:
                data, _ = sock.recvfrom(4096)
            except TimeoutError:
                break
            for m in rx.decode(data):
                if m.get_type() == "SET_ATTITUDE_TARGET":
                    targets.append(m)
    assert d.p.poll() is None, "the daemon died on hostile input"
    assert targets, "no targets at all"
    for m in targets:
        assert all(math.isfinite(c) for c in m.q) and math.isfinite(m.body_pitch_rate) and math.isfinite(m.thrust)
    d.stop(5.0)
    counts = re.search(r"dropped input (\{.*\})", d.text)
    assert counts, d.text
    dropped = ast.literal_eval(counts.group(1))
    assert dropped.get("bad_prefix", 0) + dropped.get("bad_crc", 0) + dropped.get("truncated", 0) > 0
    assert dropped.get("non_finite", 0) > 0


@pytest.mark.timeout(60)
def test_stopping_the_vehicle_is_noticed_by_the_daemon_within_a_second(mavutil, procs, tmp_path):
    gcs, gport = gcs_client(mavutil)
    vt = tmp_path / "vehicle.tlog"
    v = start_vehicle(realtime=True, gcs_url=f"udpout:127.0.0.1:{gport}", tlog_path=str(vt))
    procs.append(v)
    d = _daemon(v.companion_port, "--engage")
    procs.append(d)
    wait_msg(gcs, "STATUSTEXT", timeout=20.0, src_comp=191, cond=lambda m: "engaged" in m.text)
    os.kill(v.pid, signal.SIGTERM)
    t_stop = time.monotonic()
    wait_msg(gcs, "STATUSTEXT", timeout=3.0, cond=lambda m: "Vehicle stopping" in m.text)
    wait_until(lambda: v.poll() is not None, 10.0, "the vehicle exiting on SIGTERM")
    d.wait_text(r"link to vehicle lost", 3.0)
    # the daemon's log line is stamped when it noticed; the test's own clock bounds it from above
    assert time.monotonic() - t_stop < 2.5
    assert vt.stat().st_size > 0 and any(True for _ in read_tlog(vt.read_bytes()))


@pytest.mark.timeout(60)
def test_garbage_on_the_ground_station_port_is_dropped_and_counted(mavutil, procs):
    gcs, gport = gcs_client(mavutil)
    v = start_vehicle(realtime=True, gcs_url=f"udpout:127.0.0.1:{gport}")
    procs.append(v)
    wait_msg(gcs, "HEARTBEAT", timeout=10.0)
    vehicle_addr = next(iter(gcs.clients))  # the vehicle's GCS-side socket
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = np.random.default_rng(3)
    try:
        for _ in range(50):
            raw.sendto(rng.integers(0, 256, size=int(rng.integers(1, 280)), dtype=np.uint8).tobytes(), vehicle_addr)
    finally:
        raw.close()
    gcs.mav.param_set_send(1, 1, b"ROLL_LIMIT_DEG", float("nan"), 9)
    gcs.mav.set_attitude_target_send(0, 1, 1, 5, [float("inf"), 0, 0, 0], 0, 0, 0, 0.5)
    status = wait_msg(gcs, "SYS_STATUS", timeout=5.0, cond=lambda m: m.errors_count2 > 0)
    assert status.errors_count2 > 0
    assert v.poll() is None
    gcs.mav.param_request_read_send(1, 1, b"ROLL_LIMIT_DEG", -1)
    pv = wait_msg(gcs, "PARAM_VALUE", timeout=5.0, cond=lambda m: m.param_id == "ROLL_LIMIT_DEG")
    assert math.isfinite(pv.param_value) and pv.param_value == pytest.approx(60.0)
