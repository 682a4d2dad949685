"""The Transport protocol every MAVLink link implements, URL-parsing helpers, and select-based waiting."""

from __future__ import annotations

import math
import select
import socket
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

__all__ = [
    "Datagram",
    "HostPortUrl",
    "parse_host_port_url",
    "TransportCounters",
    "TransportUrl",
    "Transport",
    "TransportFactory",
    "wait_readable",
    "split_scheme",
    "parse_host_port",
    "DEFAULT_MAX_DATAGRAM_BYTES",
]

# a MAVLink 2 frame is at most 280 bytes; this leaves room for several frames in one datagram or read
DEFAULT_MAX_DATAGRAM_BYTES = 4096


@dataclass(frozen=True, slots=True)
class Datagram:
    """One received datagram (UDP) or chunk of a byte stream (TCP, serial) and where it came from.

    ``connection`` numbers the stream connection the chunk belongs to (1 for the first, +1 on every
    reconnect; always 0 for UDP): a decoder keeping a partial frame must drop it when this changes.
    ``source`` is (host, port) for sockets and the device path for serial.
    """

    data: bytes
    source: tuple[str, int] | str
    connection: int = 0


@dataclass(frozen=True, slots=True)
class TransportCounters:
    """A snapshot of one transport's traffic. On stream transports a "datagram" is one read or one
    send call; ``reconnects`` counts connections after the first (the event a daemon re-requests
    its streams on), ``disconnects`` peers lost (closed, reset, unplugged), ``refused_clients``
    connections a one-client server turned away."""

    datagrams_received: int
    datagrams_sent: int
    oversized_dropped: int
    send_failures: int
    sends_without_peer: int
    peer_changes: int
    foreign_dropped: int = 0
    bytes_received: int = 0
    bytes_sent: int = 0
    connects: int = 0
    reconnects: int = 0
    disconnects: int = 0
    refused_clients: int = 0


class TransportUrl(Protocol):
    """A parsed link URL; ``str(url)`` gives the URL back."""

    @property
    def scheme(self) -> str: ...


@runtime_checkable
class Transport(Protocol):
    """One MAVLink link; nonblocking, every wait bounded by a timeout, input never raises.

    ``send`` takes whole MAVLink frames (one or several) and returns False, counted, when they could
    not be sent or queued. ``recv`` returns one datagram or stream chunk, or None by the deadline.
    ``fileno`` is selectable for readability whenever ``recv`` has work (data, a client to accept,
    a connect completing); ``service_due_in_s`` is how long until ``recv`` must be called even without
    readability (a reconnect timer), ``math.inf`` if never. ``is_stream`` says whether the bytes are a
    stream (decode with the parser state kept across reads) or self-contained datagrams.
    """

    is_stream: bool

    @property
    def url(self) -> TransportUrl: ...

    @property
    def bound_url(self) -> str: ...

    @property
    def closed(self) -> bool: ...

    @property
    def local_address(self) -> tuple[str, int] | str: ...

    @property
    def peer(self) -> tuple[str, int] | str | None: ...

    @property
    def connection(self) -> int: ...

    def fileno(self) -> int: ...

    def service_due_in_s(self) -> float: ...

    def send(self, data: bytes) -> bool: ...

    def recv(self, timeout_s: float = 0.0) -> Datagram | None: ...

    def recv_all(self, max_count: int = 256) -> list[Datagram]: ...

    def counters(self) -> TransportCounters: ...

    def close(self) -> None: ...


class TransportFactory(Protocol):
    """What a URL scheme maps to: a class with ``parse_url`` and a constructor taking the parsed URL."""

    @staticmethod
    def parse_url(url: str) -> TransportUrl: ...

    def __call__(self, url: TransportUrl, **kwargs: object) -> Transport: ...


def split_scheme(url: object, schemes: Sequence[str]) -> tuple[str, str]:
    """(scheme, rest) of ``SCHEME:REST``; ValueError naming the URL and the schemes known."""
    known = ", ".join(f"'{s}'" for s in schemes)
    if not isinstance(url, str):
        raise ValueError(f"link URL must be a string like 'udpin:127.0.0.1:14560', got {url!r}")
    scheme, sep, rest = url.strip().partition(":")
    if not sep or scheme not in schemes:
        raise ValueError(f"bad link URL {url!r}: scheme must be one of {known}, got {scheme!r}")
    return scheme, rest


def parse_host_port(url: str, rest: str, *, lowest_port: int, example: str) -> tuple[str, int]:
    """(host, port) from ``HOST:PORT`` (IPv4 or a resolvable name); ValueError naming the URL."""
    parts = rest.split(":")
    if len(parts) != 2:
        raise ValueError(f"bad link URL {url!r}: expected {example!r}")
    host, port_text = parts
    if not host:
        raise ValueError(f"bad link URL {url!r}: empty host")
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"bad link URL {url!r}: port {port_text!r} is not an integer") from None
    if not lowest_port <= port <= 65535:
        raise ValueError(f"bad link URL {url!r}: port must be in [{lowest_port}, 65535], got {port}")
    try:
        socket.getaddrinfo(host, port, socket.AF_INET)
    except (socket.gaierror, UnicodeError) as exc:
        raise ValueError(f"bad link URL {url!r}: cannot resolve host {host!r} ({exc})") from None
    return host, port


def wait_readable(transports: Sequence[Transport], timeout_s: float) -> list[Transport]:
    """The transports whose ``recv`` has work, waiting at most ``timeout_s``.

    A transport is ready when its ``fileno`` is readable or its ``service_due_in_s`` has come (a TCP
    client's reconnect timer), so a loop that only calls ``recv_all`` on what this returns still
    reconnects. Closed transports are skipped.
    """
    live = [t for t in transports if not t.closed]
    if not live:
        return []
    nearest = min((_due_in_s(t) for t in live), default=math.inf)
    try:
        ready, _, _ = select.select(live, [], [], max(0.0, min(timeout_s, nearest)))
    except InterruptedError:
        ready = []
    out = list(ready)
    out += [t for t in live if t not in out and _due_in_s(t) <= 0.0]
    return out


def _due_in_s(t: object) -> float:
    # anything selectable is accepted; only stream transports have timers
    due = getattr(t, "service_due_in_s", None)
    return math.inf if due is None else float(due())


@dataclass(frozen=True, slots=True)
class HostPortUrl:
    """A parsed ``MODE:HOST:PORT`` URL (UDP and TCP); ``port`` 0 (the listening mode only) asks the OS for
    an ephemeral port."""

    mode: str
    host: str
    port: int

    @property
    def scheme(self) -> str:
        return self.mode

    def __str__(self) -> str:
        return f"{self.mode}:{self.host}:{self.port}"


def parse_host_port_url(url: str, modes: Sequence[str], listen_mode: str) -> HostPortUrl:
    """Parse ``MODE:HOST:PORT`` for one of ``modes``; port 0 is allowed for ``listen_mode`` only."""
    mode, rest = split_scheme(url, modes)
    host, port = parse_host_port(url, rest, lowest_port=0 if mode == listen_mode else 1, example=f"{mode}:HOST:PORT")
    return HostPortUrl(mode, host, port)
