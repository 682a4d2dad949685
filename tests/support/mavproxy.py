"""The real MAVProxy as a ground station in loopback tests: a session on a UDP port and a relay for runs
whose vehicle pushes its GCS link to a port of the test's own."""

from __future__ import annotations

import re
import select
import socket
import sys
import threading
import time
from pathlib import Path
from typing import Self

from .processes import Proc, child_env

__all__ = ["MAVPROXY", "GcsRelay", "mavproxy", "quit_mavproxy", "reply_to", "until_shown"]

MAVPROXY = Path(sys.executable).parent / "mavproxy.py"


def mavproxy(master_port: int, home: Path, *, param_ftp: bool = False) -> Proc:
    """MAVProxy connecting (udpout, so it speaks first) to a vehicle GCS link listening on `master_port`; its
    state goes to `home` and it reads commands from stdin. ``param_ftp``: MAVProxy's default, parameters asked
    for over MAVFTP first (off: the parameter protocol straight away)."""
    env = child_env(HOME=str(home))
    env.pop("MAVLINK20", None)
    args = [sys.executable, str(MAVPROXY), f"--master=udpout:127.0.0.1:{master_port}", "--no-state"]
    return Proc(args + ([] if param_ftp else ["--cmd=set param_ftp False"]), env=env, stdin=True)


def quit_mavproxy(mp: Proc, timeout: float = 20.0) -> None:
    """Ask MAVProxy to exit and wait for it."""
    mp.write("set requireexit True")
    mp.write("exit")
    # MAVProxy's input loop sits in readline until the next line: EOF lets it see the stop
    assert mp.p.stdin is not None
    mp.p.stdin.close()
    mp.p.wait(timeout=timeout)  # MAVProxy's main() ends in sys.exit(1) even on a clean exit


class GcsRelay:
    """vehicle (GCS link udpout to `vehicle_port`) ⇄ relay ⇄ MAVProxy (udpout to `mavproxy_port`).

    Both sockets are bound to port 0 and stay open for the whole test, so neither port can be taken by
    anyone else in between; each side's address is learnt from its first datagram."""

    def __init__(self) -> None:
        self._vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._vehicle_side.bind(("127.0.0.1", 0))
        self._gcs_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._gcs_side.bind(("127.0.0.1", 0))
        self.vehicle_port = self._vehicle_side.getsockname()[1]
        self.mavproxy_port = self._gcs_side.getsockname()[1]
        self._peer: dict[socket.socket, tuple[str, int]] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        socks = [self._vehicle_side, self._gcs_side]
        while not self._stop.is_set():
            ready, _, _ = select.select(socks, [], [], 0.05)
            for s in ready:
                try:
                    data, addr = s.recvfrom(65535)
                except OSError:
                    continue
                self._peer[s] = addr
                other = self._gcs_side if s is self._vehicle_side else self._vehicle_side
                if other in self._peer:
                    try:
                        other.sendto(data, self._peer[other])
                    except OSError:
                        pass  # the other side has gone: like a datagram lost

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self._vehicle_side.close()
        self._gcs_side.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def reply_to(mp: Proc, command: str, pattern: str, timeout: float) -> re.Match[str]:
    """Send `command` once and wait for `pattern` in what MAVProxy prints after it."""
    mark = mp.mark()
    mp.write(command)
    return mp.wait_text(pattern, timeout, start=mark)


def until_shown(mp: Proc, command: str, pattern: str, timeout: float, every: float = 0.5) -> re.Match[str]:
    """Send `command` (e.g. `param show X`) every `every` s until its output matches `pattern`: for state
    that changes asynchronously, such as a parameter after `param set`."""
    deadline = time.monotonic() + timeout
    mark = mp.mark()
    while True:
        mp.write(command)
        try:
            return mp.wait_text(pattern, min(every, max(0.05, deadline - time.monotonic())), start=mark)
        except AssertionError:
            if time.monotonic() >= deadline or mp.p.poll() is not None:
                raise AssertionError(
                    f"{command!r} never showed {pattern!r} within {timeout} s; output:\n{mp.text[-4000:]}"
                ) from None
