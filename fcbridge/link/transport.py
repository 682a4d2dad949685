"""UDP datagram endpoints named by MAVLink-style URLs: ``udpin:HOST:PORT`` and ``udpout:HOST:PORT``."""

from __future__ import annotations

import logging
import select
import socket
import time
from dataclasses import dataclass
from typing import Callable, Literal, Sequence

__all__ = [
    "UdpUrl",
    "parse_udp_url",
    "Datagram",
    "TransportCounters",
    "UdpEndpoint",
    "wait_readable",
    "DEFAULT_MAX_DATAGRAM_BYTES",
]

_log = logging.getLogger(__name__)

# a MAVLink 2 frame is at most 280 bytes; this leaves room for several frames in one datagram
DEFAULT_MAX_DATAGRAM_BYTES = 4096


@dataclass(frozen=True, slots=True)
class UdpUrl:
    """A parsed endpoint URL; ``port`` 0 (udpin only) asks the OS for an ephemeral port."""

    mode: Literal["udpin", "udpout"]
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.mode}:{self.host}:{self.port}"


def parse_udp_url(url: str) -> UdpUrl:
    """Parse ``udpin:HOST:PORT`` or ``udpout:HOST:PORT``; ValueError naming the URL otherwise."""
    if not isinstance(url, str):
        raise ValueError(f"endpoint URL must be a string like 'udpin:127.0.0.1:14560', got {url!r}")
    parts = url.strip().split(":")
    if len(parts) != 3:
        raise ValueError(f"bad endpoint URL {url!r}: expected 'udpin:HOST:PORT' or 'udpout:HOST:PORT'")
    mode, host, port_text = parts
    if mode not in ("udpin", "udpout"):
        raise ValueError(f"bad endpoint URL {url!r}: scheme must be 'udpin' or 'udpout', got {mode!r}")
    if not host:
        raise ValueError(f"bad endpoint URL {url!r}: empty host")
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"bad endpoint URL {url!r}: port {port_text!r} is not an integer") from None
    lowest = 0 if mode == "udpin" else 1
    if not lowest <= port <= 65535:
        raise ValueError(f"bad endpoint URL {url!r}: port must be in [{lowest}, 65535], got {port}")
    try:
        socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise ValueError(f"bad endpoint URL {url!r}: cannot resolve host {host!r} ({exc})") from None
    return UdpUrl(mode, host, port)  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class Datagram:
    """One received datagram and the address it came from."""

    data: bytes
    source: tuple[str, int]


@dataclass(frozen=True, slots=True)
class TransportCounters:
    datagrams_received: int
    datagrams_sent: int
    oversized_dropped: int
    send_failures: int
    sends_without_peer: int
    peer_changes: int
    foreign_dropped: int = 0


