"""The URL-scheme registry above the transports: which class opens which URL, parsing and opening by URL."""

from __future__ import annotations

from collections.abc import Mapping

from fcbridge.link.transports.base import Transport, TransportFactory, TransportUrl, split_scheme
from fcbridge.link.transports.serial import SerialTransport
from fcbridge.link.transports.tcp import TcpClient, TcpServer
from fcbridge.link.transports.udp import UdpEndpoint

__all__ = ["SUPPORTED_URLS", "default_schemes", "open_transport", "parse_url"]

# for help texts: every scheme default_schemes() opens, with its shape
SUPPORTED_URLS = ("udpin:HOST:PORT", "udpout:HOST:PORT", "tcp:HOST:PORT", "tcpin:HOST:PORT", "serial:DEVICE:BAUD")


def default_schemes() -> Mapping[str, TransportFactory]:
    """The URL schemes fcbridge speaks; adding a transport is one class and one line here."""
    return {
        "udpin": UdpEndpoint,
        "udpout": UdpEndpoint,
        "tcp": TcpClient,
        "tcpin": TcpServer,
        "serial": SerialTransport,
    }


def parse_url(url: str, schemes: Mapping[str, TransportFactory] | None = None) -> TransportUrl:
    """Parse any supported link URL (``udpin:``, ``udpout:``, ``tcp:``, ``tcpin:``, ``serial:``).

    Raises ValueError naming the URL and what is wrong with it (unknown scheme, missing or bad port,
    unresolvable host, bad baud rate).
    """
    table = default_schemes() if schemes is None else schemes
    scheme, _ = split_scheme(url, list(table))
    return table[scheme].parse_url(url)


def open_transport(
    url: str | TransportUrl, schemes: Mapping[str, TransportFactory] | None = None, **kwargs: object
) -> Transport:
    """Open the transport a URL names; keyword options go to its class.

    Every class takes ``clock``, ``max_datagram_bytes`` (the largest datagram, or the read size of a
    stream) and ``peer_only`` (UDP: drop datagrams from anyone but the peer; a stream has one peer
    anyway); the rest are per class (``peer_stale_s`` for UDP, ``backoff_*`` for the TCP client).

    Raises ValueError for a bad URL and OSError (naming the URL) when it cannot be opened.
    """
    table = default_schemes() if schemes is None else schemes
    if not isinstance(url, str):
        return table[url.scheme](url, **kwargs)
    # the class is chosen by the scheme as written: a parser may map it to another URL type
    factory = table[split_scheme(url, list(table))[0]]
    return factory(factory.parse_url(url), **kwargs)
