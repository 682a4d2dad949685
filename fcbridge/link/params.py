"""A pure MAVLink parameter table: definitions, current values, and the parameter-protocol handlers.

PARAM_VALUE and PARAM_SET carry every value in a float field. An integer travels in it one of two ways (the
MAVLink parameter protocol's MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_*):

- C cast (ArduPilot): the float whose value is the integer, param_value = (float)v;
- bytewise (PX4): the integer's four bytes in the float's place, memcpy(&param_value, &v, 4).

The autopilot's own parameters travel its way. For another component of its system ground stations differ:
MAVSDK encodes them as the system's autopilot does (by the HEARTBEAT of component 1), MAVProxy by C cast (its
parameter state is kept per component and learns the autopilot type only from component 1's HEARTBEAT).
"""

from __future__ import annotations

import enum
import math
import re
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

from fcbridge.link.constants import mavlink

__all__ = [
    "Int32Encoding",
    "int32_to_wire",
    "param_value_from_wire",
    "ParamType",
    "ParamDef",
    "Validator",
    "ParamChange",
    "ParamRejection",
    "ParamResult",
    "ParamTable",
    "PARAM_NAME_MAX_LEN",
]

PARAM_NAME_MAX_LEN = 16
_NAME_RE = re.compile(r"^[A-Za-z0-9_]{1,16}$")
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1
_F32 = struct.Struct("<f")
_I32 = struct.Struct("<i")
# the integer MAV_PARAM_TYPEs and the struct format of each as it sits in the low bytes of the 4-byte union
_INT_FORMATS = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<Bxxx",
    mavlink.MAV_PARAM_TYPE_INT8: "<bxxx",
    mavlink.MAV_PARAM_TYPE_UINT16: "<Hxx",
    mavlink.MAV_PARAM_TYPE_INT16: "<hxx",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I",
    mavlink.MAV_PARAM_TYPE_INT32: "<i",
}


class Int32Encoding(enum.Enum):
    """How an integer parameter travels in PARAM_VALUE/PARAM_SET's float (see the module docstring)."""

    C_CAST = "c_cast"
    BYTEWISE = "bytewise"


def int32_to_wire(value: int, encoding: Int32Encoding) -> float:
    """The param_value that carries the int32 ``value``."""
    if encoding is Int32Encoding.C_CAST:
        return float(value)
    return float(_F32.unpack(_I32.pack(int(value)))[0])


def param_value_from_wire(param_value: float, param_type: int, encoding: Int32Encoding) -> float:
    """The number a PARAM_VALUE/PARAM_SET carries: param_value itself for REAL32 or a C-cast integer, the
    integer in its bytes for a bytewise one (of the integer type ``param_type``; NaN if ``param_value`` is no
    float32, which no bytewise integer is). A bytewise integer whose bytes are a signalling NaN's comes back
    quieted, so as a different, out-of-range integer (|v| > 4·10⁶)."""
    fmt = _INT_FORMATS.get(int(param_type)) if encoding is Int32Encoding.BYTEWISE else None
    if fmt is None:
        return float(param_value)
    try:
        raw = _F32.pack(param_value)
    except (OverflowError, TypeError, struct.error):
        return math.nan
    return float(struct.unpack(fmt, raw)[0])


class ParamType(enum.IntEnum):
    """The MAV_PARAM_TYPE values this table supports."""

    INT32 = mavlink.MAV_PARAM_TYPE_INT32
    REAL32 = mavlink.MAV_PARAM_TYPE_REAL32


def _to_f32(x: float) -> float:
    return float(_F32.unpack(_F32.pack(x))[0])


@dataclass(frozen=True, slots=True)
class ParamDef:
    """One parameter: name (≤ 16 of [A-Za-z0-9_]), type, default, inclusive bounds, description."""

    name: str
    param_type: ParamType
    default: float
    min_value: float
    max_value: float
    description: str
    units: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _NAME_RE.match(self.name):
            raise ValueError(f"parameter name must be 1..16 of [A-Za-z0-9_], got {self.name!r}")
        if not isinstance(self.param_type, ParamType):
            object.__setattr__(self, "param_type", ParamType(self.param_type))
        for field in ("default", "min_value", "max_value"):
            v = getattr(self, field)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"parameter {self.name}: {field} must be finite, got {v!r}")
            if self.param_type is ParamType.INT32 and (v != int(v) or not _INT32_MIN <= v <= _INT32_MAX):
                raise ValueError(f"parameter {self.name}: INT32 {field} must be an int32, got {v!r}")
        if not self.min_value <= self.default <= self.max_value:
            raise ValueError(
                f"parameter {self.name}: need min <= default <= max, got {self.min_value}, {self.default}, {self.max_value}"
            )

    def refusal(self, value: float) -> str | None:
        """Why a finite request is not a value of this parameter (None: it is): an INT32 that is not an integer,
        or a value outside [min, max]. The float32 of either end, which the wire carries, counts as inside."""
        if self.param_type is ParamType.INT32 and value != int(value):
            return "not an integer"
        lo, hi = self.min_value, self.max_value
        if self.param_type is ParamType.REAL32:
            lo, hi = min(lo, _to_f32(lo)), max(hi, _to_f32(hi))
        # short enough for a STATUSTEXT with the name before it (the ground station knows what it sent)
        return None if lo <= value <= hi else f"not in [{self.min_value:g}, {self.max_value:g}]"

    def coerce(self, value: float) -> tuple[float, bool]:
        """The value this parameter would store for a finite request, and whether it was clamped."""
        clamped = min(self.max_value, max(self.min_value, value))
        if self.param_type is ParamType.INT32:
            stored = float(int(round(clamped)))
        else:
            stored = _to_f32(clamped)
        return stored, clamped != value


