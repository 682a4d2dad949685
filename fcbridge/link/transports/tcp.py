"""TCP byte-stream links: ``tcp:HOST:PORT`` (a client that reconnects with backoff) and ``tcpin:HOST:PORT``
(a server for one client)."""

from __future__ import annotations

import errno
import logging
import math
import selectors
import socket
import time
from collections.abc import Callable

from fcbridge.link.transports.base import DEFAULT_MAX_DATAGRAM_BYTES, HostPortUrl, parse_host_port_url
from fcbridge.link.transports.stream import DEFAULT_TX_BUFFER_BYTES, Backoff, StreamLink

__all__ = ["TcpUrl", "parse_tcp_url", "TcpClient", "TcpServer"]

_log = logging.getLogger(__name__)

_SEND_FLAGS = getattr(socket, "MSG_NOSIGNAL", 0)  # a dead peer must give EPIPE, not SIGPIPE
_IN_PROGRESS = (errno.EINPROGRESS, errno.EWOULDBLOCK, errno.EALREADY, errno.EINTR)


TcpUrl = HostPortUrl  # the parsed URL of this transport (mode ("tcp", "tcpin"))


def parse_tcp_url(url: str) -> HostPortUrl:
    """Parse ``tcp:HOST:PORT`` (connect) or ``tcpin:HOST:PORT`` (listen); ValueError naming the URL."""
    return parse_host_port_url(url, ("tcp", "tcpin"), listen_mode="tcpin")


def _address(addr: object) -> tuple[str, int]:
    host, port = addr[0], addr[1]  # type: ignore[index]
    return (str(host), int(port))


class _TcpLink(StreamLink[socket.socket]):
    """Socket reads and writes for both ends."""

    parse_url = staticmethod(parse_tcp_url)

    def __init__(
        self, url: TcpUrl, *, max_datagram_bytes: int, clock: Callable[[], float], tx_buffer_bytes: int
    ) -> None:
        super().__init__(url, max_datagram_bytes=max_datagram_bytes, clock=clock, tx_buffer_bytes=tx_buffer_bytes)
        self._peer: tuple[str, int] | None = None

    @property
    def url(self) -> TcpUrl:
        return self._url  # type: ignore[return-value]

    @property
    def peer(self) -> tuple[str, int] | None:
        """The connected peer's (host, port), None while there is no connection."""
        return self._peer

    def _connected(self, sock: socket.socket, peer: tuple[str, int]) -> None:
        sock.setblocking(False)
        # MAVLink frames are small and latency matters more than packing
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._peer = peer
        self._adopt(sock, "%s:%d" % peer)

    def _read(self, conn: socket.socket, n: int) -> bytes | None:
        try:
            return conn.recv(n)
        except (BlockingIOError, InterruptedError):
            return None

    def _write(self, conn: socket.socket, buf: bytearray) -> int:
        return conn.send(buf, _SEND_FLAGS)

    def _release(self, conn: socket.socket) -> None:
        self._peer = None
        conn.close()

    def _source(self) -> tuple[str, int]:
        return self._peer or ("", 0)


