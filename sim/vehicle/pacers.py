"""The drivers: run_vehicle opens the links and paces one VehicleCore in lockstep or in real time."""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from fcbridge.link.tlog import TlogWriter
from fcbridge.link.transports.base import Transport, wait_readable
from fcbridge.link.transports.registry import open_transport
from sim.plants.aircraft import SimAircraft
from sim.vehicle.config import VehicleConfig
from sim.vehicle.core import VehicleCore
from sim.vehicle.links import Link
from sim.vehicle.report import VehicleReport
from sim.vehicle.routing import Outgoing

__all__ = ["LockstepPacer", "RealtimePacer", "run_vehicle"]

_log = logging.getLogger(__name__)
_DATAGRAM_BYTES = 1400  # safe on any network
_MAX_LAG_S = 0.25  # real time this far behind the wall clock resynchronises instead of catching up
# what a pacer tick returns instead of a wall deadline: the run flew duration_s / a lockstep step was taken
_DURATION, _STEPPED = "duration", "stepped"


class _Sender:
    """Sends the core's frames; consecutive frames for one link share a datagram (≤ 1400 bytes).

    The lockstep telemetry set is then one send and one wake-up of the daemon instead of three.
    """

    def __init__(self, endpoints: Mapping[Link, Transport]) -> None:
        self._endpoints = endpoints

    def __call__(self, out: Sequence[Outgoing]) -> None:
        pending: dict[Link, list[bytes]] = {}  # per link, in the order links first appear
        size: dict[Link, int] = {}
        for o in out:
            link, frame = o.link, o.frame
            frames = pending.get(link)
            if frames is None:
                pending[link], size[link] = [frame], len(frame)
            elif size[link] + len(frame) > _DATAGRAM_BYTES:
                self._send(link, frames)
                pending[link], size[link] = [frame], len(frame)
            else:
                frames.append(frame)
                size[link] += len(frame)
        for link, frames in pending.items():
            self._send(link, frames)

    def _send(self, link: Link, frames: list[bytes]) -> None:
        ep = self._endpoints.get(link)
        if ep is not None:
            ep.send(b"".join(frames))


@dataclass(slots=True)
class _PacingClock:
    """The vehicle time the pacers share: real time maps wall to boot time as boot_ref + (wall − wall_ref)."""

    boot_ref: float
    wall_ref: float
    boot_s: float = 0.0
    next_phys: float = 0.0  # wall time of the next real-time physics step
    suspended: bool = False  # lockstep timed out: real time until GUIDED is engaged again

    def boot_at(self, wall: float) -> float:
        return self.boot_ref + (wall - self.wall_ref)

    def rebase(self, boot_s: float, wall: float) -> None:
        self.boot_ref, self.wall_ref = boot_s, wall


class LockstepPacer:
    """Steps the core one control period per awaited target (the protocol in VehicleCore's docstring)."""

    def __init__(
        self,
        core: VehicleCore,
        config: VehicleConfig,
        send: Callable[[Sequence[Outgoing]], None],
        clock: _PacingClock,
        done: Callable[[], bool],
    ) -> None:
        self._core, self._cfg, self._send, self._clk, self._done = core, config, send, clock, done
        self.on = False
        self._boot_ms = 0
        self._wait_start = 0.0

    def follow(self, engaged: bool, was_engaged: bool, wall: float) -> None:
        """Engage lockstep when GUIDED is engaged, pause it when it is not."""
        core, clk = self._core, self._clk
        if self._cfg.lockstep and engaged and not was_engaged:
            self.on, clk.suspended = True, False
            # strictly after every time_boot_ms already sent: a set stamped like the last idle one
            # would be taken for a duplicate by the daemon, and lockstep would wait for nothing
            self._boot_ms = int(math.floor(clk.boot_s * 1000.0)) + self._cfg.control_period_ms
            core.set_lockstep_active(True)
            _log.info("lockstep engaged at t=%d ms", self._boot_ms)
        if self.on and not engaged:
            self.on = False
            core.set_lockstep_active(False)
            clk.rebase(self._boot_ms / 1000.0, wall)
            _log.info("lockstep paused at t=%d ms", self._boot_ms)
        if not engaged:
            clk.suspended = False

    def tick(self, wall: float) -> float | str:
        """Send the set, step on its target (and send the next set), or time out.

        Returns _STEPPED (stepped, and the driver decides what follows), _DURATION or the wall deadline.
        """
        core, clk, cfg = self._core, self._clk, self._cfg
        clk.boot_s = self._boot_ms / 1000.0
        if core.awaiting_time_boot_ms is None:
            self._begin(wall)
        elif core.lockstep_ready:
            dt = 1.0 / cfg.physics_rate_hz
            for k in range(cfg.physics_substeps):
                self._send(core.step_physics(dt, boot_s=clk.boot_s + k * dt, wall_s=wall))
            self._boot_ms += cfg.control_period_ms
            core.finish_lockstep_step(self._boot_ms)
            clk.boot_s = self._boot_ms / 1000.0
            if self._done():
                return _DURATION
            if not core.engaged:
                return _STEPPED  # the driver pauses lockstep (follow)
            # still engaged: the next set goes out now, without a turn of the driver's loop in between,
            # since the daemon is waiting for it
            self._begin(wall)
        elif wall - self._wait_start > cfg.lockstep_timeout_s:
            self._send(core.lockstep_timeout(boot_s=clk.boot_s, wall_s=wall))
            self.on, clk.suspended = False, True
            clk.rebase(clk.boot_s, wall)
            clk.next_phys = wall
            return math.inf
        return self._wait_start + cfg.lockstep_timeout_s

    def _begin(self, wall: float) -> None:
        self._send(self._core.begin_lockstep_step(self._boot_ms, wall_s=wall))
        self._wait_start = wall


