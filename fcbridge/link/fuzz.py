"""Seeded generators of hostile MAVLink input for fuzzing the daemon's and the vehicle's input paths."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from fcbridge.link.constants import (
    AUTOPILOT_COMPONENT_ID,
    COMPANION_COMPONENT_ID,
    NZ_TARGET_NAME,
    mavlink,
)
from fcbridge.link.framing import MavCodec

__all__ = ["hostile_datagrams", "hostile_stream", "NASTY_FLOATS"]

# float32 fields on the wire: the extremes that still encode
NASTY_FLOATS = (math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, 0.0, -0.0, 1e6, -1e6)


def _nasty(rng: np.random.Generator, typical: float) -> float:
    if rng.random() < 0.5:
        return float(NASTY_FLOATS[int(rng.integers(len(NASTY_FLOATS)))])
    # min/max, not np.clip: the same value for a finite float, without numpy's per-call overhead on a scalar
    return min(max(float(rng.normal(typical, 10 * abs(typical) + 1)), -3.4e38), 3.4e38)


def _i32(rng: np.random.Generator) -> int:
    """A random int32 field value."""
    return int(rng.integers(-(2**31), 2**31))


def _i16(rng: np.random.Generator) -> int:
    """A random int16 field value."""
    return int(rng.integers(-(2**15), 2**15))


def _telemetry_messages(rng: np.random.Generator, m: mavlink.MAVLink, t_ms: int) -> list:
    """HEARTBEAT and the lockstep telemetry set (ATTITUDE, GLOBAL_POSITION_INT, SCALED_IMU)."""
    return [
        m.heartbeat_encode(
            int(rng.integers(0, 40)),
            int(rng.integers(0, 20)),
            int(rng.integers(0, 256)),
            int(rng.integers(0, 2**32)),
            int(rng.integers(0, 9)),
        ),
        m.attitude_encode(
            t_ms,
            _nasty(rng, 0.3),
            _nasty(rng, 0.1),
            _nasty(rng, 1.0),
            _nasty(rng, 0.1),
            _nasty(rng, 0.1),
            _nasty(rng, 0.1),
        ),
        m.global_position_int_encode(
            t_ms,
            _i32(rng),
            _i32(rng),
            _i32(rng),
            _i32(rng),
            _i16(rng),
            _i16(rng),
            _i16(rng),
            int(rng.integers(0, 65536)),
        ),
        m.scaled_imu_encode(
            t_ms, _i16(rng), _i16(rng), _i16(rng), _i16(rng), _i16(rng), _i16(rng), _i16(rng), _i16(rng), _i16(rng)
        ),
    ]


def _target_and_param_messages(rng: np.random.Generator, m: mavlink.MAVLink, t_ms: int) -> list:
    """SET_ATTITUDE_TARGET and the parameter protocol (PARAM_SET, PARAM_REQUEST_READ / _LIST)."""
    return [
        m.set_attitude_target_encode(
            t_ms,
            int(rng.integers(0, 256)),
            int(rng.integers(0, 256)),
            int(rng.integers(0, 256)),
            [_nasty(rng, 0.5) for _ in range(4)],
            _nasty(rng, 0.1),
            _nasty(rng, 0.1),
            _nasty(rng, 0.1),
            _nasty(rng, 0.5),
        ),
        m.param_set_encode(
            int(rng.integers(0, 256)),
            int(rng.integers(0, 256)),
            bytes(rng.integers(32, 127, size=int(rng.integers(1, 17)), dtype=np.uint8)),
            _nasty(rng, 1.0),
            int(rng.integers(0, 12)),
        ),
        m.param_set_encode(1, COMPANION_COMPONENT_ID, b"FCB_KP11", _nasty(rng, 3.0), 9),
        m.param_request_read_encode(1, int(rng.integers(0, 256)), b"FCB_KI22", int(rng.integers(-5, 40))),
        m.param_request_list_encode(1, COMPANION_COMPONENT_ID),
    ]


def _command_messages(rng: np.random.Generator, m: mavlink.MAVLink, t_ms: int) -> list:
    """Commands, mode and stream requests, the n_z target and a STATUSTEXT of random bytes."""
    return [
        m.command_long_encode(
            1, int(rng.integers(0, 256)), int(rng.integers(0, 65536)), 0, *[_nasty(rng, 1.0) for _ in range(7)]
        ),
        m.named_value_float_encode(t_ms, NZ_TARGET_NAME.encode("ascii"), _nasty(rng, 1.0)),
        m.command_long_encode(
            1,
            AUTOPILOT_COMPONENT_ID,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            0,
            mavlink.MAVLINK_MSG_ID_ATTITUDE,
            _nasty(rng, 1e4),
            0,
            0,
            0,
            0,
            0,
        ),
        m.request_data_stream_encode(
            1, 1, int(rng.integers(0, 256)), int(rng.integers(0, 65536)), int(rng.integers(0, 2))
        ),
        m.set_mode_encode(1, int(rng.integers(0, 256)), int(rng.integers(0, 2**32))),
        m.mission_request_list_encode(1, 1, 0),
        m.statustext_encode(int(rng.integers(0, 8)), bytes(rng.integers(0, 256, size=50, dtype=np.uint8))),
    ]


class _Frames:
    """The frames of one `_valid_frames` call, packed only when picked (most are not).

    A frame's bytes are those `codec.encode` would have given in list order: frame i carries sequence
    number seq₀ + i and its drawn source ids; the codec's sequence number moves past all of them at once.
    """

    __slots__ = ("_mav", "_msgs", "_sources", "_seq0", "_packed")

    def __init__(self, codec: MavCodec, msgs: list, sources: list[tuple[int, int]]) -> None:
        self._mav = codec.mav
        self._msgs, self._sources = msgs, sources
        self._seq0 = self._mav.seq
        self._mav.seq = (self._seq0 + len(msgs)) % 256
        self._packed: dict[int, bytes] = {}

    def __len__(self) -> int:
        return len(self._msgs)

    def __getitem__(self, i: int) -> bytes:
        frame = self._packed.get(i)
        if frame is None:
            mav = self._mav
            kept = mav.seq, mav.srcSystem, mav.srcComponent
            mav.seq = (self._seq0 + i) % 256
            mav.srcSystem, mav.srcComponent = self._sources[i]
            frame = self._packed[i] = bytes(self._msgs[i].pack(mav))
            mav.seq, mav.srcSystem, mav.srcComponent = kept
        return frame


def _valid_frames(rng: np.random.Generator, codec: MavCodec, t_ms: int) -> _Frames:
    """Frames of the messages both sides parse, with fields that are often absurd.

    The random draws happen in list order (telemetry, target and parameters, commands), then one
    source draw per frame: the same seed gives the same frames.
    """
    m = codec.mav
    msgs = _telemetry_messages(rng, m, t_ms)
    msgs += _target_and_param_messages(rng, m, t_ms)
    msgs += _command_messages(rng, m, t_ms)
    sources = [(int(rng.integers(0, 256)), int(rng.integers(0, 256))) if rng.random() < 0.2 else (1, 1) for _ in msgs]
    return _Frames(codec, msgs, sources)


def hostile_datagrams(seed: int, count: int) -> Iterator[bytes]:
    """`count` datagrams: random bytes, truncated / concatenated / bit-flipped frames, frames with
    NaN, ±inf and out-of-range fields, wrong ids, unknown message ids and replayed sequence numbers."""
    rng = np.random.default_rng(seed)
    codec = MavCodec(1, 1)
    replay: list[bytes] = []
    t_ms = 1000
    for _ in range(count):
        t_ms += 10
        kind = int(rng.integers(8))
        if kind == 0:
            yield rng.integers(0, 256, size=int(rng.integers(0, 600)), dtype=np.uint8).tobytes()
            continue
        frames = _valid_frames(rng, codec, t_ms)
        pick = frames[int(rng.integers(len(frames)))]
        if kind == 1:
            yield pick[: int(rng.integers(0, len(pick)))]
        elif kind == 2:
            yield b"".join(frames[int(i)] for i in rng.integers(0, len(frames), size=int(rng.integers(2, 8))))
        elif kind == 3:
            b = bytearray(pick)
            for _ in range(int(rng.integers(1, 4))):
                b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
            yield bytes(b)
        elif kind == 4:
            b = bytearray(pick)
            # an unknown message id (MAVLink 2 id field, bytes 7..9) with the CRC left as is
            b[7:10] = int(rng.integers(60000, 2**24)).to_bytes(3, "little")
            yield bytes(b)
        elif kind == 5 and replay:
            yield replay[int(rng.integers(len(replay)))]  # replayed sequence number and content
        else:
            replay.append(pick)
            if len(replay) > 64:
                replay.pop(0)
            yield pick


def hostile_stream(seed: int, count: int) -> Iterator[bytes]:
    """`count` reads (and the rest, if any) of a hostile byte stream (TCP, serial): the hostile datagrams
    run together and cut at random points, so frames are split across reads, several share one,
    garbage runs between them, and a cut frame is followed directly by the next."""
    rng = np.random.default_rng((seed, 0x5713))  # the cuts drawn apart from the content
    source = hostile_datagrams(seed, count)
    pending = b""
    for _ in range(count):
        pending += next(source, b"")
        if rng.random() < 0.1:
            pending += bytes([0xFD, 0xFF, 0x00])  # a header promising 255 bytes that never come
        cut = int(rng.integers(0, len(pending) + 1)) if rng.random() < 0.7 else len(pending)
        yield pending[:cut]
        pending = pending[cut:]
    if pending:
        yield pending
