"""Tests for MavCodec.decode's frame-run fast path: the same messages, drop counters and pymavlink state as parse_char."""

from __future__ import annotations

import numpy as np
import pytest

from fcbridge.link.constants import mavlink
from fcbridge.link.framing import MavCodec, _frame_ends
from fcbridge.link.fuzz import hostile_datagrams
from fcbridge.link.signing import SigningConfig

_KEY = SigningConfig.from_passphrase("fast path").secret_key


class SlowPathCodec(MavCodec):
    """A codec that sends every datagram through parse_char, the path the fast one must match."""

    def _decode_frames(self, buf, ends, out):
        self._decode_parsed(buf, out)


class Clock:
    def __init__(self) -> None:
        self.t = 1.7e9

    def __call__(self) -> float:
        self.t += 0.001
        return self.t


def _snapshot(m) -> tuple:
    """Everything a decoded message carries, NaN-safe (repr), header included."""
    fields = sorted((k, repr(v)) for k, v in vars(m).items() if k != "_header")
    return (type(m).__name__, tuple(fields), tuple(sorted(vars(m._header).items())))


def _state(codec: MavCodec) -> tuple:
    mav, s = codec.mav, codec.mav.signing
    return (
        codec.counters(),
        mav.total_packets_received,
        mav.total_bytes_received,
        mav.total_receive_errors,
        s.timestamp,
        dict(s.stream_timestamps),
        (s.sig_count, s.badsig_count, s.goodsig_count, s.unsigned_count, s.reject_count),
    )


def _assert_same_decoding(datagrams, make_codec) -> int:
    """Decode each datagram with a fast and a slow codec; returns how many took the fast path."""
    fast, slow = make_codec(MavCodec), make_codec(SlowPathCodec)
    n_fast = 0
    for i, dg in enumerate(datagrams):
        n_fast += _frame_ends(bytearray(dg)) is not None
        got, want = fast.decode(dg), slow.decode(dg)
        assert [_snapshot(m) for m in got] == [_snapshot(m) for m in want], f"datagram {i}: {dg!r}"
        assert _state(fast) == _state(slow), f"datagram {i}: {dg!r}"
    return n_fast


def _heartbeat(codec: MavCodec) -> bytes:
    return codec.encode(codec.mav.heartbeat_encode(18, 8, 0, 0, 4))


