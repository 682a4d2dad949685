"""Tests for fcbridge.link.transports.tcp: real TCP on 127.0.0.1 with ephemeral ports (client, one-client
server, reconnect after a restart, a closed peer, the send queue, select-based waiting)."""

from __future__ import annotations

import socket
import time

import pytest

from fcbridge.link.framing import MavCodec
from fcbridge.link.transports.base import wait_readable
from fcbridge.link.transports.registry import open_transport
from fcbridge.link.transports.tcp import TcpClient, TcpServer, TcpUrl, parse_tcp_url

pytestmark = pytest.mark.loopback


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _until(pred, timeout_s: float = 3.0, step=None) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if step is not None:
            step()
        if pred():
            return True
        time.sleep(0.005)
    return pred()


def _read_exactly(link, n: int, timeout_s: float = 3.0) -> bytes:
    got = bytearray()
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        d = link.recv(timeout_s=0.05)
        if d is not None:
            got += d.data
    return bytes(got)


def _pump(*links):
    def step():
        for link in links:
            link.recv(0.0)

    return step


@pytest.mark.parametrize(
    "url, expected",
    [("tcp:127.0.0.1:5760", TcpUrl("tcp", "127.0.0.1", 5760)), ("tcpin:localhost:0", TcpUrl("tcpin", "localhost", 0))],
)
def test_parse_tcp_urls_round_trip(url, expected):
    assert parse_tcp_url(url) == expected and str(expected) == url


@pytest.mark.parametrize(
    "url",
    [
        "tcp:127.0.0.1:0",
        "tcp:127.0.0.1",
        "tcpin::5760",
        "tcp:127.0.0.1:x",
        "tcp:no.such.host.invalid:5760",
        "tcpout:127.0.0.1:5760",
    ],
)
def test_bad_tcp_urls_raise_value_error_naming_the_url(url):
    with pytest.raises(ValueError) as e:
        parse_tcp_url(url)
    assert repr(url) in str(e.value)


@pytest.mark.timeout(15)
def test_client_and_server_exchange_bytes_both_ways():
    with TcpServer("tcpin:127.0.0.1:0") as server:
        host, port = server.local_address
        assert port != 0 and server.bound_url == f"tcpin:127.0.0.1:{port}"
        assert server.is_stream and server.peer is None and server.connection == 0
        with open_transport(f"tcp:127.0.0.1:{port}") as client:
            assert isinstance(client, TcpClient) and client.is_stream
            assert _until(lambda: client.connection == 1 and server.connection == 1, step=_pump(client, server))
            assert server.peer == client.local_address
            assert client.send(b"hello ") and client.send(b"server")
            assert _read_exactly(server, 12) == b"hello server"
            assert server.send(b"x" * 10_000)
            assert _read_exactly(client, 10_000) == b"x" * 10_000
            c = client.counters()
            assert c.bytes_received == 10_000 and c.bytes_sent == 12 and c.datagrams_sent == 2
            assert c.connects == 1 and c.reconnects == 0
            d = None
            server.send(b"tag")
            d = client.recv(timeout_s=2.0)
            assert d is not None and d.connection == 1 and d.source == ("127.0.0.1", port)


@pytest.mark.timeout(15)
def test_second_client_is_refused_and_counted_while_the_first_is_served():
    with TcpServer("tcpin:127.0.0.1:0", client_stale_s=30.0) as server:
        port = server.local_address[1]
        with TcpClient(f"tcp:127.0.0.1:{port}") as first:
            assert _until(lambda: server.peer is not None, step=_pump(first, server))
            intruder = socket.create_connection(("127.0.0.1", port), timeout=2.0)
            try:
                assert _until(lambda: server.counters().refused_clients == 1, step=_pump(server))
                intruder.settimeout(2.0)
                assert intruder.recv(10) == b""  # closed by the server
                assert first.send(b"still here")
                assert _read_exactly(server, 10) == b"still here"
                assert server.peer == first.local_address
            finally:
                intruder.close()