# validator(candidate value, current values of every parameter) -> None if acceptable, else a reason
Validator = Callable[[float, Mapping[str, float]], "str | None"]


@dataclass(frozen=True, slots=True)
class ParamChange:
    """A parameter whose stored value changed (``clamped``: the request was outside [min, max])."""

    name: str
    old_value: float
    new_value: float
    clamped: bool = False


@dataclass(frozen=True, slots=True)
class ParamRejection:
    """A refused request: unknown name, non-finite value, or a validator's reason."""

    name: str
    requested: float
    reason: str


@dataclass(frozen=True, slots=True)
class ParamResult:
    """What a handler produced: PARAM_VALUE messages to send, changes to apply, refusals to report."""

    messages: tuple[mavlink.MAVLink_param_value_message, ...] = ()
    changed: tuple[ParamChange, ...] = ()
    rejected: tuple[ParamRejection, ...] = ()


def _param_id_text(param_id: object) -> str | None:
    if isinstance(param_id, (bytes, bytearray)):
        try:
            return bytes(param_id).rstrip(b"\x00").decode("ascii")
        except UnicodeDecodeError:
            return None
    if isinstance(param_id, str):
        return param_id.rstrip("\x00")
    return None


class ParamTable:
    """Definitions in a fixed order (that order is ``param_index``) and their current values.

    The table never touches a socket. Each handler returns the PARAM_VALUE messages to send and
    the parameters that changed (so the owner can apply them). PARAM_SET is validated: non-finite
    values, values outside the parameter's own (ParamDef.refusal: outside [min, max], or an INT32 that
    is not an integer) and values an owner's validator calls unsafe are refused, and the reply carries the
    current value; otherwise the reply carries the value actually stored. ``clamp_to_range``: values
    outside [min, max] are clamped (and INT32s rounded) instead of refused, as the simulated vehicle does.
    INT32 values travel as ``int32_encoding`` says (C cast, as ArduPilot, unless the owner sets it otherwise):
    ``param_value_message`` encodes them and ``set_from_wire`` decodes a PARAM_SET's value (with
    ``either_int32_encoding``, also one in the other encoding where only that one is a value); ``set`` takes the
    number itself.
    """

    def __init__(
        self,
        definitions: Sequence[ParamDef],
        *,
        validators: Mapping[str, Validator] | None = None,
        values: Mapping[str, float] | None = None,
        clamp_to_range: bool = False,
        int32_encoding: Int32Encoding = Int32Encoding.C_CAST,
        either_int32_encoding: bool = False,
    ) -> None:
        defs = tuple(definitions)
        self.int32_encoding = Int32Encoding(int32_encoding)
        self.either_int32_encoding = bool(either_int32_encoding)
        if not defs:
            raise ValueError("a parameter table needs at least one definition")
        if len(defs) > 65535:
            raise ValueError("a parameter table holds at most 65535 parameters")
        self._defs = defs
        self._index = {d.name: i for i, d in enumerate(defs)}
        if len(self._index) != len(defs):
            raise ValueError("parameter names must be unique")
        self._validators = dict(validators or {})
        self._clamp = bool(clamp_to_range)
        unknown = set(self._validators) - set(self._index)
        if unknown:
            raise ValueError(f"validators for unknown parameters: {sorted(unknown)}")
        self._values = {d.name: d.coerce(d.default)[0] for d in defs}
        for name, v in (values or {}).items():
            d = self.definition(name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and d.min_value <= v <= d.max_value):
                raise ValueError(
                    f"parameter {name}: initial value must be finite in [{d.min_value}, {d.max_value}], got {v!r}"
                )
            self._values[name] = d.coerce(float(v))[0]
        for name, check in self._validators.items():
            reason = check(self._values[name], self.values())
            if reason is not None:
                raise ValueError(f"parameter {name}: initial value {self._values[name]} refused: {reason}")

    # -- queries

    @property
    def definitions(self) -> tuple[ParamDef, ...]:
        return self._defs

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(d.name for d in self._defs)

    def __len__(self) -> int:
        return len(self._defs)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def definition(self, name: str) -> ParamDef:
        try:
            return self._defs[self._index[name]]
        except KeyError:
            raise KeyError(f"unknown parameter {name!r}") from None

    def index(self, name: str) -> int:
        return self._index[name]

    def value(self, name: str) -> float:
        return self._values[name]

    def values(self) -> Mapping[str, float]:
        """A read-only snapshot of every current value."""
        return MappingProxyType(dict(self._values))

    def param_value_message(
        self, name: str, encoding: Int32Encoding | None = None
    ) -> mavlink.MAVLink_param_value_message:
        """PARAM_VALUE of name, an INT32 in ``encoding`` (default the table's)."""
        i = self._index[name]
        d = self._defs[i]
        v = self._values[name]
        enc = self.int32_encoding if encoding is None else encoding
        wire = int32_to_wire(int(v), enc) if d.param_type is ParamType.INT32 else float(v)
        return mavlink.MAVLink_param_value_message(d.name.encode("ascii"), wire, int(d.param_type), len(self._defs), i)

    # -- protocol handlers

    def request_list(self) -> ParamResult:
        """PARAM_REQUEST_LIST: every PARAM_VALUE, param_index 0..count−1, param_count = count."""
        return ParamResult(messages=tuple(self.param_value_message(d.name) for d in self._defs))

    def request_read(self, param_id: object, param_index: int) -> ParamResult:
        """PARAM_REQUEST_READ: by index, or by name when param_index is −1; unknown → no reply."""
        if param_index >= 0:
            if param_index >= len(self._defs):
                return ParamResult()
            return ParamResult(messages=(self.param_value_message(self._defs[param_index].name),))
        name = _param_id_text(param_id)
        if name is None or name not in self._index:
            return ParamResult()
        return ParamResult(messages=(self.param_value_message(name),))

    def set(self, param_id: object, value: float, reply_encoding: Int32Encoding | None = None) -> ParamResult:
        """PARAM_SET (also for local changes by the owner): validate, store, reply (an INT32 in
        ``reply_encoding``, default the table's).

        Unknown name: no change, no reply. Non-finite, outside the parameter's values (unless the table
        clamps) or refused by the validator: no change, the reply carries the current value. Otherwise the
        reply carries the value actually stored.
        """
        name = _param_id_text(param_id)
        try:
            requested = float(value)
        except (TypeError, ValueError):
            requested = math.nan
        if name is None or name not in self._index:
            return ParamResult(rejected=(ParamRejection(str(name), requested, "unknown parameter"),))
        d = self._defs[self._index[name]]
        if not math.isfinite(requested):
            return ParamResult(
                messages=(self.param_value_message(name, reply_encoding),),
                rejected=(ParamRejection(name, requested, "non-finite value"),),
            )
        outside = None if self._clamp else d.refusal(requested)
        if outside is not None:
            return ParamResult(
                messages=(self.param_value_message(name, reply_encoding),),
                rejected=(ParamRejection(name, requested, outside),),
            )
        stored, clamped = d.coerce(requested)
        check = self._validators.get(name)
        if check is not None:
            reason = check(stored, self.values())
            if reason is not None:
                return ParamResult(
                    messages=(self.param_value_message(name, reply_encoding),),
                    rejected=(ParamRejection(name, requested, reason),),
                )
        old = self._values[name]
        self._values[name] = stored
        changed = (ParamChange(name, old, stored, clamped),) if stored != old else ()
        return ParamResult(messages=(self.param_value_message(name, reply_encoding),), changed=changed)

    def set_from_wire(self, param_id: object, param_value: float) -> ParamResult:
        """PARAM_SET as it came: for an INT32 parameter (by its own type: a ground station's param_type is its
        guess) the value decoded by this table's ``int32_encoding``, then ``set``.

        With ``either_int32_encoding``, a value that is no value of the parameter in the table's encoding but is
        one in the other is taken in the other, and the reply goes in the sender's encoding, so that its
        check of the echo passes. Ground stations disagree on a companion of a PX4: MAVSDK sends its integers
        bytewise, MAVProxy (which knows the autopilot type per component) by C cast. For a small range such as
        [0, 3] the two never both fit (C cast 1.0 is 1065353216 bytewise, bytewise 1 is 1.4e-45 cast).
        """
        name = _param_id_text(param_id)
        if name is None or name not in self._index or self.definition(name).param_type is not ParamType.INT32:
            return self.set(param_id, param_value)
        own = self.int32_encoding
        value = param_value_from_wire(param_value, ParamType.INT32, own)
        d = self.definition(name)
        if self.either_int32_encoding and not (math.isfinite(value) and d.refusal(value) is None):
            other = Int32Encoding.BYTEWISE if own is Int32Encoding.C_CAST else Int32Encoding.C_CAST
            alt = param_value_from_wire(param_value, ParamType.INT32, other)
            if math.isfinite(alt) and d.refusal(alt) is None:
                return self.set(param_id, alt, reply_encoding=other)
        return self.set(param_id, value)

    def handle(self, msg: mavlink.MAVLink_message) -> ParamResult | None:
        """Dispatch a PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET; None for other messages.

        Addressing (target_system / target_component) is the owner's business, not checked here.
        """
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            return self.request_list()
        if kind == "PARAM_REQUEST_READ":
            return self.request_read(msg.param_id, int(msg.param_index))
        if kind == "PARAM_SET":
            return self.set_from_wire(msg.param_id, msg.param_value)
        return None
