"""A MAVLink telemetry log (.tlog) writer: ``[8-byte big-endian µs timestamp][raw frame]`` per message."""

from __future__ import annotations

import logging
import math
import os
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

__all__ = ["TlogWriter", "read_tlog"]

_log = logging.getLogger(__name__)
_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Append MAVLink frames, each stamped with µs since the Unix epoch from an injected wall clock.

    This is the format MAVProxy and QGroundControl write and ``mavlogdump.py`` reads. pymavlink's
    ``setup_logfile`` writes nothing on a udpin connection, so fcbridge writes its tlogs itself.

    Write every frame sent and every valid frame received. Data is buffered and flushed every
    ``flush_interval_s`` (so a crash loses at most that much) and on ``close``.
    """

    def __init__(
        self,
        target: str | os.PathLike[str] | BinaryIO,
        *,
        clock: Callable[[], float] = time.time,
        flush_interval_s: float = 1.0,
    ) -> None:
        if not (math.isfinite(flush_interval_s) and flush_interval_s >= 0.0):
            raise ValueError(f"flush_interval_s must be finite and >= 0, got {flush_interval_s}")
        self._clock = clock
        self._flush_interval_s = flush_interval_s
        if isinstance(target, (str, os.PathLike)):
            path = Path(target)
            if path.parent and not path.parent.exists():
                path.parent.mkdir(parents=True, exist_ok=True)
            self._file: BinaryIO | None = open(path, "wb")  # noqa: SIM115 - closed in close()
            self._owns = True
            self._path: Path | None = path
        else:
            self._file = target
            self._owns = False
            self._path = None
        self._count = 0
        self._last_flush = self._clock()

    @property
    def path(self) -> Path | None:
        return self._path

    @property
    def frames_written(self) -> int:
        return self._count

    @property
    def closed(self) -> bool:
        return self._file is None

    def now(self) -> float:
        """The stamping clock's time (Unix s): to stamp a frame with when it arrived, written later."""
        return self._clock()

    def write(self, frame: bytes | bytearray, timestamp_s: float | None = None) -> None:
        """Append one raw MAVLink frame, stamped ``timestamp_s`` (Unix s) or the clock's now."""
        if self._file is None:
            raise ValueError("tlog is closed")
        t = self._clock() if timestamp_s is None else timestamp_s
        usec = max(0, int(round(t * 1e6)))
        self._file.write(_STAMP.pack(usec))
        self._file.write(bytes(frame))
        self._count += 1
        if self._flush_interval_s == 0.0 or t - self._last_flush >= self._flush_interval_s:
            self.flush()
            self._last_flush = t

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()

    def close(self) -> None:
        """Flush and (if this writer opened it) close the file; safe to call twice."""
        f, self._file = self._file, None
        if f is None:
            return
        try:
            f.flush()
        finally:
            if self._owns:
                f.close()
        _log.debug("tlog closed after %d frames", self._count)

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_tlog(data: bytes | BinaryIO) -> list[tuple[float, bytes]]:
    """Split a tlog into (timestamp_s, frame) pairs using the frames' own length fields (for tests)."""
    buf = data if isinstance(data, (bytes, bytearray)) else data.read()
    out: list[tuple[float, bytes]] = []
    i = 0
    while i + 8 < len(buf):
        (usec,) = _STAMP.unpack_from(buf, i)
        i += 8
        magic = buf[i]
        if magic == 0xFD:
            plen, incompat = buf[i + 1], buf[i + 2]
            n = 10 + plen + 2 + (13 if incompat & 0x01 else 0)
        elif magic == 0xFE:
            n = 6 + buf[i + 1] + 2
        else:
            raise ValueError(f"tlog byte {i}: not a MAVLink frame start (0x{magic:02x})")
        if i + n > len(buf):
            raise ValueError(f"tlog byte {i}: truncated frame ({len(buf) - i} of {n} bytes)")
        out.append((usec * 1e-6, bytes(buf[i : i + n])))
        i += n
    return out
