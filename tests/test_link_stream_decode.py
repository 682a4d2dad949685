"""Tests for MavCodec.decode_stream: MAVLink parsed from a byte stream (frames split at every byte
position, several per chunk, garbage between them, reconnects); every valid frame exactly once."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v10 import ardupilotmega as mavlink1

from fcbridge.link.framing import MavCodec
from fcbridge.link.fuzz import hostile_datagrams
from fcbridge.link.signing import SigningConfig

MAX_FRAME = 280


def _frames(tx: MavCodec) -> list[bytes]:
    m = tx.mav
    frames = [
        tx.encode(m.heartbeat_encode(1, 3, 129, 15, 4)),
        tx.encode(m.attitude_encode(1000, 0.3, 0.1, 0.2, 0.01, 0.02, 0.03)),
        tx.encode(m.global_position_int_encode(1000, 1, 2, 100000, 100000, 2400, 600, -300, 0)),
        tx.encode(m.statustext_encode(6, b"\xfd\xfe garbage-looking text \xfd\x09\x00" + b"x" * 20)),
        tx.encode(m.param_value_encode(b"FCB_KP11", 1.5, 9, 20, 0)),
        tx.encode(m.scaled_imu_encode(1000, 0, 0, -1000, 0, 0, 0, 0, 0, 0)),
        tx.encode(m.heartbeat_encode(0, 0, 0, 0, 0)),  # all-zero payload: truncated on the wire
    ]
    v1 = mavlink1.MAVLink(None, srcSystem=1, srcComponent=1)
    frames.append(bytes(v1.heartbeat_encode(1, 3, 0, 0, 4).pack(v1)))  # MAVLink 1 framing too
    return frames


def _bufs(msgs) -> list[bytes]:
    return [bytes(m.get_msgbuf()) for m in msgs]


@pytest.fixture(scope="module")
def frames() -> list[bytes]:
    return _frames(MavCodec(1, 1))


def test_frames_split_at_every_byte_position_are_decoded_exactly_once(frames):
    stream = b"".join(frames)
    for k in range(len(stream) + 1):
        rx = MavCodec(255, 190)
        got = rx.decode_stream(stream[:k]) + rx.decode_stream(stream[k:])
        assert _bufs(got) == frames, k
        assert rx.stream_pending_bytes == 0 and rx.counters().dropped_total == 0
        # nothing was held back that a finished stream would still give
        assert rx.end_stream() == []


def test_one_byte_at_a_time_and_all_in_one_chunk_give_the_same_frames(frames):
    stream = b"".join(frames)
    rx = MavCodec(255, 190)
    got = []
    for b in stream:
        got += rx.decode_stream(bytes([b]))
    assert _bufs(got) == frames
    assert _bufs(MavCodec(255, 190).decode_stream(stream)) == frames
    assert _bufs(MavCodec(255, 190).decode(stream)) == frames  # the datagram path agrees
    c = rx.counters()
    assert c.frames_received == len(frames) and c.bytes_received == len(stream)


def _garbage(rng: np.random.Generator) -> bytes:
    kind = int(rng.integers(5))
    if kind == 0:
        return rng.integers(0, 256, size=int(rng.integers(1, 40)), dtype=np.uint8).tobytes()
    if kind == 1:
        return bytes([0xFD, 0xFF, 0x00])  # a v2 header claiming a 255-byte payload
    if kind == 2:
        return bytes([0xFE, 0xFF]) + rng.integers(0, 256, size=4, dtype=np.uint8).tobytes()
    if kind == 3:
        return bytes([0xFD, int(rng.integers(0, 40)), 0x01]) + rng.integers(0, 256, size=7, dtype=np.uint8).tobytes()
    return bytes([0xFD])  # a lone magic byte right before the next frame


def test_garbage_between_frames_never_hides_or_duplicates_a_frame(frames):
    rng = np.random.default_rng(7)
    for trial in range(200):
        order = [frames[int(i)] for i in rng.integers(0, len(frames), size=int(rng.integers(1, 12)))]
        parts = []
        for f in order:
            if rng.random() < 0.7:
                parts.append(_garbage(rng))
            parts.append(f)
        stream = b"".join(parts)
        cuts = sorted(int(c) for c in rng.integers(0, len(stream) + 1, size=int(rng.integers(0, 6))))
        rx = MavCodec(255, 190)
        got, prev = [], 0
        for c in cuts + [len(stream)]:
            got += rx.decode_stream(stream[prev:c])
            prev = c
        got += rx.end_stream()
        assert _bufs(got) == order, trial
        assert rx.stream_pending_bytes == 0
        if stream != b"".join(order):
            assert rx.counters().dropped_total > 0


def test_a_false_start_delays_the_frame_behind_it_only_until_it_is_disproved(frames):
    rx = MavCodec(255, 190)
    # the fake header claims 10 + 255 + 2 bytes: the heartbeat behind it waits for them ...
    assert rx.decode_stream(b"\xfd\xff\x00" + frames[0]) == []
    assert rx.stream_pending_bytes <= MAX_FRAME
    # ... and comes out once enough bytes have arrived to disprove the fake (a bad CRC, or an id
    # nobody knows, whose CRC cannot be checked: either way it gives up only its first byte)
    got = rx.decode_stream(b"".join(frames[1:]) * 2)
    assert _bufs(got) == [frames[0]] + frames[1:] * 2
    dropped = rx.counters().dropped
    assert dropped["bad_crc"] + dropped["unknown_id"] == 1
    # at the end of a stream, end_stream gives up the unfinished candidate and finds what is behind it
    rx2 = MavCodec(255, 190)
    assert rx2.decode_stream(b"\xfd\xff\x00" + frames[1]) == []
    assert _bufs(rx2.end_stream()) == [frames[1]]
    assert rx2.stream_pending_bytes == 0 and rx2.counters().dropped["truncated"] >= 1


def test_a_new_connection_drops_the_old_partial_frame(frames):
    rx = MavCodec(255, 190)
    assert rx.decode_stream(frames[0] + frames[1][:9], connection=1) != []
    # the autopilot restarted: its new stream starts cleanly, the stale half frame must not eat it
    got = rx.decode_stream(b"".join(frames[2:]), connection=2)
    assert _bufs(got) == frames[2:]
    assert rx.counters().dropped["truncated"] >= 1
    # the same connection number keeps the partial frame
    rx2 = MavCodec(255, 190)
    assert rx2.decode_stream(frames[1][:9], connection=3) == []
    assert _bufs(rx2.decode_stream(frames[1][9:], connection=3)) == [frames[1]]


def test_signed_frames_split_anywhere_are_verified_and_decoded_once():
    signing = SigningConfig.from_passphrase("stream test")
    tx = MavCodec(1, 1, signing=signing)
    frames = [tx.encode(tx.mav.set_attitude_target_encode(i, 1, 1, 5, [1, 0, 0, 0], 0, 0.1, 0, 0.5)) for i in range(3)]
    stream = b"".join(frames)
    for k in range(len(stream) + 1):
        rx = MavCodec(1, 191, signing=signing)
        got = rx.decode_stream(stream[:k]) + rx.decode_stream(stream[k:])
        assert _bufs(got) == frames and all(m._signed for m in got)
    # unsigned targets are refused whole, and the frames after them still arrive
    plain = MavCodec(1, 1)
    bad = plain.encode(plain.mav.set_attitude_target_encode(9, 1, 1, 5, [1, 0, 0, 0], 0, 0, 0, 0.5))
    rx = MavCodec(1, 191, signing=signing)
    hb = plain.encode(plain.mav.heartbeat_encode(1, 3, 0, 0, 4))
    got = rx.decode_stream(bad + hb)
    assert [m.get_type() for m in got] == ["HEARTBEAT"]
    assert rx.counters().dropped["bad_signature"] == 1


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_any_split_of_frames_and_garbage_gives_exactly_the_frames(data):
    frames = _frames(MavCodec(1, 1))
    idx = data.draw(st.lists(st.integers(0, len(frames) - 1), min_size=0, max_size=8))
    parts, order = [], []
    for i in idx:
        if data.draw(st.booleans()):
            # garbage without a magic byte never looks like a frame; with one it must be disproved
            parts.append(data.draw(st.binary(max_size=30)))
        parts.append(frames[i])
        order.append(frames[i])
    stream = b"".join(parts)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=6)))
    rx = MavCodec(255, 190)
    got, prev = [], 0
    for c in cuts + [len(stream)]:
        got += rx.decode_stream(stream[prev:c])
        prev = c
    got += rx.end_stream()
    assert _bufs(got) == order


def test_hostile_corpus_as_one_stream_never_raises_and_holds_at_most_one_frame():
    rx = MavCodec(255, 190)
    for chunk in hostile_datagrams(11, 3000):
        rx.decode_stream(chunk)
        assert rx.stream_pending_bytes <= MAX_FRAME
    rx.end_stream()
    assert rx.stream_pending_bytes == 0 and rx.counters().dropped_total > 100
