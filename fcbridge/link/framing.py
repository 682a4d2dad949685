"""A bytes-in/bytes-out MAVLink 2 codec for one endpoint: framing, signing, drop counters and the non-finite policy."""

# About 500 lines: datagram and byte-stream decoding share one drop-and-count policy and the
# signing state, which must not drift apart in two modules.

from __future__ import annotations

import enum
import hashlib
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

from fcbridge.link.constants import MSG_ID_SETUP_SIGNING, mavlink

__all__ = [
    "MAVLinkMessage",
    "DropReason",
    "WireValueError",
    "CodecCounters",
    "SigningConfig",
    "DEFAULT_NONFINITE_ALLOWED",
    "MavCodec",
    "MessageTarget",
    "message_target",
]

_log = logging.getLogger(__name__)

MAVLinkMessage = mavlink.MAVLink_message

_SIGNING_EPOCH_UNIX_S = 1420070400.0  # 2015-01-01, MAVLink 2 signing timestamps count 10 µs from it


class DropReason(str, enum.Enum):
    """Why an input frame (or a decoded value) was dropped."""

    BAD_PREFIX = "bad_prefix"
    BAD_CRC = "bad_crc"
    BAD_LENGTH = "bad_length"
    BAD_HEADER = "bad_header"
    TRUNCATED = "truncated"
    UNKNOWN_ID = "unknown_id"
    NON_FINITE = "non_finite"
    BAD_SIGNATURE = "bad_signature"
    INVALID_VALUE = "invalid_value"
    DECODE_ERROR = "decode_error"


class WireValueError(ValueError):
    """A frame decoded, but a field is outside its domain (non-finite, not a rotation, out of range)."""

    def __init__(self, msg_type: str, field: str, value: object, why: str = "invalid") -> None:
        super().__init__(f"{msg_type}.{field} {why}: {value!r}")
        self.msg_type = msg_type
        self.field = field
        self.value = value
        self.why = why


@dataclass(frozen=True, slots=True)
class CodecCounters:
    """A snapshot of one codec's traffic; ``dropped`` maps DropReason values to counts."""

    datagrams_received: int
    frames_received: int
    bytes_received: int
    frames_sent: int
    bytes_sent: int
    dropped: Mapping[str, int]

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())


@dataclass(frozen=True, slots=True)
class SigningConfig:
    """MAVLink 2 signing: a 32-byte key; unsigned frames of ``reject_unsigned_ids`` are refused.

    Defaults follow docs/design.md §6: SET_ATTITUDE_TARGET, COMMAND_LONG, COMMAND_INT, PARAM_SET and
    SETUP_SIGNING must be signed; HEARTBEAT and telemetry may come unsigned. A frame with a bad
    signature is treated as unsigned.
    """

    secret_key: bytes
    link_id: int = 0
    reject_unsigned_ids: frozenset[int] = frozenset(
        {
            mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
            mavlink.MAVLINK_MSG_ID_COMMAND_LONG,
            mavlink.MAVLINK_MSG_ID_COMMAND_INT,
            mavlink.MAVLINK_MSG_ID_PARAM_SET,
            MSG_ID_SETUP_SIGNING,
        }
    )

    def __post_init__(self) -> None:
        if not isinstance(self.secret_key, (bytes, bytearray)) or len(self.secret_key) != 32:
            raise ValueError("signing secret_key must be 32 bytes")
        if not 0 <= self.link_id <= 255:
            raise ValueError(f"signing link_id must be in [0, 255], got {self.link_id}")

    @staticmethod
    def from_passphrase(passphrase: str, link_id: int = 0) -> SigningConfig:
        """MAVProxy's key for a passphrase: sha256(passphrase)."""
        return SigningConfig(hashlib.sha256(passphrase.encode("utf-8")).digest(), link_id)

    @staticmethod
    def from_passphrase_file(path: str, link_id: int = 0) -> SigningConfig:
        """The key for the passphrase stored in a file (one line; surrounding whitespace ignored).

        Raises ValueError with the reason (missing, unreadable, empty) so the CLI can exit cleanly.
        """
        try:
            with open(path, encoding="utf-8") as fh:
                text = fh.read().strip()
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"cannot read signing passphrase file {path}: {exc}") from exc
        if not text:
            raise ValueError(f"signing passphrase file {path} is empty")
        return SigningConfig.from_passphrase(text, link_id)


# Fields where MAVLink gives NaN a meaning ("no change", "use default"): passed through the codec, to
# be validated by their consumer (command handlers, the parameter table). Every other float field of
# every message must be finite or the frame is dropped and counted.
DEFAULT_NONFINITE_ALLOWED: Mapping[str, frozenset[str]] = MappingProxyType(
    {
        "COMMAND_LONG": frozenset(f"param{i}" for i in range(1, 8)),
        "COMMAND_INT": frozenset({"param1", "param2", "param3", "param4", "z"}),
        "MISSION_ITEM": frozenset({"param1", "param2", "param3", "param4", "x", "y", "z"}),
        "MISSION_ITEM_INT": frozenset({"param1", "param2", "param3", "param4", "z"}),
        "PARAM_SET": frozenset({"param_value"}),
        "PARAM_VALUE": frozenset({"param_value"}),
    }
)

_BAD_DATA_REASONS: tuple[tuple[str, DropReason], ...] = (
    ("Bad prefix", DropReason.BAD_PREFIX),
    ("invalid MAVLink CRC", DropReason.BAD_CRC),
    ("invalid MAVLink message length", DropReason.BAD_LENGTH),
    ("invalid incompat_flags", DropReason.BAD_HEADER),
    ("Invalid signature", DropReason.BAD_SIGNATURE),
)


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


def _bad_data_reason(text: str) -> DropReason:
    for prefix, reason in _BAD_DATA_REASONS:
        if text.startswith(prefix):
            return reason
    return DropReason.DECODE_ERROR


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
        return int(max(0.0, self._wall_clock() - _SIGNING_EPOCH_UNIX_S) * 1e5)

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


@dataclass(frozen=True, slots=True)
class MessageTarget:
    """Where a message is addressed; 0 means broadcast for either id."""

    system_id: int
    component_id: int


def message_target(msg: MAVLinkMessage) -> MessageTarget | None:
    """The (target_system, target_component) of a message, or None if it has no target fields.

    Messages that carry only ``target_system`` (SET_MODE) are addressed to every component (0).
    """
    ts = getattr(msg, "target_system", None)
    if ts is None:
        return None
    return MessageTarget(int(ts), int(getattr(msg, "target_component", 0)))
