"""Tests for fcbridge.link.transports.udp: URL validation and real UDP on 127.0.0.1 with ephemeral ports."""

from __future__ import annotations

import socket
import time

import pytest

from fcbridge.link.transports.base import wait_readable
from fcbridge.link.transports.udp import UdpEndpoint, UdpUrl, parse_udp_url
from support.fakes import FakeClock


@pytest.mark.parametrize(
    "url, expected",
    [
        ("udpin:127.0.0.1:14560", UdpUrl("udpin", "127.0.0.1", 14560)),
        ("udpout:localhost:14550", UdpUrl("udpout", "localhost", 14550)),
        ("udpin:0.0.0.0:0", UdpUrl("udpin", "0.0.0.0", 0)),
    ],
)
def test_parse_good_urls(url, expected):
    assert parse_udp_url(url) == expected
    assert str(parse_udp_url(url)) == url


@pytest.mark.parametrize(
    "url",
    [
        "udp:127.0.0.1:14550",
        "tcp:127.0.0.1:5760",
        "udpin:127.0.0.1",
        "udpin::14550",
        "udpin:127.0.0.1:abc",
        "udpout:127.0.0.1:0",
        "udpin:127.0.0.1:70000",
        "udpout:no.such.host.invalid:14550",
        "",
        "udpin:1:2:3",
    ],
)
def test_bad_urls_raise_value_error_naming_the_url(url):
    with pytest.raises(ValueError) as e:
        parse_udp_url(url)
    assert repr(url) in str(e.value)


def test_non_string_url_is_refused():
    with pytest.raises(ValueError):
        parse_udp_url(14550)  # type: ignore[arg-type]


@pytest.mark.loopback
@pytest.mark.timeout(10)
def test_udpout_to_udpin_and_reply_on_same_socket():
    with UdpEndpoint("udpin:127.0.0.1:0") as server:
        port = server.local_address[1]
        assert port != 0 and server.peer is None
        with UdpEndpoint(f"udpout:127.0.0.1:{port}") as client:
            assert server.send(b"too early") is False  # no peer until it speaks
            assert client.send(b"hello")
            d = server.recv(timeout_s=2.0)
            assert d is not None and d.data == b"hello"
            assert server.peer == client.local_address
            assert server.send(b"reply")
            r = client.recv(timeout_s=2.0)
            assert r is not None and r.data == b"reply" and r.source == ("127.0.0.1", port)
            assert server.counters().sends_without_peer == 1


@pytest.mark.loopback
@pytest.mark.timeout(10)
def test_recv_times_out_without_hanging():
    with UdpEndpoint("udpin:127.0.0.1:0") as ep:
        t = time.monotonic()
        assert ep.recv(timeout_s=0.2) is None
        assert 0.15 <= time.monotonic() - t < 1.5
        assert ep.recv(0.0) is None
        assert ep.recv_all() == []


@pytest.mark.loopback
@pytest.mark.timeout(10)
def test_oversized_datagrams_are_dropped_and_counted():
    with UdpEndpoint("udpin:127.0.0.1:0", max_datagram_bytes=300) as server:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.sendto(b"x" * 301, server.local_address)
            s.sendto(b"y" * 300, server.local_address)
            d = server.recv(timeout_s=2.0)
            assert d is not None and d.data == b"y" * 300
            assert server.counters().oversized_dropped == 1
            assert server.send(b"z" * 301) is False
        finally:
            s.close()


@pytest.mark.loopback
@pytest.mark.timeout(10)
def test_peer_replaced_only_after_the_old_one_goes_quiet():
    clock = FakeClock()
    with UdpEndpoint("udpin:127.0.0.1:0", clock=clock, peer_stale_s=2.0) as server:
        a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        a.bind(("127.0.0.1", 0))
        b.bind(("127.0.0.1", 0))
        try:
            a.sendto(b"1", server.local_address)
            assert _recv_real(server) is not None
            assert server.peer == a.getsockname()
            clock.t = 1.0
            b.sendto(b"2", server.local_address)
            d = _recv_real(server)
            assert d is not None and d.source == b.getsockname()  # still delivered
            assert server.peer == a.getsockname()  # but a stays the peer
            clock.t = 5.0
            b.sendto(b"3", server.local_address)
            assert _recv_real(server) is not None
            assert server.peer == b.getsockname()
            assert server.counters().peer_changes == 2
        finally:
            a.close()
            b.close()


def _recv_real(ep: UdpEndpoint):
    # the endpoint's clock is fake; poll with real waits
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        if wait_readable([ep], 0.1):
            d = ep.recv(0.0)
            if d is not None:
                return d
    return None


@pytest.mark.loopback
@pytest.mark.timeout(10)
def test_send_to_closed_port_does_not_raise():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    with UdpEndpoint(f"udpout:127.0.0.1:{port}") as c:
        for _ in range(3):
            c.send(b"anyone?")
            assert c.recv(timeout_s=0.05) is None


@pytest.mark.loopback
@pytest.mark.timeout(10)
def test_close_is_clean_and_idempotent():
    ep = UdpEndpoint("udpin:127.0.0.1:0")
    ep.close()
    ep.close()
    assert ep.closed
    with pytest.raises(OSError):
        ep.send(b"x")
    assert wait_readable([ep], 0.01) == []


@pytest.mark.loopback
@pytest.mark.timeout(10)
def test_bind_conflict_gives_a_clear_error():
    with UdpEndpoint("udpin:127.0.0.1:0") as a:
        port = a.local_address[1]
        with pytest.raises(OSError) as e:
            UdpEndpoint(f"udpin:127.0.0.1:{port}")
        assert f"udpin:127.0.0.1:{port}" in str(e.value)


@pytest.mark.loopback
@pytest.mark.timeout(10)
def test_wait_readable_reports_the_endpoint_with_data():
    with UdpEndpoint("udpin:127.0.0.1:0") as a, UdpEndpoint("udpin:127.0.0.1:0") as b:
        with UdpEndpoint(f"udpout:127.0.0.1:{b.local_address[1]}") as c:
            c.send(b"for b")
            assert wait_readable([a, b], 2.0) == [b]
            assert wait_readable([a], 0.05) == []
