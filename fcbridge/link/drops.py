"""The codec's drop-and-count policy: why input is dropped, the counters it is counted in, the non-finite policy.

``fcbridge.link.framing.MavCodec`` decodes datagrams and byte streams with one policy, the one stated here;
every name is also importable from ``fcbridge.link.framing``.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

__all__ = ["DropReason", "WireValueError", "CodecCounters", "DEFAULT_NONFINITE_ALLOWED"]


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


def _bad_data_reason(text: str) -> DropReason:
    """The DropReason for pymavlink's error text (by its prefix); decode_error for any other."""
    for prefix, reason in _BAD_DATA_REASONS:
        if text.startswith(prefix):
            return reason
    return DropReason.DECODE_ERROR