class TcpClient(_TcpLink):
    """``tcp:HOST:PORT``: connects to an autopilot's TCP port (SITL serves 5760/5762) and reconnects
    when the connection fails or the autopilot restarts.

    Attempts are nonblocking and happen inside ``recv``/``send`` (and are signalled to
    ``wait_readable`` by ``service_due_in_s``). A lost connection that had held for ``backoff_max_s`` is
    retried at once; after a failed attempt the next waits ``backoff_initial_s``, doubling up to
    ``backoff_max_s`` (≈ 1 s, so a restarted autopilot is back within 2 s). A connection the peer closes
    sooner (a port that is not an autopilot's, one that refuses this client, a peer that sends a few bytes
    and hangs up) counts as a failed attempt, so such a port is retried with backoff, not thousands of
    times a second.
    ``connection`` and ``counters().reconnects`` tell the owner that a new connection started (request the
    streams again, reset the stream decoder).
    """

    def __init__(
        self,
        url: str | TcpUrl,
        *,
        max_datagram_bytes: int = DEFAULT_MAX_DATAGRAM_BYTES,
        clock: Callable[[], float] = time.monotonic,
        peer_only: bool = True,
        backoff_initial_s: float = 0.1,
        backoff_max_s: float = 1.0,
        connect_timeout_s: float = 2.0,
        tx_buffer_bytes: int = DEFAULT_TX_BUFFER_BYTES,
    ) -> None:
        parsed = url if isinstance(url, TcpUrl) else parse_tcp_url(url)
        if parsed.mode != "tcp":
            raise ValueError(f"TcpClient needs a 'tcp:HOST:PORT' URL, got {str(parsed)!r}")
        if not (math.isfinite(connect_timeout_s) and connect_timeout_s > 0.0):
            raise ValueError(f"connect_timeout_s must be finite and > 0, got {connect_timeout_s}")
        del peer_only  # one connection, one peer
        self._backoff = Backoff(backoff_initial_s, backoff_max_s)
        super().__init__(parsed, max_datagram_bytes=max_datagram_bytes, clock=clock, tx_buffer_bytes=tx_buffer_bytes)
        self._connect_timeout = connect_timeout_s
        self._pending: socket.socket | None = None  # a connect in progress
        self._pending_since = 0.0
        self._next_attempt = self._clock()
        self._failures = 0
        self._local: tuple[str, int] | None = None
        self._connected_at = math.inf  # when the current connection started
        self._service()
        _log.debug("opened %s", self._url)

    @property
    def bound_url(self) -> str:
        return str(self._url)

    @property
    def local_address(self) -> tuple[str, int]:
        """The local (host, port) of the current or last connection; ("0.0.0.0", 0) before any."""
        self._require_sel()
        return self._local or ("0.0.0.0", 0)

    @property
    def connect_failures(self) -> int:
        """Attempts that failed (refused, unreachable, timed out, closed by the peer within backoff_max_s) since
        the link was opened."""
        return self._failures

    def service_due_in_s(self) -> float:
        """Seconds until the next connect attempt is due; inf while connected or connecting."""
        if self._closed or self._conn is not None or self._pending is not None:
            return math.inf
        return max(0.0, self._next_attempt - self._clock())

    def _service_connection(self) -> None:
        if self._pending is not None:
            self._check_pending()
        elif self._conn is None and self._clock() >= self._next_attempt:
            self._attempt()

    def _attempt(self) -> None:
        try:
            info = socket.getaddrinfo(self.url.host, self.url.port, socket.AF_INET, socket.SOCK_STREAM)
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        except OSError as exc:
            self._failed(f"cannot resolve or open a socket: {exc}")
            return
        sock.setblocking(False)
        err = sock.connect_ex(info[0][4])
        if err == 0:
            self._established(sock)
        elif err in _IN_PROGRESS:
            self._pending, self._pending_since = sock, self._clock()
            self._require_sel().register(sock, selectors.EVENT_WRITE)
        else:
            sock.close()
            self._failed(errno.errorcode.get(err, str(err)))

    def _check_pending(self) -> None:
        sock = self._pending
        if sock is None:
            return
        err = sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
        if err != 0:
            self._unpend(close=True)
            self._failed(errno.errorcode.get(err, str(err)))
            return
        try:
            sock.getpeername()
        except OSError:
            # no error and no peer yet: still connecting
            if self._clock() - self._pending_since > self._connect_timeout:
                self._unpend(close=True)
                self._failed("connect timed out")
            return
        self._unpend(close=False)
        self._established(sock)

    def _unpend(self, *, close: bool) -> None:
        sock, self._pending = self._pending, None
        if sock is None:
            return
        if self._sel is not None:
            try:
                self._sel.unregister(sock)
            except (KeyError, ValueError):
                pass
        if close:
            sock.close()

    def _established(self, sock: socket.socket) -> None:
        # the backoff is reset only by a connection that held (_on_lost): accepting is not enough
        self._connected_at = self._clock()
        self._local = _address(sock.getsockname())
        self._connected(sock, _address(sock.getpeername()))

    def _failed(self, why: str) -> None:
        self._failures += 1
        # the first failure after start or after a connection is worth a line; the retries are not
        log = _log.info if self._backoff.at_start else _log.debug
        delay = self._backoff.next_delay()
        log("%s: connect failed (%s), retrying in %.2f s", self._url, why, delay)
        self._next_attempt = self._clock() + delay

    def _on_lost(self) -> None:
        if self._clock() - self._connected_at >= self._backoff.max_s:
            # the autopilot was there a moment ago: try again at once, then back off
            self._backoff.reset()
            self._next_attempt = self._clock()
        else:
            # closed by the peer within a second of the connect: retried at once, such a peer would be reconnected
            # thousands of times a second
            self._failed(f"closed by the peer within {self._backoff.max_s:g} s")

    def _close_extra(self) -> None:
        self._unpend(close=True)