class UdpEndpoint:
    """A non-blocking UDP socket for one MAVLink link; every wait has a deadline, nothing hangs.

    udpin binds HOST:PORT and learns its peer from the first datagram it receives (a UDP peer is
    only known after it speaks); udpout sends to HOST:PORT and receives replies on the same socket.
    Datagrams longer than ``max_datagram_bytes`` are dropped and counted.

    udpin: the first datagram's source becomes the peer. Another source replaces it only after the
    current peer has been silent for ``peer_stale_s`` (a restarted client is picked up, two talkers
    do not make the peer flap). Datagrams from any source are still delivered to the caller.
    """

    def __init__(
        self,
        url: str | UdpUrl,
        *,
        max_datagram_bytes: int = DEFAULT_MAX_DATAGRAM_BYTES,
        peer_stale_s: float = 2.0,
        clock: Callable[[], float] = time.monotonic,
        peer_only: bool = False,
    ) -> None:
        self._url = url if isinstance(url, UdpUrl) else parse_udp_url(url)
        if not 1 <= max_datagram_bytes <= 65507:
            raise ValueError(f"max_datagram_bytes must be in [1, 65507], got {max_datagram_bytes}")
        if not peer_stale_s >= 0.0:
            raise ValueError(f"peer_stale_s must be >= 0, got {peer_stale_s}")
        self._max = max_datagram_bytes
        self._peer_stale_s = peer_stale_s
        self._clock = clock
        self._peer: tuple[str, int] | None = None
        self._peer_heard_s = -float("inf")
        self._rx = self._tx = self._oversized = self._send_fail = self._no_peer = self._peer_changes = 0
        # peer_only: datagrams from anyone but the peer are dropped (counted) before any decoding, so a
        # flood from a foreign address costs a recvfrom, not a MAVLink parse
        self._peer_only = peer_only
        self._foreign = 0
        self._sock: socket.socket | None = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setblocking(False)
            if self._url.mode == "udpin":
                self._sock.bind((self._url.host, self._url.port))
            else:
                self._peer = self._resolve(self._url.host, self._url.port)
                # bind now so replies can be received before the first send
                self._sock.bind(("127.0.0.1" if self._peer[0].startswith("127.") else "0.0.0.0", 0))
        except OSError as exc:
            self._sock.close()
            self._sock = None
            raise OSError(exc.errno, f"cannot open {self._url}: {exc.strerror}") from exc
        _log.debug("opened %s at %s", self._url, self.local_address)

    @staticmethod
    def _resolve(host: str, port: int) -> tuple[str, int]:
        info = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
        addr = info[0][4]
        return (str(addr[0]), int(addr[1]))

    @property
    def url(self) -> UdpUrl:
        return self._url

    @property
    def closed(self) -> bool:
        return self._sock is None

    @property
    def local_address(self) -> tuple[str, int]:
        """The bound (host, port); with port 0 in the URL this is the ephemeral port chosen."""
        addr = self._require().getsockname()
        return (str(addr[0]), int(addr[1]))

    @property
    def peer(self) -> tuple[str, int] | None:
        """Where ``send`` goes: fixed for udpout, learnt from received datagrams for udpin."""
        return self._peer

    def fileno(self) -> int:
        return self._require().fileno()

    def _require(self) -> socket.socket:
        if self._sock is None:
            raise OSError(f"endpoint {self._url} is closed")
        return self._sock

    def counters(self) -> TransportCounters:
        return TransportCounters(self._rx, self._tx, self._oversized, self._send_fail, self._no_peer, self._peer_changes,
                                 self._foreign)

    def send(self, data: bytes) -> bool:
        """Send one datagram to the peer; False (counted) if there is no peer yet or the send failed."""
        sock = self._require()
        if self._peer is None:
            self._no_peer += 1
            return False
        if len(data) > self._max:
            self._send_fail += 1
            _log.warning("refusing to send a %d-byte datagram on %s (limit %d)", len(data), self._url, self._max)
            return False
        try:
            sock.sendto(data, self._peer)
        except (BlockingIOError, InterruptedError, OSError) as exc:
            # ECONNREFUSED from an earlier ICMP, a full buffer: UDP is lossy, count and carry on
            self._send_fail += 1
            _log.debug("send on %s failed: %s", self._url, exc)
            return False
        self._tx += 1
        return True

    def recv(self, timeout_s: float = 0.0) -> Datagram | None:
        """One datagram, waiting at most ``timeout_s`` (0 = poll); None if nothing arrived."""
        sock = self._require()
        deadline = self._clock() + max(0.0, timeout_s)
        while True:
            try:
                data, addr = sock.recvfrom(self._max + 1)
            except (BlockingIOError, InterruptedError):
                remaining = deadline - self._clock()
                if remaining <= 0.0:
                    return None
                try:
                    select.select([sock], [], [], remaining)
                except InterruptedError:
                    pass
                continue
            except OSError as exc:
                # e.g. ECONNREFUSED reported for an earlier send: not data, try again until the deadline
                _log.debug("recv on %s: %s", self._url, exc)
                if self._clock() >= deadline:
                    return None
                continue
            if len(data) > self._max:
                self._oversized += 1
                continue
            source = (str(addr[0]), int(addr[1]))
            if self._url.mode == "udpin":
                self._learn(source)
            if self._peer_only and self._peer is not None and source != self._peer:
                self._foreign += 1
                if self._clock() >= deadline:
                    return None
                continue
            self._rx += 1
            return Datagram(bytes(data), source)

    def recv_all(self, max_count: int = 256) -> list[Datagram]:
        """Every datagram already queued (up to ``max_count``), without waiting."""
        out: list[Datagram] = []
        while len(out) < max_count:
            d = self.recv(0.0)
            if d is None:
                break
            out.append(d)
        return out

    def _learn(self, source: tuple[str, int]) -> None:
        now = self._clock()
        if self._peer is None or source == self._peer:
            if self._peer is None:
                _log.info("%s: peer %s:%d", self._url, *source)
                self._peer_changes += 1
            self._peer = source
            self._peer_heard_s = now
        elif now - self._peer_heard_s > self._peer_stale_s:
            _log.info("%s: peer %s:%d replaced by %s:%d", self._url, *self._peer, *source)
            self._peer = source
            self._peer_heard_s = now
            self._peer_changes += 1

    def close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None

    def __enter__(self) -> "UdpEndpoint":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def wait_readable(endpoints: Sequence[UdpEndpoint], timeout_s: float) -> list[UdpEndpoint]:
    """The endpoints with a datagram queued, waiting at most ``timeout_s``."""
    live = [e for e in endpoints if not e.closed]
    if not live:
        return []
    try:
        ready, _, _ = select.select(live, [], [], max(0.0, timeout_s))
    except InterruptedError:
        return []
    return list(ready)
