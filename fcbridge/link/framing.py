"""A bytes-in/bytes-out MAVLink 2 codec for one endpoint: framing, signing, drop counters and the non-finite policy.

``MavCodec`` decodes datagrams (a fast path for a datagram that is exactly a run of frames, pymavlink's
``parse_char`` for anything else) and byte streams with one drop-and-count policy, stated in
``fcbridge.link.drops``; the signing key it is given is ``fcbridge.link.signing.SigningConfig``.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from types import MappingProxyType

from fcbridge.link.constants import mavlink
from fcbridge.link.drops import (
    _BAD_DATA_REASONS,
    DEFAULT_NONFINITE_ALLOWED,
    CodecCounters,
    DropReason,
    _bad_data_reason,
)
from fcbridge.link.signing import SIGNING_EPOCH_UNIX_S, SigningConfig

__all__ = ["MAVLinkMessage", "MavCodec"]

_log = logging.getLogger(__name__)

MAVLinkMessage = mavlink.MAVLink_message


def _next_magic(buf: bytearray, start: int) -> int:
    """Index of the next MAVLink 1 or 2 start byte at or after ``start``; len(buf) if none."""
    found = [
        j for j in (buf.find(mavlink.PROTOCOL_MARKER_V2, start), buf.find(mavlink.PROTOCOL_MARKER_V1, start)) if j >= 0
    ]
    return min(found) if found else len(buf)


_MAGIC_V1 = mavlink.PROTOCOL_MARKER_V1
_MAGIC_V2 = mavlink.PROTOCOL_MARKER_V2
_IFLAGS_UNKNOWN = 0xFF & ~mavlink.MAVLINK_IFLAG_SIGNED
# frame size = header + payload length (byte 1) + CRC, and the signature block if signed (MAVLink 2)
_FRAME_OVERHEAD_V1 = mavlink.HEADER_LEN_V1 + 2
_FRAME_OVERHEAD_V2 = mavlink.HEADER_LEN_V2 + 2


def _frame_ends(buf: bytearray) -> list[int] | None:
    """The end offset of each frame if ``buf`` is exactly a run of frames, else None.

    Frame sizes follow ``parse_char``: 8 + len (MAVLink 1), 12 + len (+ 13 when the signed flag is
    set) for MAVLink 2, whatever the other header bytes say. Reads only the first three bytes of
    each frame; None for a byte that is not a magic, or a last frame cut short.
    """
    n = len(buf)
    ends = []
    i = 0
    while i < n:
        if n - i < 3:
            return None
        magic = buf[i]
        if magic == _MAGIC_V2:
            size = _FRAME_OVERHEAD_V2 + buf[i + 1]
            if buf[i + 2] & mavlink.MAVLINK_IFLAG_SIGNED:
                size += mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
        elif magic == _MAGIC_V1:
            size = _FRAME_OVERHEAD_V1 + buf[i + 1]
        else:
            return None
        i += size
        if i > n:
            return None
        ends.append(i)
    return ends


class MavCodec:
    """MAVLink 2 encode/decode for one (system_id, component_id) endpoint; never raises on input.

    ``decode`` takes one datagram and returns the valid messages in it; everything else (bad
    prefix, bad CRC, truncated frames, unknown ids, non-finite floats, bad signatures) is dropped
    and counted by DropReason. ``decode_stream`` does the same for chunks of a byte stream (TCP,
    serial), keeping an unfinished frame for the next chunk. ``encode`` packs a message with this
    endpoint's ids and sequence.
    Use ``codec.mav.<name>_encode(...)`` (the generated dialect, no I/O) to build messages.
    """

    def __init__(
        self,
        system_id: int,
        component_id: int,
        *,
        signing: SigningConfig | None = None,
        nonfinite_allowed: Mapping[str, frozenset[str]] = DEFAULT_NONFINITE_ALLOWED,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        if not 1 <= system_id <= 255:
            raise ValueError(f"system_id must be in [1, 255], got {system_id}")
        if not 0 <= component_id <= 255:
            raise ValueError(f"component_id must be in [0, 255], got {component_id}")
        self._mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
        self._nonfinite_allowed = dict(nonfinite_allowed)
        self._wall_clock = wall_clock
        self._signing = signing
        self._float_fields: dict[type, tuple[tuple[str, bool], ...]] = {}
        self._dropped: dict[str, int] = {r.value: 0 for r in DropReason}
        self._datagrams_in = 0
        self._frames_in = 0
        self._bytes_in = 0
        self._frames_out = 0
        self._bytes_out = 0
        # decode_stream: the unfinished frame kept between chunks, and the connection it came from
        self._stream_buf = bytearray()
        self._stream_connection: int | None = None
        if signing is not None:
            s = self._mav.signing
            s.secret_key = bytes(signing.secret_key)
            s.link_id = signing.link_id
            s.sign_outgoing = True
            rejected = signing.reject_unsigned_ids
            s.allow_unsigned_callback = lambda _mav, msg_id: msg_id not in rejected
            s.timestamp = self._signing_timestamp_now()

    @property
    def system_id(self) -> int:
        return int(self._mav.srcSystem)

    @property
    def component_id(self) -> int:
        return int(self._mav.srcComponent)

    @property
    def mav(self) -> mavlink.MAVLink:
        """The generated dialect object: use only its ``*_encode`` factories (it has no file)."""
        return self._mav

    def _signing_timestamp_now(self) -> int:
        return int(max(0.0, self._wall_clock() - SIGNING_EPOCH_UNIX_S) * 1e5)

    def encode(self, msg: MAVLinkMessage) -> bytes:
        """Pack ``msg`` as one MAVLink 2 frame from this endpoint (sequence number advances)."""
        if self._signing is not None:
            # wall-clock based so a restarted peer does not reject our stale timestamps
            self._mav.signing.timestamp = max(self._mav.signing.timestamp, self._signing_timestamp_now())
        frame = bytes(msg.pack(self._mav))
        self._mav.seq = (self._mav.seq + 1) % 256
        self._frames_out += 1
        self._bytes_out += len(frame)
        return frame

    def count_drop(self, reason: DropReason, n: int = 1) -> None:
        """Count a drop decided by the owner (e.g. a WireValueError from a from-wire translation)."""
        self._dropped[reason.value] += n

    def counters(self) -> CodecCounters:
        return CodecCounters(
            datagrams_received=self._datagrams_in,
            frames_received=self._frames_in,
            bytes_received=self._bytes_in,
            frames_sent=self._frames_out,
            bytes_sent=self._bytes_out,
            dropped=MappingProxyType(dict(self._dropped)),
        )

    def _reset_parser(self) -> None:
        m = self._mav
        m.buf = bytearray()
        m.buf_index = 0
        m.expected_length = mavlink.HEADER_LEN_V1 + 2
        m.have_prefix_error = False

    def decode(self, datagram: bytes | bytearray | memoryview) -> list[MAVLinkMessage]:
        """All valid messages in one datagram, in order; bad input is dropped and counted.

        A datagram that is exactly a run of frames (each starting with a magic byte, the sizes in
        their headers adding up to its length) takes ``_decode_frames``; anything else takes
        ``_decode_parsed``, pymavlink's ``parse_char``. Both give the same messages and counters.
        """
        buf = bytearray(datagram)
        self._datagrams_in += 1
        self._bytes_in += len(buf)
        out: list[MAVLinkMessage] = []
        ends = _frame_ends(buf)
        if ends is None:
            self._decode_parsed(buf, out)
        else:
            self._decode_frames(buf, ends, out)
        return out

    def _decode_frames(self, buf: bytearray, ends: list[int], out: list[MAVLinkMessage]) -> None:
        """Decode a datagram already cut into frames: ``parse_char``'s per-frame rules without its
        byte-by-byte buffer bookkeeping (a fifth of the cost of a three-frame telemetry datagram).

        Per frame, as ``parse_char`` with robust parsing: a MAVLink 2 header with unknown
        incompat_flags is dropped whole (bad_header); ``MAVLink.decode`` raising MAVError drops the
        frame with the reason of its message; any other exception ends the datagram (decode_error).
        pymavlink's receive statistics advance as ``parse_char`` would advance them. A frame that
        fails is handled here rather than by re-running the datagram through ``parse_char``: the
        frames before it would be decoded twice, and ``MAVLink.decode`` moves the signing state
        (stream timestamps, counts), so a signed frame would be refused the second time.
        """
        mav = self._mav
        mav.total_bytes_received += len(buf)
        start = 0
        try:
            for end in ends:
                frame = buf[start:end]
                start = end
                if frame[0] == _MAGIC_V2 and frame[2] & _IFLAGS_UNKNOWN:
                    reason = DropReason.BAD_HEADER
                else:
                    try:
                        m = mav.decode(frame)
                    except mavlink.MAVError as exc:
                        reason = _bad_data_reason(str(exc.message))
                    else:
                        mav.total_packets_received += 1
                        self._accept(m, out)
                        continue
                # parse_char returns these as a BAD_DATA message: received, and a receive error
                mav.total_packets_received += 1
                mav.total_receive_errors += 1
                self._dropped[reason.value] += 1
        except Exception as exc:  # noqa: BLE001 - pymavlink raises assorted types on hostile input
            # parse_char lets these through: our slow path drops the rest of the datagram
            _log.debug("decode error: %s", exc)
            self._dropped[DropReason.DECODE_ERROR.value] += 1

    def _decode_parsed(self, data: bytes | bytearray, out: list[MAVLinkMessage]) -> None:
        """Decode any datagram with pymavlink's ``parse_char`` (garbage, cut frames, false starts)."""
        # A datagram is self-contained: never let a partial frame swallow the next datagram.
        self._reset_parser()
        mav = self._mav
        chunk: bytes | bytearray = data
        try:
            while True:
                m = mav.parse_char(chunk)
                chunk = b""
                if m is None:
                    break
                self._accept(m, out)
            if mav.buf_len() > 0:
                self._dropped[DropReason.TRUNCATED.value] += 1
        except Exception as exc:  # pymavlink raises assorted types on hostile input; never propagate
            _log.debug("decode error: %s", exc)
            self._dropped[DropReason.DECODE_ERROR.value] += 1
        finally:
            self._reset_parser()

    # -- byte streams (TCP, serial) ------------------------------------------------------------------
    def decode_stream(
        self, chunk: bytes | bytearray | memoryview, *, connection: int | None = None
    ) -> list[MAVLinkMessage]:
        """All valid messages completed by one chunk of a byte stream (TCP, serial), in order.

        Unlike ``decode``, a frame may be split across chunks: an unfinished frame at the end is kept
        for the next call (at most one frame, ≤ 280 bytes). Bytes that cannot start a frame are
        skipped (one bad_prefix per run, as ``decode`` counts them). A candidate frame that fails its
        CRC or header check, or whose id is unknown (its CRC cannot be checked), gives up only its
        first byte, so a valid frame behind a false start (garbage holding a magic byte) is still
        found; a frame with a good CRC but a bad signature is skipped whole. With ``connection``
        given, a change of it (a reconnect) first ends the previous stream (``end_stream``).
        """
        data = bytes(chunk)
        out: list[MAVLinkMessage] = []
        if connection is not None and connection != self._stream_connection:
            out += self.end_stream()
            self._stream_connection = connection
        self._datagrams_in += 1
        self._bytes_in += len(data)
        self._stream_buf += data
        self._scan_stream(out, final=False)
        return out

    def end_stream(self) -> list[MAVLinkMessage]:
        """Finish the stream (closed, or replaced by a new connection): the valid frames still held
        behind an unfinished candidate are returned; what is left is dropped as truncated."""
        out: list[MAVLinkMessage] = []
        self._scan_stream(out, final=True)
        return out

    @property
    def stream_pending_bytes(self) -> int:
        """Bytes ``decode_stream`` holds for an unfinished frame."""
        return len(self._stream_buf)

    def _scan_stream(self, out: list[MAVLinkMessage], *, final: bool) -> None:
        buf = self._stream_buf
        n = len(buf)
        i = 0
        while i < n:
            magic = buf[i]
            if magic != mavlink.PROTOCOL_MARKER_V2 and magic != mavlink.PROTOCOL_MARKER_V1:
                i = _next_magic(buf, i)
                self._dropped[DropReason.BAD_PREFIX.value] += 1
                continue
            if n - i < 3:
                if final:
                    self._dropped[DropReason.TRUNCATED.value] += 1
                    i = n
                break
            if magic == mavlink.PROTOCOL_MARKER_V2:
                flags = buf[i + 2]
                if flags & ~mavlink.MAVLINK_IFLAG_SIGNED:
                    self._dropped[DropReason.BAD_HEADER.value] += 1
                    i += 1
                    continue
                size = mavlink.HEADER_LEN_V2 + buf[i + 1] + 2
                if flags & mavlink.MAVLINK_IFLAG_SIGNED:
                    size += mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
            else:
                size = mavlink.HEADER_LEN_V1 + buf[i + 1] + 2
            if n - i < size:
                if not final:
                    break
                # the stream ended inside this candidate: it was a false start or a cut frame; look
                # for whole frames behind its first byte
                self._dropped[DropReason.TRUNCATED.value] += 1
                i += 1
                continue
            try:
                m = self._mav.decode(bytearray(buf[i : i + size]))
            except mavlink.MAVError as exc:
                reason = _bad_data_reason(str(getattr(exc, "message", exc)))
                self._dropped[reason.value] += 1
                # a bad signature comes after a good CRC: the framing is real, skip the whole frame
                i += size if reason is DropReason.BAD_SIGNATURE else 1
                continue
            except Exception as exc:  # noqa: BLE001 - pymavlink raises assorted types on hostile input
                _log.debug("stream decode error: %s", exc)
                self._dropped[DropReason.DECODE_ERROR.value] += 1
                i += 1
                continue
            if m.get_msgId() == mavlink.MAVLINK_MSG_ID_UNKNOWN:
                self._dropped[DropReason.UNKNOWN_ID.value] += 1
                i += 1
                continue
            self._accept(m, out)
            i += size
        del buf[:i]

    def _accept(self, m: MAVLinkMessage, out: list[MAVLinkMessage]) -> None:
        msg_id = m.get_msgId()
        if msg_id == mavlink.MAVLINK_MSG_ID_BAD_DATA:
            reason = str(getattr(m, "reason", ""))
            for prefix, r in _BAD_DATA_REASONS:
                if reason.startswith(prefix):
                    self._dropped[r.value] += 1
                    break
            else:
                self._dropped[DropReason.DECODE_ERROR.value] += 1
            return
        if msg_id == mavlink.MAVLINK_MSG_ID_UNKNOWN:
            self._dropped[DropReason.UNKNOWN_ID.value] += 1
            return
        if not self._all_finite(m):
            self._dropped[DropReason.NON_FINITE.value] += 1
            return
        self._frames_in += 1
        out.append(m)

    def _all_finite(self, m: MAVLinkMessage) -> bool:
        cls = type(m)
        fields = self._float_fields.get(cls)
        if fields is None:
            allowed = self._nonfinite_allowed.get(m.get_type(), frozenset())
            # array_lengths follows the wire order (ordered_fieldnames), fieldtypes the XML order
            lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
            fields = tuple(
                (name, lengths.get(name, 0) > 0)
                for name, ftype in zip(cls.fieldnames, cls.fieldtypes)
                if ftype in ("float", "double") and name not in allowed
            )
            self._float_fields[cls] = fields
        for name, is_array in fields:
            v = getattr(m, name)
            if is_array:
                if not all(map(math.isfinite, v)):
                    return False
            elif not math.isfinite(v):
                return False
        return True