class TcpServer(_TcpLink):
    """``tcpin:HOST:PORT``: listens and serves one client at a time, as SITL's TCP ports do.

    A second client is closed at once and counted (``refused_clients``) unless the current one has
    been silent for ``client_stale_s`` (a peer that vanished without a FIN), in which case it takes
    over. When the client disconnects the server waits for the next. Port 0 picks an ephemeral
    port, reported by ``local_address`` and ``bound_url``.
    """

    def __init__(
        self,
        url: str | TcpUrl,
        *,
        max_datagram_bytes: int = DEFAULT_MAX_DATAGRAM_BYTES,
        clock: Callable[[], float] = time.monotonic,
        peer_only: bool = True,
        client_stale_s: float = 2.0,
        tx_buffer_bytes: int = DEFAULT_TX_BUFFER_BYTES,
    ) -> None:
        parsed = url if isinstance(url, TcpUrl) else parse_tcp_url(url)
        if parsed.mode != "tcpin":
            raise ValueError(f"TcpServer needs a 'tcpin:HOST:PORT' URL, got {str(parsed)!r}")
        if not client_stale_s >= 0.0:
            raise ValueError(f"client_stale_s must be >= 0, got {client_stale_s}")
        del peer_only  # one client, one peer
        super().__init__(parsed, max_datagram_bytes=max_datagram_bytes, clock=clock, tx_buffer_bytes=tx_buffer_bytes)
        self._client_stale_s = client_stale_s
        lsock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            # a restarted server must be able to rebind while old connections sit in TIME_WAIT
            lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            lsock.setblocking(False)
            lsock.bind((parsed.host, parsed.port))
            lsock.listen(4)
        except OSError as exc:
            lsock.close()
            self.close()
            raise OSError(exc.errno, f"cannot open {parsed}: {exc.strerror}") from exc
        self._listen: socket.socket | None = lsock
        self._require_sel().register(lsock, selectors.EVENT_READ)
        self._bound = self.bound_url
        _log.debug("opened %s at %s:%d", self._url, *self.local_address)

    @property
    def local_address(self) -> tuple[str, int]:
        """The listening (host, port); with port 0 in the URL this is the ephemeral port chosen."""
        self._require_sel()
        if self._listen is None:
            raise OSError(f"link {self._url} is closed")
        return _address(self._listen.getsockname())

    @property
    def bound_url(self) -> str:
        host, port = self.local_address
        return f"tcpin:{host}:{port}"

    @property
    def _label(self) -> str:
        return getattr(self, "_bound", str(self._url))

    def _service_connection(self) -> None:
        if self._listen is None:
            return
        while True:
            try:
                conn, addr = self._listen.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # ECONNABORTED, EMFILE: not fatal for the link
                _log.debug("%s: accept failed: %s", self._label, exc)
                return
            peer = _address(addr)
            silent_s = self._clock() - self._heard_s
            if self._conn is not None and silent_s > self._client_stale_s:
                _log.info(
                    "%s: client %s:%d silent for %.1f s, replaced by %s:%d",
                    self._label,
                    *self._source(),
                    silent_s,
                    *peer,
                )
                self._disconnects += 1
                self._drop_conn()
            if self._conn is None:
                self._connected(conn, peer)
            else:
                self._refused += 1
                _log.warning("%s: refusing a second client %s:%d (serving %s:%d)", self._label, *peer, *self._source())
                conn.close()

    def _close_extra(self) -> None:
        listen = getattr(self, "_listen", None)
        if listen is not None:
            listen.close()
            self._listen = None
