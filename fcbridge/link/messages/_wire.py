"""Shared checks and conversions of the SI ⇄ wire translations (finite values, rounding, fixed-size text)."""

from __future__ import annotations

import math
from typing import Any

from fcbridge.link.drops import WireValueError
from fcbridge.link.framing import MAVLinkMessage

__all__ = ["need_finite", "round_clip", "finite_field", "wire_text"]


def need_finite(**values: float) -> None:
    """Raise ValueError naming the first keyword whose value is not a finite number (to-wire inputs)."""
    for name, v in values.items():
        if not (isinstance(v, (int, float)) and math.isfinite(v)):
            raise ValueError(f"{name} must be finite, got {v!r}")


def round_clip(x: float, lo: int, hi: int, what: str) -> int:
    """x rounded to an integer wire value and clipped to [lo, hi]; ValueError if x is not finite."""
    if not math.isfinite(x):
        raise ValueError(f"{what} must be finite, got {x!r}")
    v = int(round(x))
    # comparisons instead of max(lo, min(hi, v)): a telemetry set rounds 17 values per step
    return lo if v < lo else (hi if v > hi else v)


def finite_field(msg: MAVLinkMessage, field: str) -> float:
    """A float field of a decoded message; WireValueError if it is not finite."""
    v = float(getattr(msg, field))
    if not math.isfinite(v):
        raise WireValueError(msg.get_type(), field, v, "non-finite")
    return v


def wire_text(value: Any) -> str:
    """A fixed-size char[] field as text, NUL padding removed (pymavlink gives bytes or str)."""
    if isinstance(value, (bytes, bytearray)):
        return bytes(value).rstrip(b"\x00").decode("ascii", errors="replace")
    return str(value).rstrip("\x00")
