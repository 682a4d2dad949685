"""The daemon's thin loop: it owns the transport and the clock and drives the socket-free DaemonCore.

One thread; the HEARTBEAT is sent from it (through the core), so a hung controller stops heartbeating.
The transport is the only thing that blocks: `open_link` is the one place that turns a URL into a
transport, so another transport (TCP, serial) is one line there.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence

import numpy as np

from fcbridge.config import Config
from fcbridge.controller import Controller
from fcbridge.daemon.core import DaemonCore
from fcbridge.daemon.options import DaemonOptions
from fcbridge.daemon.phase import ExitReason
from fcbridge.gains import GainSet
from fcbridge.link.framing import MavCodec
from fcbridge.link.params import ParamTable
from fcbridge.link.tlog import TlogWriter
from fcbridge.link.transports.base import Transport
from fcbridge.link.transports.registry import open_transport
from fcbridge.plant import FixedWingKinematic
from fcbridge.summary import TickRecorder

__all__ = ["ControllerDaemon", "DaemonError", "open_link"]

_log = logging.getLogger(__name__)
_RECV_BUDGET = 512  # datagrams per wake-up: a flood must not starve the heartbeat and the link checks


class DaemonError(RuntimeError):
    """The daemon could not start (no vehicle heartbeat, bad link URL)."""


def open_link(url: str) -> Transport:
    """The transport for a link URL (any scheme fcbridge.link.transports knows), answering only its peer."""
    link = open_transport(url, peer_only=True)
    local = link.local_address  # (host, port) on sockets, the device path on serial
    _log.info("daemon link %s from local %s", url, f"{local[0]}:{local[1]}" if isinstance(local, tuple) else local)
    return link


class ControllerDaemon:
    """Component 191. `run()` blocks until the duration is flown, the link is lost for good, or stop().

    ``clock`` is the daemon's clock (control ticks, timeouts, ``engaged_wall_s``); the default,
    time.perf_counter, is the clock fcbridge.run measures the run's wall time with. ``wall_clock``
    stamps the tlog and MAVLink 2 signing.
    """

    def __init__(
        self,
        config: Config,
        options: DaemonOptions,
        *,
        clock: Callable[[], float] = time.perf_counter,
        wall_clock: Callable[[], float] = time.time,
        link: Transport | None = None,
    ) -> None:
        self.options = options
        self.clock = clock
        self._stop = False
        self.record = TickRecorder(options.record_path)
        self.core = DaemonCore(config, options, wall_clock=wall_clock, recorder=self.record)
        # the transport is injectable (tests and fuzzing drive the daemon without sockets)
        self.link = link if link is not None else open_link(options.connect_url)
        self.tlog = TlogWriter(options.tlog_path, clock=wall_clock) if options.tlog_path else None
        self._closed = False

    # -- what fcbridge.run and the CLI read ---------------------------------------------------------
    @property
    def codec(self) -> MavCodec:
        return self.core.codec

    @property
    def config(self) -> Config:
        return self.core.config

    @property
    def params(self) -> ParamTable:
        return self.core.gcs.params

    @property
    def controller(self) -> Controller:
        return self.core.flown.controller

    @property
    def plant(self) -> FixedWingKinematic:
        return self.core.flown.plant

    @property
    def gains(self) -> GainSet:
        return self.core.flown.gains

    @property
    def targets_sent(self) -> int:
        return self.core.targets_sent

    @property
    def engaged_wall_s(self) -> float | None:
        """The daemon's clock at the first engagement (None before)."""
        return self.core.engaged_at_s

    @property
    def stop_requested(self) -> bool:
        return self._stop

    def stop(self) -> None:
        self._stop = True

    def faults(self) -> dict[str, int]:
        """The fault counters of summary.json."""
        tc = self.link.counters()
        return self.core.faults(getattr(tc, "oversized_dropped", 0) + getattr(tc, "foreign_dropped", 0))

    def record_arrays(self) -> dict[str, np.ndarray]:
        return self.core.record.arrays()

    # -- I/O --------------------------------------------------------------------------------------------
    def _flush(self, received: Sequence[bytes] = (), received_at: float | None = None) -> None:
        """Send what the core queued, then log: ``received`` (stamped ``received_at``) before what was
        sent, so the tlog keeps cause before effect while the target is already on its way."""
        sent = self.core.take_outgoing()
        for frames in sent:
            self.link.send(b"".join(frames))
        if self.tlog:
            for f in received:
                self.tlog.write(f, received_at)
            for frames in sent:
                for frame in frames:
                    self.tlog.write(frame)

    def process_datagram(self, data: bytes, connection: int | None = None) -> None:
        """Decode one datagram (on a TCP or serial link: the next chunk of the byte stream, from
        ``connection``) and act on every valid message in it; bad input is dropped and counted.

        Order matters in lockstep, where the vehicle waits for the target: decode and tick, send, and
        only then the tlog and the tick's record row (the vehicle steps meanwhile)."""
        received_at = self.tlog.now() if self.tlog else None
        frames = self.core.receive(
            data, self.clock(), stream=getattr(self.link, "is_stream", False), connection=connection
        )
        self._flush(frames, received_at)
        self.core.finish_tick()

    def run(self) -> ExitReason:
        """Fly until the core says the session is over, or stop(); returns why it ended."""
        try:
            while not self._stop:
                now = self.clock()
                reason = self.core.poll(now)
                self._flush()
                if reason is not None:
                    return reason
                timeout = min(0.05, max(0.0, self.core.next_wakeup(now) - self.clock()))
                dg = self.link.recv(timeout_s=timeout)
                budget = _RECV_BUDGET
                while dg is not None and budget > 0:
                    self.process_datagram(dg.data, dg.connection)
                    budget -= 1
                    dg = self.link.recv(timeout_s=0.0) if budget else None
            return ExitReason.STOPPED
        finally:
            self.close()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        dropped = dict(self.codec.counters().dropped)
        _log.info(
            "daemon stopping: %d targets sent, dropped input %s",
            self.targets_sent,
            {k: v for k, v in dropped.items() if v},
        )
        self.core.shutdown()
        self.core.flown.close()  # a design still running is not waited for
        try:
            self._flush()
        except OSError:
            pass
        if self.tlog:
            self.tlog.close()
        self.record.close()
        self.link.close()