@pytest.mark.timeout(15)
def test_silent_client_is_replaced_by_a_new_one():
    with TcpServer("tcpin:127.0.0.1:0", client_stale_s=0.2) as server:
        port = server.local_address[1]
        ghost = socket.create_connection(("127.0.0.1", port), timeout=2.0)  # connects, never speaks
        try:
            assert _until(lambda: server.connection == 1, step=_pump(server))
            time.sleep(0.3)
            with TcpClient(f"tcp:127.0.0.1:{port}") as fresh:
                assert _until(lambda: server.connection == 2, step=_pump(fresh, server))
                assert server.peer == fresh.local_address and server.counters().refused_clients == 0
        finally:
            ghost.close()


@pytest.mark.timeout(20)
def test_client_reconnects_within_two_seconds_after_the_server_restarts():
    port = _free_port()
    server = TcpServer(f"tcpin:127.0.0.1:{port}")
    client = TcpClient(f"tcp:127.0.0.1:{port}")
    try:
        assert _until(lambda: client.connection == 1 and server.connection == 1, step=_pump(client, server))
        server.close()  # the autopilot goes away ...
        assert _until(lambda: not client.connected, step=_pump(client))
        assert client.counters().disconnects == 1
        time.sleep(1.5)  # ... long enough for the backoff to reach its cap
        server = TcpServer(f"tcpin:127.0.0.1:{port}")  # ... and comes back on the same port
        t0 = time.monotonic()
        assert _until(
            lambda: client.connection == 2 and server.connection == 1, timeout_s=2.0, step=_pump(client, server)
        )
        assert time.monotonic() - t0 < 2.0
        c = client.counters()
        assert c.reconnects == 1 and c.connects == 2 and client.connect_failures >= 1
        assert client.send(b"again")
        assert _read_exactly(server, 5) == b"again"
    finally:
        client.close()
        server.close()


@pytest.mark.timeout(15)
def test_client_started_before_the_server_connects_when_it_appears():
    port = _free_port()
    with TcpClient(f"tcp:127.0.0.1:{port}") as client:
        assert client.recv(timeout_s=0.3) is None and client.connection == 0
        assert client.send(b"nobody") is False and client.counters().sends_without_peer == 1
        with TcpServer(f"tcpin:127.0.0.1:{port}") as server:
            assert _until(lambda: client.connection == 1, timeout_s=2.0, step=_pump(client, server))


@pytest.mark.timeout(15)
def test_closed_peer_is_counted_and_the_server_takes_the_next_client():
    with TcpServer("tcpin:127.0.0.1:0") as server:
        port = server.local_address[1]
        a = socket.create_connection(("127.0.0.1", port), timeout=2.0)
        a.sendall(b"abc")
        assert _read_exactly(server, 3) == b"abc"
        a.close()
        assert _until(lambda: server.peer is None, step=_pump(server))
        assert server.counters().disconnects == 1
        assert server.send(b"to nobody") is False
        b = socket.create_connection(("127.0.0.1", port), timeout=2.0)
        try:
            b.sendall(b"def")
            d = None
            deadline = time.monotonic() + 2.0
            while d is None and time.monotonic() < deadline:
                d = server.recv(timeout_s=0.1)
            assert d is not None and d.data == b"def" and d.connection == 2
        finally:
            b.close()


@pytest.mark.timeout(15)
def test_a_stalled_peer_fills_the_send_queue_and_sends_fail_counted():
    with TcpServer("tcpin:127.0.0.1:0", tx_buffer_bytes=4096) as server:
        port = server.local_address[1]
        sleeper = socket.create_connection(("127.0.0.1", port), timeout=2.0)  # never reads
        sleeper.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        try:
            assert _until(lambda: server.peer is not None, step=_pump(server))
            results = [server.send(b"f" * 280) for _ in range(20_000)]
            assert results[0] and not all(results)
            c = server.counters()
            assert c.send_failures == results.count(False) and c.datagrams_sent == results.count(True)
        finally:
            sleeper.close()


@pytest.mark.timeout(15)
def test_wait_readable_covers_accepts_data_and_the_reconnect_timer():
    with TcpServer("tcpin:127.0.0.1:0") as server:
        port = server.local_address[1]
        assert wait_readable([server], 0.05) == []
        raw = socket.create_connection(("127.0.0.1", port), timeout=2.0)
        try:
            assert wait_readable([server], 2.0) == [server]  # a client to accept
            server.recv_all()
            assert wait_readable([server], 0.05) == []
            raw.sendall(b"data")
            assert wait_readable([server], 2.0) == [server]
            assert b"".join(d.data for d in server.recv_all()) == b"data"
        finally:
            raw.close()
    port = _free_port()
    with TcpClient(f"tcp:127.0.0.1:{port}", backoff_initial_s=0.2) as client:
        # refused at once, so the next attempt waits for its timer: wait_readable wakes for it
        assert _until(lambda: client.service_due_in_s() > 0.0, step=_pump(client))
        t0 = time.monotonic()
        assert wait_readable([client], 5.0) == [client]
        assert time.monotonic() - t0 < 1.5


