"""Short seeded fuzz corpus through the daemon's and the vehicle's MAVLink input paths (the long run is
tools/fuzz.py): nothing raises, and nothing non-finite is ever sent."""

import math
import os
import select
import threading
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fcbridge.config import Config
from fcbridge.daemon import ControllerDaemon, DaemonOptions
from fcbridge.link.framing import MavCodec
from fcbridge.link.fuzz import hostile_datagrams, hostile_stream
from fcbridge.link.transports.tcp import TcpServer
from sim.plants.kinematic import aircraft_from_config
from sim.vehicle.config import VehicleConfig
from sim.vehicle.core import VehicleCore
from sim.vehicle.links import Link
from support.fakes import CaptureLink
from support.mavlink import engaged_telemetry


def _assert_finite_targets(frames: list[bytes], stream: bool = False) -> int:
    rx = MavCodec(255, 190, nonfinite_allowed={})
    n = 0
    for f in frames:
        for m in rx.decode_stream(f) if stream else rx.decode(f):
            if m.get_type() in ("SET_ATTITUDE_TARGET", "ATTITUDE_TARGET"):
                n += 1
                assert all(math.isfinite(c) for c in m.q) and math.isfinite(m.body_pitch_rate)
                assert math.isfinite(m.thrust)
            if m.get_type() == "NAMED_VALUE_FLOAT":
                assert math.isfinite(m.value)
    # and every frame sent is a well-formed MAVLink frame
    assert rx.counters().dropped["bad_crc"] == 0 and rx.counters().dropped["bad_prefix"] == 0
    return n


@pytest.fixture(scope="module")
def daemon():
    return ControllerDaemon(Config(), DaemonOptions(), link=CaptureLink())


@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_daemon_survives_hostile_corpus_and_sends_only_finite_targets(daemon, seed):
    link = daemon.link
    link.sent.clear()
    good = MavCodec(1, 1)
    t = 500_000 * seed
    for i, dg in enumerate(hostile_datagrams(seed, 3000)):
        daemon.process_datagram(dg)
        if i % 10 == 0:  # keep real telemetry flowing so the control path runs between the garbage
            t += 10
            for f in engaged_telemetry(good, t):
                daemon.process_datagram(f)
    assert _assert_finite_targets(link.sent) > 50
    dropped = daemon.codec.counters().dropped
    assert sum(dropped.values()) > 100


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(min_size=0, max_size=400))
def test_daemon_survives_arbitrary_bytes(daemon, data):
    daemon.process_datagram(data)
    daemon.process_datagram(b"\xfd" + data)  # MAVLink 2 magic in front: exercises the frame parser


@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.parametrize("seed", [4, 5])
def test_vehicle_survives_hostile_corpus_on_both_links(seed):
    cfg = Config()
    core = VehicleCore(VehicleConfig(gcs_url="udpout:127.0.0.1:14550"), aircraft_from_config(cfg))
    sent: list[bytes] = []
    boot = 0.0
    for i, dg in enumerate(hostile_datagrams(seed, 3000)):
        boot += 0.001
        link = Link.COMPANION if i % 2 else Link.GCS
        sent += [o.frame for o in core.receive(link, dg, boot_s=boot, wall_s=boot)]
        if i % 50 == 0:
            sent += [o.frame for o in core.service(boot_s=boot, wall_s=boot)]
            sent += [o.frame for o in core.step_physics(0.01, boot_s=boot, wall_s=boot)]
    _assert_finite_targets(sent)
    st_ = core.aircraft_state
    assert all(math.isfinite(v) for v in (st_.roll_rad, st_.course_rad, st_.flight_path_rad, st_.load_factor))


def _daemon_on(url: str) -> ControllerDaemon:
    return ControllerDaemon(Config(), DaemonOptions(connect_url=url, heartbeat_wait_s=30.0))


def _feed_stream(seed: int, write, drain, chunks: int = 1500) -> None:
    """The hostile stream with real telemetry woven in, written through ``write``; ``drain`` reads
    what the daemon sends meanwhile."""
    good = MavCodec(1, 1)
    t = 700_000 * seed
    for i, chunk in enumerate(hostile_stream(seed, chunks)):
        write(chunk)
        if i % 10 == 0:
            t += 10
            write(b"".join(engaged_telemetry(good, t)))
        drain()


