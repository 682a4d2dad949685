"""Tests for fcbridge.link.transports.base: the URL-scheme registry, parse_url / open_transport, the
Transport protocol every class meets, and wait_readable over mixed transports."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from fcbridge.link.transports.base import Transport, wait_readable
from fcbridge.link.transports.registry import SUPPORTED_URLS, default_schemes, open_transport, parse_url
from fcbridge.link.transports.serial import SerialTransport, SerialUrl
from fcbridge.link.transports.tcp import TcpClient, TcpServer, TcpUrl
from fcbridge.link.transports.udp import UdpEndpoint, UdpUrl

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    "url, expected",
    [
        ("udpin:127.0.0.1:14560", UdpUrl("udpin", "127.0.0.1", 14560)),
        ("udpout:127.0.0.1:14550", UdpUrl("udpout", "127.0.0.1", 14550)),
        ("tcp:127.0.0.1:5762", TcpUrl("tcp", "127.0.0.1", 5762)),
        ("tcpin:0.0.0.0:5760", TcpUrl("tcpin", "0.0.0.0", 5760)),
        ("serial:/dev/ttyUSB0:57600", SerialUrl("/dev/ttyUSB0", 57600)),
    ],
)
def test_parse_url_dispatches_on_the_scheme(url, expected):
    parsed = parse_url(url)
    assert parsed == expected and parsed.scheme == url.split(":")[0] and str(parsed) == url


@pytest.mark.parametrize(
    "url", ["udp:127.0.0.1:14550", "tcpout:1.2.3.4:5", "127.0.0.1:14550", "", "serial", "ws://127.0.0.1:80"]
)
def test_unknown_schemes_are_refused_naming_the_url_and_the_schemes_known(url):
    with pytest.raises(ValueError) as e:
        parse_url(url)
    assert repr(url) in str(e.value)
    for scheme in default_schemes():
        assert f"'{scheme}'" in str(e.value)


def test_non_string_url_is_refused():
    with pytest.raises(ValueError):
        parse_url(14550)  # type: ignore[arg-type]


@pytest.mark.loopback
def test_every_scheme_is_listed_for_help_texts_and_in_the_cli_help():
    schemes = set(default_schemes())
    assert {u.split(":")[0] for u in SUPPORTED_URLS} == schemes
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for cmd, flag in (("daemon", "--connect"), ("sim", "--listen")):
        out = subprocess.run(
            [sys.executable, "-m", "fcbridge.cli", cmd, "--help"],
            capture_output=True,
            text=True,
            env=env,
            cwd=ROOT,
            timeout=60,
            check=True,
        ).stdout
        help_text = " ".join(out.split("\n" + " " * 2 + flag, 1)[1].split("\n  --", 1)[0].split())
        for scheme in schemes:
            assert f"{scheme}:" in help_text, (cmd, scheme)


@pytest.mark.loopback
@pytest.mark.timeout(15)
def test_open_transport_gives_each_class_and_each_meets_the_protocol():
    master, slave = os.openpty()
    opened: list = []
    try:
        server = open_transport("tcpin:127.0.0.1:0")
        opened.append(server)
        udp_in = open_transport("udpin:127.0.0.1:0", peer_only=True)
        opened.append(udp_in)
        opened.append(open_transport(f"udpout:127.0.0.1:{udp_in.local_address[1]}"))
        opened.append(open_transport(f"tcp:127.0.0.1:{server.local_address[1]}", peer_only=True))
        opened.append(open_transport(f"serial:{os.ttyname(slave)}:115200"))
        assert [type(t) for t in opened] == [TcpServer, UdpEndpoint, UdpEndpoint, TcpClient, SerialTransport]
        assert [t.is_stream for t in opened] == [True, False, False, True, True]
        for t in opened:
            assert isinstance(t, Transport)
            assert isinstance(t.fileno(), int) and t.counters().send_failures == 0
        assert server.bound_url == f"tcpin:127.0.0.1:{server.local_address[1]}"
        assert udp_in.bound_url == f"udpin:127.0.0.1:{udp_in.local_address[1]}"
    finally:
        for t in opened:
            t.close()
        os.close(master)
        os.close(slave)


class LoopbackUdp(UdpEndpoint):
    """A transport added the documented way: one class (with ``parse_url``) and one scheme."""

    @staticmethod
    def parse_url(url: str) -> UdpUrl:
        scheme, _, port = url.partition(":")
        if scheme != "loopback" or not port.isdigit():
            raise ValueError(f"bad link URL {url!r}: expected 'loopback:PORT'")
        return UdpUrl("udpin", "127.0.0.1", int(port))


@pytest.mark.loopback
@pytest.mark.timeout(10)
def test_a_new_transport_is_one_class_plus_one_scheme():
    schemes = {**default_schemes(), "loopback": LoopbackUdp}
    with open_transport("loopback:0", schemes) as t, open_transport("udpin:127.0.0.1:0", schemes) as other:
        assert isinstance(t, LoopbackUdp) and isinstance(other, UdpEndpoint)
        assert t.local_address[0] == "127.0.0.1"
    with pytest.raises(ValueError):
        open_transport("loopback:0")  # not in the default table


@pytest.mark.loopback
@pytest.mark.timeout(10)
def test_wait_readable_over_udp_and_tcp_together():
    with UdpEndpoint("udpin:127.0.0.1:0") as udp, TcpServer("tcpin:127.0.0.1:0") as tcp:
        with (
            UdpEndpoint(f"udpout:127.0.0.1:{udp.local_address[1]}") as u_out,
            TcpClient(f"tcp:127.0.0.1:{tcp.local_address[1]}") as t_out,
        ):
            assert wait_readable([udp, tcp], 2.0) == [tcp]  # the TCP client's connection to accept
            tcp.recv_all()
            t_out.recv_all()
            u_out.send(b"u")
            assert wait_readable([udp, tcp], 2.0) == [udp]
            assert [d.data for d in udp.recv_all()] == [b"u"]
            t_out.send(b"t")
            assert wait_readable([udp, tcp], 2.0) == [tcp]
            assert b"".join(d.data for d in tcp.recv_all()) == b"t"
            assert wait_readable([udp, tcp], 0.05) == []
