"""A saturation region built by hand around the sound design, for the stage-2 solver tests: independent of the
stage-1 region design, so the solvers are tested on a region whose numbers the test controls."""

from __future__ import annotations

import math

import numpy as np

from fcbridge.config import Config
from fcbridge.control.region.certificate import SaturationRegion
from fcbridge.gains import GainSet

__all__ = ["hand_region"]


def hand_region(config: Config, gains: GainSet, level_factor: float = 0.5) -> SaturationRegion:
    """The sound P and K, T = 0.3 I, G = 0.2 K, d̄ = 0.25 and c = level_factor × the largest level K's rows
    allow; k_max = 1.5 × 5."""
    K, P = gains.K, gains.P
    lim = config.limits
    r = np.array([math.radians(lim.roll_rate_max_deg_s), lim.load_factor_rate_max_per_s])
    G, T, d_bar = 0.2 * K, np.array([0.3, 0.3]), np.array([0.25, 0.25])
    KG = K - G
    norms = np.sqrt(np.einsum("ij,ji->i", KG, np.linalg.solve(P, KG.T)))
    c = level_factor * float(np.min(((r - np.abs(KG[:, :2]) @ d_bar) / norms) ** 2))
    return SaturationRegion(
        P=P,
        level=c,
        beta=0.0,
        T=T,
        G=G,
        rate_limits=r,
        value_rows=np.zeros((0, 4)),
        value_bounds=np.zeros(0),
        d_bar=d_bar,
        mu=math.inf,
        k_max=1.5 * 5.0,
    )
