"""Tests for fcbridge.link.transports.serial on a real pseudo-terminal pair (os.openpty) standing in for a
flight controller's serial port."""

from __future__ import annotations

import os
import time

import pytest

from fcbridge.link.framing import MavCodec
from fcbridge.link.transports.base import wait_readable
from fcbridge.link.transports.registry import open_transport
from fcbridge.link.transports.serial import SerialTransport, SerialUrl, parse_serial_url

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a POSIX pseudo-terminal")


@pytest.fixture
def pty():
    master, slave = os.openpty()
    path = os.ttyname(slave)
    yield master, path
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


def _read_master(master: int, n: int, timeout_s: float = 3.0) -> bytes:
    import select

    got = bytearray()
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        r, _, _ = select.select([master], [], [], 0.05)
        if r:
            got += os.read(master, 4096)
    return bytes(got)


def _read_link(link, n: int, timeout_s: float = 3.0) -> bytes:
    got = bytearray()
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        d = link.recv(timeout_s=0.05)
        if d is not None:
            got += d.data
    return bytes(got)


@pytest.mark.parametrize(
    "url, expected",
    [
        ("serial:/dev/ttyACM0:115200", SerialUrl("/dev/ttyACM0", 115200)),
        ("serial:COM3:57600", SerialUrl("COM3", 57600)),
        ("serial:/dev/serial/by-id/usb-a:b:921600", SerialUrl("/dev/serial/by-id/usb-a:b", 921600)),
    ],
)
def test_parse_serial_urls_round_trip(url, expected):
    assert parse_serial_url(url) == expected and str(expected) == url


@pytest.mark.parametrize(
    "url",
    [
        "serial:/dev/ttyACM0",
        "serial::115200",
        "serial:/dev/ttyACM0:fast",
        "serial:/dev/ttyACM0:0",
        "serial:/dev/ttyACM0:-9600",
        "uart:/dev/ttyS0:9600",
    ],
)
def test_bad_serial_urls_raise_value_error_naming_the_url(url):
    with pytest.raises(ValueError) as e:
        parse_serial_url(url)
    assert repr(url) in str(e.value)


def test_missing_device_gives_a_clear_error(tmp_path):
    url = f"serial:{tmp_path / 'ttyNOPE'}:57600"
    with pytest.raises(OSError) as e:
        open_transport(url)
    assert url in str(e.value)


@pytest.mark.timeout(15)
def test_bytes_flow_both_ways_unchanged_over_the_pty(pty):
    master, path = pty
    with open_transport(f"serial:{path}:57600") as link:
        assert isinstance(link, SerialTransport) and link.is_stream
        assert link.peer == path and link.connection == 1 and link.bound_url == f"serial:{path}:57600"
        every_byte = bytes(range(256)) * 4  # raw mode: no CR/LF translation, no echo, no flow control bytes
        os.write(master, every_byte)
        assert _read_link(link, len(every_byte)) == every_byte
        assert link.send(every_byte)
        assert _read_master(master, len(every_byte)) == every_byte
        c = link.counters()
        assert c.bytes_received == c.bytes_sent == len(every_byte) and c.disconnects == 0


@pytest.mark.timeout(15)
def test_wait_readable_reports_the_port_with_input(pty):
    master, path = pty
    with SerialTransport(f"serial:{path}:115200") as link:
        assert wait_readable([link], 0.05) == []
        os.write(master, b"\xfd\x09")
        assert wait_readable([link], 2.0) == [link]
        assert b"".join(d.data for d in link.recv_all()) == b"\xfd\x09"


@pytest.mark.timeout(15)
def test_the_port_is_locked_against_a_second_user(pty):
    _, path = pty
    with SerialTransport(f"serial:{path}:115200"):
        with pytest.raises(OSError):
            SerialTransport(f"serial:{path}:115200")


@pytest.mark.timeout(15)
def test_a_vanished_device_is_counted_not_raised_and_reopened_later(pty):
    master, path = pty
    with SerialTransport(f"serial:{path}:115200", backoff_initial_s=0.05, backoff_max_s=0.1) as link:
        # an idle port is not a lost one
        assert link.recv(timeout_s=0.2) is None and link.counters().disconnects == 0 and link.peer == path
        os.close(master)  # the other end goes away: reads fail with EIO (a USB adapter pulled out)
        deadline = time.monotonic() + 3.0
        while link.counters().disconnects == 0 and time.monotonic() < deadline:
            assert link.recv(timeout_s=0.05) is None
        assert link.counters().disconnects == 1 and link.peer is None
        assert link.send(b"lost") is False
        # the reopen timer is due from time to time, so a loop built on wait_readable keeps retrying
        assert link.service_due_in_s() < 1.0


@pytest.mark.timeout(60)
def test_frames_split_at_every_byte_position_over_the_pty_arrive_exactly_once(pty):
    master, path = pty
    tx = MavCodec(1, 1)
    frames = [
        tx.encode(tx.mav.heartbeat_encode(1, 3, 129, 15, 4)),
        tx.encode(tx.mav.global_position_int_encode(1000, 1, 2, 100000, 100000, 2400, 600, -300, 0)),
    ]
    unit = b"\xfd\xff\x00" + frames[0] + b"\x11\xfe" + frames[1]
    with SerialTransport(f"serial:{path}:115200") as link:
        rx = MavCodec(255, 190)
        got = []
        for k in range(len(unit) + 1):
            for part in (unit[:k], unit[k:]):
                if not part:
                    continue
                os.write(master, part)
                n = 0
                deadline = time.monotonic() + 3.0
                while n < len(part) and time.monotonic() < deadline:
                    d = link.recv(timeout_s=0.05)
                    if d is not None:
                        n += len(d.data)
                        got += rx.decode_stream(d.data, connection=d.connection)
                assert n == len(part)
        got += rx.end_stream()
        assert [bytes(m.get_msgbuf()) for m in got] == frames * (len(unit) + 1)
