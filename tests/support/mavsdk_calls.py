"""MAVSDK calls the ground-station tests share."""

from __future__ import annotations

import socket
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any

from mavsdk.plugins.param.param import Param, ParamError, ParamResult, ProtocolVersion

__all__ = ["free_udp_port", "select_component", "within"]

# one executor for the blocking MAVSDK calls, so each can be given a timeout of its own
_POOL = ThreadPoolExecutor(max_workers=2, thread_name_prefix="mavsdk-call")


def within(timeout_s: float, what: str, fn: Callable[[], Any]) -> Any:
    """Run a blocking MAVSDK call with a wall-clock timeout (its own retries may take longer than we allow)."""
    try:
        return _POOL.submit(fn).result(timeout=timeout_s)
    except FutureTimeout:
        raise AssertionError(f"{what}: no answer within {timeout_s} s") from None


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago (where MAVSDK listens as a ground station)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def select_component(param: Param, component_id: int) -> None:
    """Point the Param plugin at one component of the system (its parameter protocol v1)."""
    try:
        param.select_component(component_id, ProtocolVersion.V1)
    except ParamError as exc:
        # mavsdk 4.1's binding reports UNKNOWN although the selection takes effect (the tests check the names)
        if exc.result != ParamResult.UNKNOWN:
            raise