class RealtimePacer:
    """Steps the physics on the wall clock once armed (in lockstep configs: only after a lockstep timeout)."""

    def __init__(
        self,
        core: VehicleCore,
        config: VehicleConfig,
        send: Callable[[Sequence[Outgoing]], None],
        clock: _PacingClock,
        done: Callable[[], bool],
    ) -> None:
        self._core, self._cfg, self._send, self._clk, self._done = core, config, send, clock, done

    def tick(self, wall: float) -> float | str:
        """Step every physics period due by wall; returns _DURATION or the wall deadline."""
        core, clk, cfg = self._core, self._clk, self._cfg
        dt = 1.0 / cfg.physics_rate_hz
        clk.boot_s = clk.boot_at(wall)
        if not (core.armed and (not cfg.lockstep or clk.suspended)):
            clk.next_phys = wall + dt
            return math.inf
        if wall - clk.next_phys > _MAX_LAG_S:
            # far behind the wall clock (stalled machine): resynchronise, do not spiral
            core.note_realtime_overrun()
            clk.next_phys = wall
        while clk.next_phys <= wall:
            self._send(core.step_physics(dt, boot_s=max(0.0, clk.boot_at(clk.next_phys)), wall_s=wall))
            clk.next_phys += dt
            if self._done():
                return _DURATION
        return clk.next_phys


def _drive(
    core: VehicleCore,
    config: VehicleConfig,
    endpoints: Mapping[Link, Transport],
    stop: threading.Event,
    clock: Callable[[], float],
    t0: float,
) -> str:
    """The loop around both pacers: pace, service the streams, wait for input; returns the stop reason."""
    send = _Sender(endpoints)
    eps = list(endpoints.values())
    links = {id(e): link for link, e in endpoints.items()}
    clk = _PacingClock(boot_ref=0.0, wall_ref=t0, next_phys=t0)
    duration = config.duration_s

    def done() -> bool:
        return duration > 0.0 and core.aircraft_state.time_s >= duration - 1e-9

    lockstep = LockstepPacer(core, config, send, clk, done)
    realtime = RealtimePacer(core, config, send, clk, done)
    was_engaged = False
    while not stop.is_set():
        wall = clock()
        engaged = core.engaged
        lockstep.follow(engaged, was_engaged, wall)
        was_engaged = engaged
        deadline = math.inf
        if lockstep.on:
            r = lockstep.tick(wall)
            if r == _DURATION:
                return _DURATION
            if r == _STEPPED:
                continue
            deadline = r if lockstep.on else math.inf
        if not lockstep.on:
            r = realtime.tick(wall)
            if r == _DURATION:
                return _DURATION
            deadline = r
        send(core.service(boot_s=clk.boot_s, wall_s=wall))
        deadline = min(deadline, core.next_service_wall())
        for ep in wait_readable(eps, min(0.05, max(0.0, deadline - clock()))):
            for d in ep.recv_all():
                send(
                    core.receive(
                        links[id(ep)],
                        d.data,
                        boot_s=clk.boot_s,
                        wall_s=clock(),
                        stream=ep.is_stream,
                        connection=d.connection,
                    )
                )
    return "stopped"