def test_frame_ends_cut_a_run_of_frames_and_refuse_anything_else():
    tx = MavCodec(1, 1)
    f1 = _heartbeat(tx)
    f2 = tx.encode(tx.mav.attitude_encode(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
    v1 = bytes(tx.mav.heartbeat_encode(18, 8, 0, 0, 4).pack(tx.mav, force_mavlink1=True))
    assert _frame_ends(bytearray(f1 + f2 + v1)) == [len(f1), len(f1) + len(f2), len(f1) + len(f2) + len(v1)]
    assert _frame_ends(bytearray()) == []
    assert _frame_ends(bytearray(f1 + f2[:-1])) is None  # cut short
    assert _frame_ends(bytearray(f1 + b"\x00" + f2)) is None  # garbage between frames
    assert _frame_ends(bytearray(f1 + f2[:2])) is None  # a header too short to size
    signed = MavCodec(1, 1, signing=SigningConfig(_KEY))
    fs = _heartbeat(signed)
    assert _frame_ends(bytearray(fs + f1)) == [len(fs), len(fs) + len(f1)]
    assert len(fs) == len(f1) + mavlink.MAVLINK_SIGNATURE_BLOCK_LEN


def test_fast_path_matches_parse_char_on_valid_multi_frame_datagrams():
    tx = MavCodec(1, 1)
    m = tx.mav
    rng = np.random.default_rng(3)
    datagrams = []
    for k in range(200):
        t = 1000 + 10 * k
        frames = [
            tx.encode(m.attitude_encode(t, *(float(x) for x in rng.normal(0, 0.5, 6)))),
            tx.encode(m.global_position_int_encode(t, 473977420, 85455940, 500000, 100000, 2000, -30, 5, 9000)),
            tx.encode(m.scaled_imu_encode(t, 1, -2, -1000, 3, 4, 5, 0, 0, 0)),
            tx.encode(m.named_value_float_encode(t, b"NZ_TGT", float(rng.normal(1, 0.1)))),
            tx.encode(m.set_attitude_target_encode(t, 1, 1, 5, [1.0, 0.0, 0.0, 0.0], 0.0, 0.1, 0.0, 0.5)),
            tx.encode(m.statustext_encode(6, b"hello", 0, 0)),
            tx.encode(m.param_set_encode(1, 191, b"FCB_KP11", 2.5, 9)),
        ]
        n = int(rng.integers(1, len(frames) + 1))
        datagrams.append(b"".join(frames[:n]))
    n_fast = _assert_same_decoding(datagrams, lambda cls: cls(255, 190))
    assert n_fast == len(datagrams)
    fast = MavCodec(255, 190)
    assert sum(len(fast.decode(d)) for d in datagrams) == fast.counters().frames_received > 200


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_fast_path_matches_parse_char_on_the_hostile_corpus(seed):
    corpus = list(hostile_datagrams(seed, 1500))
    n_fast = _assert_same_decoding(corpus, lambda cls: cls(255, 190))
    # both paths are exercised: valid runs (some with bit flips and unknown ids) and garbage
    assert 0.3 * len(corpus) < n_fast < 0.95 * len(corpus)


def test_fast_path_matches_parse_char_on_frames_that_fail_inside_a_run():
    tx = MavCodec(1, 1)
    good = _heartbeat(tx)
    bad_crc = bytearray(_heartbeat(tx))
    bad_crc[-1] ^= 0xFF
    bad_flags = bytearray(_heartbeat(tx))
    bad_flags[2] = 0x02  # an incompat flag nobody knows
    unknown = bytearray(_heartbeat(tx))
    unknown[7:10] = (60000).to_bytes(3, "little")
    nan = tx.encode(tx.mav.attitude_encode(10, float("nan"), 0.0, 0.0, 0.0, 0.0, 0.0))
    v1 = bytes(tx.mav.heartbeat_encode(18, 8, 0, 0, 4).pack(tx.mav, force_mavlink1=True))
    parts = [good, bytes(bad_crc), bytes(bad_flags), bytes(unknown), nan, v1]
    rng = np.random.default_rng(5)
    datagrams = [b"".join(parts[int(i)] for i in rng.integers(0, len(parts), size=4)) for _ in range(100)]
    assert _assert_same_decoding(datagrams, lambda cls: cls(255, 190)) == len(datagrams)
    fast = MavCodec(255, 190)
    fast.decode(b"".join(parts))
    d = fast.counters().dropped
    assert (d["bad_crc"], d["bad_header"], d["unknown_id"], d["non_finite"]) == (1, 1, 1, 1)
    assert fast.counters().frames_received == 2


def test_fast_path_matches_parse_char_with_signing():
    clock = Clock()
    tx = MavCodec(1, 1, signing=SigningConfig(_KEY), wall_clock=clock)
    other_key = MavCodec(1, 1, signing=SigningConfig(bytes(32)), wall_clock=clock)
    plain = MavCodec(1, 1)
    rng = np.random.default_rng(11)
    sources = [
        lambda: _heartbeat(tx),
        lambda: tx.encode(tx.mav.set_attitude_target_encode(5, 1, 1, 5, [1.0, 0, 0, 0], 0, 0.1, 0, 0.5)),
        lambda: other_key.encode(other_key.mav.set_attitude_target_encode(5, 1, 1, 5, [1.0, 0, 0, 0], 0, 0, 0, 0.5)),
        lambda: plain.encode(plain.mav.set_attitude_target_encode(5, 1, 1, 5, [1.0, 0, 0, 0], 0, 0, 0, 0.5)),
        lambda: _heartbeat(plain),
    ]
    datagrams, replay = [], []
    for _ in range(300):
        frames = [sources[int(i)]() for i in rng.integers(0, len(sources), size=int(rng.integers(1, 4)))]
        if replay and rng.random() < 0.2:
            frames.append(replay[int(rng.integers(len(replay)))])  # an old timestamp: refused
        replay.extend(frames)
        datagrams.append(b"".join(frames))
    n_fast = _assert_same_decoding(
        datagrams, lambda cls: cls(255, 190, signing=SigningConfig(_KEY), wall_clock=Clock())
    )
    assert n_fast == len(datagrams)
    fast = MavCodec(255, 190, signing=SigningConfig(_KEY), wall_clock=Clock())
    for d in datagrams:
        fast.decode(d)
    s = fast.mav.signing
    assert s.goodsig_count > 100 and s.badsig_count > 50 and s.reject_count > 50 and s.unsigned_count > 50
