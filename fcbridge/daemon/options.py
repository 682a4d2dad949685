"""The daemon's link and run options (the control settings come from Config)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from fcbridge.link.signing import SigningConfig

__all__ = ["AUTOPILOT_CHOICES", "TELEMETRY_CHOICES", "DaemonOptions"]

AUTOPILOT_CHOICES = ("auto", "fcbridge", "ardupilot", "px4")
TELEMETRY_CHOICES = ("auto", "lockstep", "latest")


@dataclass(frozen=True, slots=True)
class DaemonOptions:
    """Link and run options of the daemon.

    system_id: the vehicle to fly, and the daemon's own system id (it is that system's component 191);
    None = the first autopilot heard. autopilot: the profile (``auto`` = from the HEARTBEAT's autopilot
    field). telemetry: ``lockstep`` (one stamp per set, fcbridge's simulator), ``latest`` (each message
    at its own time, real autopilots) or ``auto`` (lockstep exactly for the fcbridge profile).
    background_designs: the designs a ground-station change asks for run in a worker process while the daemon
    flies on (fcbridge.daemon.designs; the command line's daemons); off, they run in the loop, holding it for
    their 0.3–1 s.
    """

    connect_url: str = "udpout:127.0.0.1:14560"
    system_id: int | None = 1
    heartbeat_wait_s: float = 10.0
    link_timeout_s: float = 0.5
    auto_engage: bool = False
    duration_s: float = 0.0
    tlog_path: str | None = None
    telemetry_report_hz: float = 5.0
    enforce_solve_budget: bool = True
    signing: SigningConfig | None = None
    record_path: str | None = None
    autopilot: str = "fcbridge"
    telemetry: str = "auto"
    background_designs: bool = False

    def __post_init__(self) -> None:
        if self.system_id is not None and not (isinstance(self.system_id, int) and 1 <= self.system_id <= 255):
            raise ValueError(f"target system must be in [1, 255], got {self.system_id!r}")
        if self.autopilot not in AUTOPILOT_CHOICES:
            raise ValueError(f"autopilot must be one of {', '.join(AUTOPILOT_CHOICES)}, got {self.autopilot!r}")
        if self.telemetry not in TELEMETRY_CHOICES:
            raise ValueError(f"telemetry must be one of {', '.join(TELEMETRY_CHOICES)}, got {self.telemetry!r}")
        for name in ("heartbeat_wait_s", "link_timeout_s", "telemetry_report_hz"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if not (math.isfinite(self.duration_s) and self.duration_s >= 0):
            raise ValueError(f"duration_s must be finite and ≥ 0, got {self.duration_s!r}")