def _open_endpoints(
    config: VehicleConfig, clock: Callable[[], float], endpoints: dict[Link, Transport]
) -> dict[str, str]:
    """Open the companion (and GCS) link into endpoints; returns the bound URLs (ephemeral ports resolved)."""
    endpoints[Link.COMPANION] = open_transport(
        config.companion_url, max_datagram_bytes=config.max_datagram_bytes, clock=clock, peer_only=True
    )
    if config.gcs_url is not None:
        endpoints[Link.GCS] = open_transport(
            config.gcs_url, max_datagram_bytes=config.max_datagram_bytes, clock=clock, peer_only=True
        )
    ports = {}
    for link, ep in endpoints.items():
        ports[link.value] = ep.bound_url
    return ports


def _install_stop_signals(stop: threading.Event, reason: list[str]) -> list[tuple[int, Any]]:
    """SIGINT / SIGTERM set stop (reason "signal"), only from the main thread; returns what to restore."""
    restore: list[tuple[int, Any]] = []
    if threading.current_thread() is threading.main_thread():

        def _on_signal(signum: int, _frame: Any) -> None:
            reason[0] = "signal"
            stop.set()

        for sig in (signal.SIGINT, signal.SIGTERM):
            restore.append((sig, signal.signal(sig, _on_signal)))
    return restore


def _report(
    core: VehicleCore,
    config: VehicleConfig,
    reason: str,
    wall_time_s: float,
    endpoints: Mapping[Link, Transport],
    tlog: TlogWriter | None,
    ports: Mapping[str, str],
) -> VehicleReport:
    state = core.aircraft_state
    return VehicleReport(
        reason=reason,
        lockstep=config.lockstep,
        sim_time_s=state.time_s,
        time_boot_ms=core.time_boot_ms,
        wall_time_s=wall_time_s,
        final_state=state,
        counters=core.counters(),
        codec=core.codec_counters(),
        transport={link.value: ep.counters() for link, ep in endpoints.items()},
        tlog_path=config.tlog_path,
        tlog_frames=tlog.frames_written if tlog else 0,
        ports=ports,
    )


def run_vehicle(
    config: VehicleConfig,
    aircraft: SimAircraft,
    *,
    stop: threading.Event | None = None,
    clock: Callable[[], float] = time.monotonic,
    wall_clock_unix: Callable[[], float] = time.time,
    on_ready: Callable[[Mapping[str, str]], None] | None = None,
) -> VehicleReport:
    """Run the vehicle until ``stop`` is set, SIGINT/SIGTERM arrives, or duration_s is flown.

    Opens the links, calls ``on_ready`` with the bound endpoints (ephemeral ports resolved), and
    drives one VehicleCore in real time or in lockstep (config.lockstep). Signal handlers are
    installed only when called from the main thread, and restored on return. The tlog is flushed
    and the sockets closed on every exit path.
    """
    stop_event = stop if stop is not None else threading.Event()
    reason = ["stopped"]
    restore = _install_stop_signals(stop_event, reason)
    tlog = TlogWriter(config.tlog_path, clock=wall_clock_unix) if config.tlog_path else None
    endpoints: dict[Link, Transport] = {}
    core: VehicleCore | None = None
    try:
        ports = _open_endpoints(config, clock, endpoints)
        core = VehicleCore(config, aircraft, wall_clock_unix=wall_clock_unix, frame_sink=tlog.write if tlog else None)
        if on_ready is not None:
            on_ready(dict(ports))
        t0 = clock()
        final_reason = _drive(core, config, endpoints, stop_event, clock, t0)
        if final_reason != "stopped":
            reason[0] = final_reason
        for o in core.shutdown(reason[0]):
            ep = endpoints.get(o.link)
            if ep is not None:
                ep.send(o.frame)
        return _report(core, config, reason[0], clock() - t0, endpoints, tlog, ports)
    finally:
        for ep in endpoints.values():
            ep.close()
        if tlog is not None:
            if core is not None:
                core.flush_log()  # frames still queued when the run ended on an error
            tlog.close()
        for sig, old in restore:
            signal.signal(sig, old)