@pytest.mark.timeout(10)
def test_close_is_clean_and_idempotent_and_bind_conflicts_name_the_url():
    server = TcpServer("tcpin:127.0.0.1:0")
    port = server.local_address[1]
    with pytest.raises(OSError) as e:
        TcpServer(f"tcpin:127.0.0.1:{port}")
    assert f"tcpin:127.0.0.1:{port}" in str(e.value)
    client = TcpClient(f"tcp:127.0.0.1:{port}")
    server.close()
    server.close()
    client.close()
    client.close()
    assert server.closed and client.closed
    with pytest.raises(OSError):
        client.send(b"x")
    assert wait_readable([server, client], 0.01) == []


def _unit() -> tuple[bytes, list[bytes]]:
    tx = MavCodec(1, 1)
    m = tx.mav
    frames = [
        tx.encode(m.heartbeat_encode(1, 3, 129, 15, 4)),
        tx.encode(m.attitude_encode(1000, 0.3, 0.1, 0.2, 0.0, 0.0, 0.0)),
        tx.encode(m.statustext_encode(6, b"\xfd\xfe looks like a header")),
    ]
    # garbage with MAVLink start bytes and a header that promises more than follows
    unit = b"\x00\xfd\xff\x00" + frames[0] + frames[1] + b"\xfe\x05junk" + frames[2]
    return unit, frames


@pytest.mark.timeout(60)
def test_frames_split_at_every_byte_position_over_tcp_arrive_exactly_once():
    unit, frames = _unit()
    with TcpServer("tcpin:127.0.0.1:0") as server, TcpClient(f"tcp:127.0.0.1:{server.local_address[1]}") as client:
        assert _until(lambda: server.peer is not None and client.connected, step=_pump(client, server))
        rx = MavCodec(255, 190)
        got = []
        for k in range(len(unit) + 1):
            for part in (unit[:k], unit[k:]):
                if not part:
                    continue
                assert client.send(part)
                # wait for this part before sending the next, so the reads really are split at k
                n = 0
                deadline = time.monotonic() + 3.0
                while n < len(part) and time.monotonic() < deadline:
                    d = server.recv(timeout_s=0.05)
                    if d is not None:
                        n += len(d.data)
                        got += rx.decode_stream(d.data, connection=d.connection)
                assert n == len(part)
        got += rx.end_stream()
        assert [bytes(m.get_msgbuf()) for m in got] == frames * (len(unit) + 1)


class _HangUpServer:
    """A listening socket whose thread accepts every client, sends it `greeting` and closes it at once."""

    def __init__(self, greeting: bytes) -> None:
        import threading

        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.listen(64)
        self.port = self._sock.getsockname()[1]
        self.accepts = 0
        self._greeting = greeting
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self._sock.accept()
            except OSError:
                return
            self.accepts += 1
            if self._greeting:
                conn.sendall(self._greeting)
            conn.close()

    def close(self) -> None:
        self._sock.close()


@pytest.mark.timeout(20)
@pytest.mark.parametrize("greeting", [b"", b"\xfd\x09garbage"], ids=["silent", "a-few-bytes"])
def test_a_peer_that_hangs_up_at_once_is_retried_with_backoff_not_in_a_loop(greeting):
    server = _HangUpServer(greeting)
    try:
        with TcpClient(f"tcp:127.0.0.1:{server.port}") as client:
            deadline = time.monotonic() + 2.5
            while time.monotonic() < deadline:
                wait_readable([client], 0.05)
                client.recv(0.0)
            # backoff 0.1, 0.2, 0.4, 0.8, 1.0 s: about six connects in 2.5 s (retried at once: thousands)
            assert 3 <= server.accepts <= 10, server.accepts
            assert client.connect_failures >= server.accepts - 1
    finally:
        server.close()
