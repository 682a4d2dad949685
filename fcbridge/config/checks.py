"""Checks shared by the config sections: a plain finite number, and the declared bounds of a section's fields."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from fcbridge.validation import CONFIG_BOUNDS, need_in_range, need_int

__all__ = ["check_bounds", "is_plain_finite"]


def is_plain_finite(v: Any) -> bool:
    """A finite Python int or float (not a bool)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def check_bounds(section: Any, path: str) -> None:
    """Check every field of a section that has a declared bound (validation.CONFIG_BOUNDS)."""
    for f in dataclasses.fields(section):
        key = f"{path}.{f.name}"
        bound = CONFIG_BOUNDS.get(key)
        if bound is None:
            continue
        value = getattr(section, f.name)
        if value is None and "None" in str(f.type):  # an optional key left unset (its type is `X | None`)
            continue
        if f.type in ("int", int):
            need_int(key, value, bound)
        else:
            need_in_range(key, value, bound)
