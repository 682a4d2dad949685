"""In-memory doubles for driving the daemon and the vehicle core without sockets."""

from __future__ import annotations

from typing import Any

__all__ = ["CaptureLink", "FakeClock", "captured_daemon", "gcs_param_set"]


class CaptureLink:
    """A transport (the daemon's `link`) that records every datagram sent and never receives anything;
    ``is_stream`` makes the daemon decode its input as a byte stream, as on TCP and serial."""

    def __init__(self, *, is_stream: bool = False) -> None:
        self.sent: list[bytes] = []
        self.is_stream = is_stream

    def send(self, data: bytes) -> bool:
        self.sent.append(bytes(data))
        return True

    def recv(self, timeout_s: float = 0.0) -> None:
        return None

    def counters(self) -> None:
        return None

    def close(self) -> None:
        pass


class FakeClock:
    """A monotonic clock that moves only when told: `clock()` is the time, `advance(dt)` moves it."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


def captured_daemon(*overrides: str, autopilot: str = "fcbridge") -> Any:
    """An in-process ControllerDaemon on the default config with ``--set``-style overrides, sending into a
    CaptureLink (``daemon.link.sent``), its stage-2 budget off; ``autopilot`` as ``--autopilot``."""
    from fcbridge.config import load_config
    from fcbridge.daemon.loop import ControllerDaemon
    from fcbridge.daemon.options import DaemonOptions

    options = DaemonOptions(autopilot=autopilot, enforce_solve_budget=False)
    return ControllerDaemon(load_config(None, list(overrides)), options, link=CaptureLink())


def gcs_param_set(daemon: Any, name: str, value: float, param_type: int | None = None) -> None:
    """A ground station's PARAM_SET (system 255) to component 191 through the daemon's own decoder; ``value``
    is the wire's param_value, of ``param_type`` (default REAL32)."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    kind = mavlink.MAV_PARAM_TYPE_REAL32 if param_type is None else param_type
    msg = mavlink.MAVLink_param_set_message(1, 191, name.encode(), value, kind)
    daemon.process_datagram(msg.pack(gcs))
