"""The daemon core and the simulated vehicle core flown against each other on one fake clock, without sockets.

What `fcbridge daemon --connect … --autopilot X --engage` against `fcbridge sim --listen … --autopilot X
--realtime` does over loopback, in process and reproducible: the vehicle services its streams and steps
its physics on the clock (as its RealtimePacer does), the daemon polls on the same clock, and every frame
is delivered after a fixed latency. Only the companion link exists (no ground station).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from fcbridge.config import Config, load_config
from fcbridge.daemon.core import DaemonCore
from fcbridge.daemon.options import DaemonOptions
from fcbridge.daemon.phase import ExitReason
from sim.plants.registry import build_aircraft
from sim.vehicle.config import VehicleConfig
from sim.vehicle.core import VehicleCore
from sim.vehicle.links import Link

__all__ = ["ACCEPTANCE_START", "CoreFlight", "fly_cores", "held_max_deg"]

WALL = 1.7e9  # a fixed wall clock: MAVLink signing and tlogs only
# issue #10's acceptance case: a climbing right turn 60° off the reference course, back to (χ, γ) = (0, 0)
ACCEPTANCE_START = ("scenario.course0_deg=60", "scenario.flight_path0_deg=8", "scenario.roll0_deg=20")


@dataclass(frozen=True)
class CoreFlight:
    """The aircraft's true (t_s, χ, γ) after every physics step once armed, and why the daemon's session ended."""

    t_s: np.ndarray
    course_rad: np.ndarray
    flight_path_rad: np.ndarray
    exit_reason: ExitReason | None
    engaged: bool
    config: Config
    daemon: DaemonCore  # as the flight left it: its record (path.recorder), faults and config


def held_max_deg(flight: CoreFlight, last_s: float = 5.0) -> tuple[float, float]:
    """max |χ| and max |γ| (deg) over the last ``last_s`` of the flight."""
    tail = flight.t_s >= flight.t_s[-1] - last_s
    return (
        float(np.degrees(np.abs(flight.course_rad[tail])).max()),
        float(np.degrees(np.abs(flight.flight_path_rad[tail])).max()),
    )


def fly_cores(
    autopilot: str,
    sets: Sequence[str] = (),
    *,
    duration_s: float = 40.0,
    plant: str = "kinematic",
    latency_s: float = 0.001,
    step_s: float = 0.002,
    vehicle_params: dict[str, float] | None = None,
    events: dict[float, Callable[[VehicleCore], None]] | None = None,
    sent: list[tuple[float, bytes]] | None = None,
    received: list[tuple[float, bytes]] | None = None,
    observe: Callable[[VehicleCore, DaemonCore, float], None] | None = None,
) -> CoreFlight:
    """Fly ``duration_s`` engaged (the daemon's --duration) and return the flight; ``sets`` are --set overrides.

    ``vehicle_params``: the vehicle's parameters set before link-up; ``events``: {time: callable(vehicle)};
    ``sent`` / ``received``: filled with (time, datagram) of everything the daemon sent / was given;
    ``observe(vehicle, daemon, now)`` is called after every physics step once armed."""
    config = load_config(None, [*ACCEPTANCE_START, *sets])
    rate = 1.0 / config.scenario.dt_s
    vehicle = VehicleCore(
        VehicleConfig(
            autopilot=autopilot,
            companion_url="udpin:127.0.0.1:0",
            gcs_url=None,
            control_rate_hz=rate,
            physics_rate_hz=rate,
            roll_limit_deg=config.limits.roll_max_deg,
            load_factor_min=config.limits.load_factor_min,
            load_factor_max=config.limits.load_factor_max,
        ),
        build_aircraft(plant, config),
        wall_clock_unix=lambda: WALL,
    )
    for name, value in (vehicle_params or {}).items():
        vehicle.params.set(name, value)
    pending = sorted((events or {}).items())
    daemon = DaemonCore(
        config,
        DaemonOptions(autopilot=autopilot, auto_engage=True, duration_s=duration_s, enforce_solve_budget=False),
        wall_clock=lambda: WALL,
    )
    queue: list[tuple[float, int, str, bytes]] = []  # (delivery time, order, to, data)
    seq = 0

    def post(at: float, to: str, data: bytes) -> None:
        nonlocal seq
        heapq.heappush(queue, (at, seq, to, data))
        seq += 1

    dt_phys = 1.0 / rate
    n_steps = round((duration_s + 15.0) / step_s)  # time to link up and engage, then the flight
    next_phys, rc = 0.0, None
    t_hist: list[float] = []
    chi_hist: list[float] = []
    gamma_hist: list[float] = []
    for k in range(n_steps):
        now = k * step_s
        while pending and now >= pending[0][0]:
            pending.pop(0)[1](vehicle)
        out = []
        if vehicle.armed and now >= next_phys - 1e-9:
            out += vehicle.step_physics(dt_phys, boot_s=next_phys, wall_s=now)
            next_phys += dt_phys
            s = vehicle.aircraft_state
            t_hist.append(now)
            chi_hist.append(s.course_rad)
            gamma_hist.append(s.flight_path_rad)
            if observe is not None:
                observe(vehicle, daemon, now)
        elif not vehicle.armed:
            next_phys = now + dt_phys
        out += vehicle.service(boot_s=now, wall_s=now)
        for o in out:
            if o.link is Link.COMPANION:
                post(now + latency_s, "daemon", o.frame)
        while queue and queue[0][0] <= now + 1e-12:
            _, _, to, data = heapq.heappop(queue)
            if to == "daemon":
                daemon.receive(data, now)
                if received is not None:
                    received.append((now, data))
            else:
                for o in vehicle.receive(Link.COMPANION, data, boot_s=now, wall_s=now):
                    if o.link is Link.COMPANION:
                        post(now + latency_s, "daemon", o.frame)
        rc = daemon.poll(now)
        for frames in daemon.take_outgoing():
            post(now + latency_s, "vehicle", b"".join(frames))
            if sent is not None:
                sent.append((now, b"".join(frames)))
        if rc is not None:
            break
    engaged = daemon.engaged_at_s is not None
    if not t_hist:
        t_hist, chi_hist, gamma_hist = [0.0], [math.nan], [math.nan]
    return CoreFlight(np.array(t_hist), np.array(chi_hist), np.array(gamma_hist), rc, engaged, config, daemon)
