"""MAVLink FTP (FILE_TRANSFER_PROTOCOL, 110) for a component that serves no files: each request answered at once.

The payload starts with the FTP header (little-endian, 12 bytes)::

    seq u16 | session u8 | opcode u8 | size u8 | req_opcode u8 | burst_complete u8 | padding u8 | offset u32 | data

A reply carries seq + 1, the request's session, opcode ACK (128) or NAK (129) and the request's opcode in
req_opcode; a NAK's data is one error byte (size 1). Neither the simulated vehicle nor the daemon keeps files, so:
None (0), TerminateSession (1) and ResetSessions (2) are ACKed (there is nothing to close); a path that would be
read or listed is not found; a path that would be written is protected; a read or write on a session finds no
session; any other opcode is unknown. A ground station that tries MAVFTP first (MAVProxy does, for parameters)
then falls back to the parameter protocol at once instead of after its timeouts.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

from fcbridge.link.constants import mavlink

__all__ = ["FTP_PAYLOAD_LEN", "ftp_reply_payload", "ftp_reply_to_wire"]

FTP_PAYLOAD_LEN = 251
_HEADER = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, burst_complete, padding, offset

_OP_ACK, _OP_NAK = 128, 129
_ERR_INVALID_SESSION, _ERR_UNKNOWN_COMMAND, _ERR_FILE_PROTECTED, _ERR_FILE_NOT_FOUND = 4, 7, 9, 10
_ACKED = frozenset({0, 1, 2})  # None, TerminateSession, ResetSessions
_ON_A_SESSION = frozenset({5, 7, 15})  # ReadFile, WriteFile, BurstReadFile
_READ_PATH = frozenset({3, 4, 14, 16})  # ListDirectory, OpenFileRO, CalcFileCRC32, ListDirectoryWithTime
_WRITE_PATH = frozenset({6, 8, 9, 10, 11, 12, 13})  # Create/Remove file and directory, OpenFileWO, Truncate, Rename


def _error_for(opcode: int) -> int:
    if opcode in _ON_A_SESSION:
        return _ERR_INVALID_SESSION
    if opcode in _READ_PATH:
        return _ERR_FILE_NOT_FOUND
    if opcode in _WRITE_PATH:
        return _ERR_FILE_PROTECTED
    return _ERR_UNKNOWN_COMMAND


def ftp_reply_payload(request: Sequence[int]) -> bytes | None:
    """The reply's payload (FTP_PAYLOAD_LEN bytes) to one request payload, or None for a payload that is no
    request (an ACK or NAK, or shorter than the header)."""
    raw = bytes(request)
    if len(raw) < _HEADER.size:
        return None
    seq, session, opcode = _HEADER.unpack_from(raw)[:3]
    if opcode >= _OP_ACK:
        return None
    if opcode in _ACKED:
        head = _HEADER.pack((seq + 1) & 0xFFFF, session, _OP_ACK, 0, opcode, 0, 0, 0)
        return head.ljust(FTP_PAYLOAD_LEN, b"\0")
    head = _HEADER.pack((seq + 1) & 0xFFFF, session, _OP_NAK, 1, opcode, 0, 0, 0)
    return (head + bytes((_error_for(opcode),))).ljust(FTP_PAYLOAD_LEN, b"\0")


def ftp_reply_to_wire(
    msg: mavlink.MAVLink_file_transfer_protocol_message,
) -> mavlink.MAVLink_file_transfer_protocol_message | None:
    """The FILE_TRANSFER_PROTOCOL reply to ``msg``'s sender (see the module docstring), or None for no reply."""
    payload = ftp_reply_payload(msg.payload)
    if payload is None:
        return None
    return mavlink.MAVLink_file_transfer_protocol_message(
        int(msg.target_network), msg.get_srcSystem(), msg.get_srcComponent(), list(payload)
    )
