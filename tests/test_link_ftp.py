"""MAVFTP refusals (fcbridge.link.messages.ftp): the reply a component that serves no files gives each request."""

import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.link.messages.ftp import FTP_PAYLOAD_LEN, ftp_reply_payload, ftp_reply_to_wire

HEADER = struct.Struct("<HBBBBBBI")


def _request(opcode: int, seq: int = 41, session: int = 3, data: bytes = b"@PARAM/param.pck") -> list[int]:
    head = HEADER.pack(seq, session, opcode, len(data), 0, 0, 0, 0)
    return list((head + data).ljust(FTP_PAYLOAD_LEN, b"\0"))


@pytest.mark.parametrize(
    ("opcode", "error"),
    [(4, 10), (3, 10), (16, 10), (14, 10), (5, 4), (15, 4), (7, 4), (6, 9), (11, 9), (13, 9), (17, 7), (127, 7)],
)
def test_a_request_is_refused_with_the_error_of_its_kind(opcode, error):
    reply = ftp_reply_payload(_request(opcode))
    assert reply is not None and len(reply) == FTP_PAYLOAD_LEN
    seq, session, op, size, req_op, burst, _, offset = HEADER.unpack_from(reply)
    assert (seq, session, op, size, req_op, burst, offset) == (42, 3, 129, 1, opcode, 0, 0)
    assert reply[HEADER.size] == error and not any(reply[HEADER.size + 1 :])


@pytest.mark.parametrize("opcode", [0, 1, 2])
def test_none_and_closing_sessions_are_acked(opcode):
    reply = ftp_reply_payload(_request(opcode, seq=65535))
    seq, session, op, size, req_op = HEADER.unpack_from(reply)[:5]
    assert (seq, session, op, size, req_op) == (0, 3, 128, 0, opcode)  # seq wraps


@pytest.mark.parametrize("payload", [_request(128), _request(129), [], [4] * 11])
def test_a_reply_or_a_torn_header_gets_no_answer(payload):
    assert ftp_reply_payload(payload) is None


def test_any_payload_gets_a_well_formed_answer_or_none():
    rng = np.random.default_rng(3)
    for _ in range(2000):
        raw = rng.integers(0, 256, size=FTP_PAYLOAD_LEN).tolist()
        reply = ftp_reply_payload(raw)
        if raw[3] >= 128:  # byte 3: the opcode
            assert reply is None
        else:  # byte 5: req_opcode
            assert len(reply) == FTP_PAYLOAD_LEN and reply[5] == raw[3] and reply[3] in (128, 129)


def test_the_reply_goes_back_to_the_sender_and_survives_the_wire():
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    req = mavlink.MAVLink_file_transfer_protocol_message(0, 1, 191, _request(4))
    decoded = mavlink.MAVLink(None).decode(bytearray(req.pack(gcs)))
    reply = ftp_reply_to_wire(decoded)
    assert (reply.target_system, reply.target_component) == (255, 190)
    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    back = mavlink.MAVLink(None).decode(bytearray(reply.pack(vehicle)))
    assert HEADER.unpack_from(bytes(back.payload))[2] == 129 and back.payload[HEADER.size] == 10
