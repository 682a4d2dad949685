"""The disturbance estimate as the controller flies it: d̂ held to the region's bound d̄ where the certificate
claims invariance under |d̂| ≤ d̄."""

from __future__ import annotations

import math

import numpy as np

from fcbridge.control.region.certificate import SaturationRegion

__all__ = ["clamp_bound", "clamp_disturbance"]


def clamp_disturbance(d_hat: np.ndarray, d_bar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The estimate's disturbance as the controller flies it, held to the bound: (d̂_c, clamped) : (n,), (n,).

    d̂_c,i = clip(d̂_i, −d̄_i, d̄_i), and d̂_c,i = 0 where d̂_i is not a number, so |d̂_c,i| ≤ d̄_i always;
    clamped_i: d̂_c,i ≠ d̂_i (d̂_c,i is d̂_i itself, bit for bit, where |d̂_i| ≤ d̄_i).
    """
    ok = np.abs(d_hat) <= d_bar  # False for NaN
    if all(ok.tolist()):  # nothing to clamp (the usual tick): skip the clip and nan_to_num
        return d_hat.copy(), ~ok
    return np.where(ok, d_hat, np.nan_to_num(np.clip(d_hat, -d_bar, d_bar), nan=0.0)), ~ok


def clamp_bound(region: SaturationRegion | None) -> np.ndarray | None:
    """The bound d̂ is clamped to : (n,), or None (no clamp).

    The region's d̄ where its two-channel ISS level 2μ_s‖d̄‖² ≤ c (the only case `certified` can hold), +∞ on a
    channel with d̄_i = 0: no disturbance is modelled there, `certified` needs d̂_i = 0 exactly, and a clamp to 0
    would replace the measured rate by the model's. None without a region or where the level exceeds c.
    """
    if region is None or not region.iss_split_inside:
        return None
    return np.where(region.d_bar > 0.0, region.d_bar, math.inf)
