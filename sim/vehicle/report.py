"""The report of a finished run."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields, is_dataclass
from typing import Any

from fcbridge.link.drops import CodecCounters
from fcbridge.link.transports.base import TransportCounters
from sim.plants.aircraft import AircraftState
from sim.vehicle.counters import VehicleCounters

__all__ = ["VehicleReport"]


@dataclass(frozen=True, slots=True)
class VehicleReport:
    """The end of a run: why it stopped, how far it got, and every counter."""

    reason: str
    lockstep: bool
    sim_time_s: float
    time_boot_ms: int
    wall_time_s: float
    final_state: AircraftState
    counters: VehicleCounters
    codec: Mapping[str, CodecCounters]
    transport: Mapping[str, TransportCounters]
    tlog_path: str | None
    tlog_frames: int
    ports: Mapping[str, str]

    @property
    def real_time_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else 0.0

    def to_dict(self) -> dict[str, Any]:
        def conv(v: Any) -> Any:
            if is_dataclass(v) and not isinstance(v, type):
                out = {f.name: conv(getattr(v, f.name)) for f in fields(v)}
                if isinstance(v, CodecCounters):
                    out["dropped_total"] = v.dropped_total
                return out
            if isinstance(v, Mapping):
                return {str(k): conv(x) for k, x in v.items()}
            return v

        d = conv(self)
        d["real_time_factor"] = self.real_time_factor
        return d
