"""Checks on the small arrays of the control tick, in Python floats (a few numbers: cheaper than numpy's reductions)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["all_finite"]


def all_finite(a: np.ndarray) -> bool:
    """np.isfinite(a).all() for a small float array, on its floats (a fraction of the cost of the ufunc and reduction)."""
    return all(map(math.isfinite, a.ravel().tolist()))