def test_daemon_survives_a_hostile_byte_stream_and_sends_only_finite_targets():
    daemon = ControllerDaemon(Config(), DaemonOptions(), link=CaptureLink(is_stream=True))
    good = MavCodec(1, 1)
    t = 10_000
    for i, chunk in enumerate(hostile_stream(8, 3000)):
        daemon.process_datagram(chunk, connection=1)
        if i % 10 == 0:
            t += 10
            daemon.process_datagram(b"".join(engaged_telemetry(good, t)), connection=1)
        assert daemon.codec.stream_pending_bytes <= 280
    assert _assert_finite_targets(daemon.link.sent) > 50
    assert sum(daemon.codec.counters().dropped.values()) > 100


def _run_in_thread(daemon: ControllerDaemon) -> tuple[threading.Thread, list]:
    errors: list = []

    def body() -> None:
        try:
            daemon.run()
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            errors.append(exc)

    th = threading.Thread(target=body, daemon=True)
    th.start()
    return th, errors


@pytest.mark.loopback
@pytest.mark.timeout(120)
def test_daemon_survives_a_hostile_tcp_stream():
    server = TcpServer("tcpin:127.0.0.1:0")
    daemon = _daemon_on(f"tcp:127.0.0.1:{server.local_address[1]}")
    th, errors = _run_in_thread(daemon)
    received: list[bytes] = []
    try:
        deadline = time.monotonic() + 20.0
        while server.peer is None and time.monotonic() < deadline:
            server.recv(timeout_s=0.05)
        assert server.peer is not None

        def write(data: bytes) -> None:
            while not server.send(data):  # the daemon reads slower than we write: wait for it
                received.extend(d.data for d in server.recv_all())
                time.sleep(0.001)

        _feed_stream(6, write, lambda: received.extend(d.data for d in server.recv_all()))
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            d = server.recv(timeout_s=0.05)
            if d is not None:
                received.append(d.data)
        assert th.is_alive() and not errors
    finally:
        daemon.stop()
        th.join(timeout=10)
        server.close()
    assert not errors
    assert _assert_finite_targets([b"".join(received)], stream=True) > 20
    assert daemon.codec.counters().dropped_total > 100 and daemon.link.counters().connects == 1


@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a POSIX pseudo-terminal")
@pytest.mark.timeout(120)
def test_daemon_survives_a_hostile_serial_stream_on_a_pty():
    master, slave = os.openpty()
    daemon = _daemon_on(f"serial:{os.ttyname(slave)}:115200")
    th, errors = _run_in_thread(daemon)
    received = bytearray()

    def drain() -> None:
        while select.select([master], [], [], 0)[0]:
            received.extend(os.read(master, 65536))

    def write(data: bytes) -> None:
        view = memoryview(data)
        while view:
            _, w, _ = select.select([], [master], [], 0.05)
            if w:
                view = view[os.write(master, view[:1024]) :]
            drain()

    try:
        _feed_stream(9, write, drain, chunks=800)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            drain()
            time.sleep(0.01)
        assert th.is_alive() and not errors
    finally:
        daemon.stop()
        th.join(timeout=10)
        os.close(master)
        os.close(slave)
    assert not errors
    assert _assert_finite_targets([bytes(received)], stream=True) > 10
    assert daemon.codec.counters().dropped_total > 50


def _vehicle_takes_streams() -> bool:
    import inspect

    return "stream" in inspect.signature(VehicleCore.receive).parameters


@pytest.mark.skipif(
    not _vehicle_takes_streams(), reason="VehicleCore.receive(stream=, connection=) comes with the sim/vehicle/ package"
)
@pytest.mark.timeout(120)
def test_vehicle_survives_a_hostile_byte_stream_on_both_links():
    cfg = Config()
    core = VehicleCore(VehicleConfig(gcs_url="udpout:127.0.0.1:14550"), aircraft_from_config(cfg))
    sent: list[bytes] = []
    boot = 0.0
    for i, chunk in enumerate(hostile_stream(12, 3000)):
        boot += 0.001
        link = Link.COMPANION if i % 2 else Link.GCS
        sent += [o.frame for o in core.receive(link, chunk, boot_s=boot, wall_s=boot, stream=True, connection=1)]
        if i % 50 == 0:
            sent += [o.frame for o in core.service(boot_s=boot, wall_s=boot)]
            sent += [o.frame for o in core.step_physics(0.01, boot_s=boot, wall_s=boot)]
    _assert_finite_targets(sent)
    st_ = core.aircraft_state
    assert all(math.isfinite(v) for v in (st_.roll_rad, st_.course_rad, st_.flight_path_rad, st_.load_factor))
