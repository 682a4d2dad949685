"""Tests for fcbridge.link.framing: decoding hostile input, drop counters, signing and addressing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcbridge.link.addressing import MessageTarget, message_target
from fcbridge.link.drops import DropReason
from fcbridge.link.framing import MavCodec
from fcbridge.link.messages.targets import attitude_target_to_wire
from fcbridge.link.signing import SigningConfig


def roundtrip(msg, src=(1, 191), dst=(1, 1)):
    tx, rx = MavCodec(*src), MavCodec(*dst)
    out = rx.decode(tx.encode(msg))
    assert len(out) == 1
    return out[0], rx


def test_decode_returns_every_frame_of_a_multi_frame_datagram():
    tx, rx = MavCodec(1, 191), MavCodec(1, 1)
    frames = b"".join(tx.encode(tx.mav.heartbeat_encode(18, 8, 0, 0, 4)) for _ in range(3))
    msgs = rx.decode(frames)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"] * 3
    assert [m.get_seq() for m in msgs] == [0, 1, 2]
    c = rx.counters()
    assert c.frames_received == 3 and c.dropped_total == 0 and c.datagrams_received == 1


def test_encode_uses_endpoint_ids_and_advances_sequence():
    tx = MavCodec(1, 191)
    m1, _ = roundtrip(tx.mav.heartbeat_encode(18, 8, 0, 0, 4))
    assert (m1.get_srcSystem(), m1.get_srcComponent()) == (1, 191)
    tx.encode(tx.mav.heartbeat_encode(18, 8, 0, 0, 4))
    f = tx.encode(tx.mav.heartbeat_encode(18, 8, 0, 0, 4))
    assert f[0] == 0xFD and f[4] == 1  # MAVLink 2 magic, seq 1
    assert tx.counters().frames_sent == 2


def test_bad_crc_is_dropped_and_counted():
    tx, rx = MavCodec(1, 191), MavCodec(1, 1)
    frame = bytearray(tx.encode(tx.mav.heartbeat_encode(18, 8, 0, 0, 4)))
    frame[-1] ^= 0xFF
    assert rx.decode(bytes(frame)) == []
    assert rx.counters().dropped[DropReason.BAD_CRC.value] == 1


def test_truncated_frame_is_dropped_and_does_not_poison_next_datagram():
    tx, rx = MavCodec(1, 191), MavCodec(1, 1)
    frame = tx.encode(tx.mav.heartbeat_encode(18, 8, 0, 0, 4))
    assert rx.decode(frame[:-4]) == []
    assert rx.counters().dropped[DropReason.TRUNCATED.value] == 1
    assert [m.get_type() for m in rx.decode(frame)] == ["HEARTBEAT"]


def test_unknown_message_id_is_dropped_and_counted():
    tx, rx = MavCodec(1, 191), MavCodec(1, 1)
    frame = bytearray(tx.encode(tx.mav.heartbeat_encode(18, 8, 0, 0, 4)))
    frame[7:10] = (60000).to_bytes(3, "little")  # no such message in the dialect
    assert rx.decode(bytes(frame)) == []
    assert rx.counters().dropped[DropReason.UNKNOWN_ID.value] == 1


def test_garbage_prefix_is_counted_and_following_frame_still_decodes():
    tx, rx = MavCodec(1, 191), MavCodec(1, 1)
    frame = tx.encode(tx.mav.heartbeat_encode(18, 8, 0, 0, 4))
    msgs = rx.decode(b"\x00\x01\x02garbage" + frame)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
    assert rx.counters().dropped[DropReason.BAD_PREFIX.value] == 1


def test_random_bytes_never_raise():
    rng = np.random.default_rng(7)
    rx = MavCodec(1, 1)
    for n in range(300):
        data = rng.integers(0, 256, size=int(rng.integers(0, 400)), dtype=np.uint8).tobytes()
        if n % 3 == 0:
            data = b"\xfd" + data  # start like a MAVLink 2 frame to reach the deeper parser paths
        rx.decode(data)
    assert rx.counters().datagrams_received == 300


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_float_field_is_dropped(bad):
    tx, rx = MavCodec(1, 191), MavCodec(1, 1)
    msg = attitude_target_to_wire(
        time_boot_ms=1,
        roll_rad=0.1,
        pitch_rad=0.0,
        yaw_rad=0.0,
        load_factor=1.0,
        flight_path_rad=0.0,
        airspeed_m_s=25.0,
    )
    msg.body_pitch_rate = bad
    assert rx.decode(tx.encode(msg)) == []
    msg.body_pitch_rate = 0.0
    msg.q = [1.0, 0.0, bad, 0.0]
    assert rx.decode(tx.encode(msg)) == []
    assert rx.counters().dropped[DropReason.NON_FINITE.value] == 2


def test_nan_allowed_where_mavlink_gives_it_a_meaning():
    tx, rx = MavCodec(255, 190), MavCodec(1, 1)
    msgs = rx.decode(tx.encode(tx.mav.command_long_encode(1, 1, 400, 0, 1, math.nan, 0, 0, 0, 0, 0)))
    assert len(msgs) == 1 and math.isnan(msgs[0].param2)
    msgs = rx.decode(tx.encode(tx.mav.param_set_encode(1, 1, b"X", math.nan, 9)))
    assert len(msgs) == 1 and math.isnan(msgs[0].param_value)


def test_signing_rejects_unsigned_control_messages_but_not_heartbeats():
    key = SigningConfig.from_passphrase("fcbridge")
    rx = MavCodec(1, 1, signing=key)
    plain = MavCodec(1, 191)
    signed = MavCodec(1, 191, signing=key)
    target = attitude_target_to_wire(
        time_boot_ms=1,
        roll_rad=0.1,
        pitch_rad=0.0,
        yaw_rad=0.0,
        load_factor=1.0,
        flight_path_rad=0.0,
        airspeed_m_s=25.0,
    )
    assert rx.decode(plain.encode(target)) == []
    assert rx.counters().dropped[DropReason.BAD_SIGNATURE.value] == 1
    assert len(rx.decode(plain.encode(plain.mav.heartbeat_encode(18, 8, 0, 0, 4)))) == 1
    got = rx.decode(signed.encode(target))
    assert len(got) == 1 and got[0].get_signed()


def test_signing_key_must_be_32_bytes():
    with pytest.raises(ValueError):
        SigningConfig(b"short")


def test_codec_rejects_bad_ids():
    with pytest.raises(ValueError):
        MavCodec(0, 1)
    with pytest.raises(ValueError):
        MavCodec(1, 256)


def test_message_target():
    c = MavCodec(255, 190)
    assert message_target(c.mav.heartbeat_encode(6, 8, 0, 0, 4)) is None
    assert message_target(c.mav.command_long_encode(1, 191, 400, 0, 1, 0, 0, 0, 0, 0, 0)) == MessageTarget(1, 191)
    assert message_target(c.mav.set_mode_encode(1, 1, 15)) == MessageTarget(1, 0)


def test_count_drop_for_owner_decided_rejections():
    c = MavCodec(1, 1)
    c.count_drop(DropReason.INVALID_VALUE)
    assert c.counters().dropped["invalid_value"] == 1 and c.counters().dropped_total == 1
