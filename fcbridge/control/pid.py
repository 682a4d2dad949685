"""Discrete velocity-form MIMO PID  u̇ = Ki e + Kp ė + Kd ë  with command and command-rate limits.

Integrator / anti-windup policy: in velocity form the controller's only state is the command u
itself (u is the integral of u̇). Each tick u̇ is clipped to [u̇_min, u̇_max] and then
u_{k+1} = clip(u_k + dt·u̇, u_min, u_max). The stored u therefore never leaves its limits, so
there is nothing to wind up: when a channel saturates its state is held at the limit and it leaves
the limit as soon as u̇ changes sign. The per-tick flags say which limit was active.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fcbridge.arrays import all_finite

__all__ = ["CommandLimits", "PidStep", "pid_step"]


@dataclass(frozen=True, slots=True)
class CommandLimits:
    """u_min ≤ u ≤ u_max and u̇_min ≤ u̇ ≤ u̇_max, each (m,)."""

    u_min: np.ndarray
    u_max: np.ndarray
    rate_min: np.ndarray
    rate_max: np.ndarray

    def __post_init__(self) -> None:
        for name in ("u_min", "u_max", "rate_min", "rate_max"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.ndim != 1 or np.any(np.isnan(v)):
                raise ValueError(f"CommandLimits.{name} must be a 1-D array without NaN")
            object.__setattr__(self, name, v)
        if np.any(self.u_min > self.u_max) or np.any(self.rate_min > self.rate_max):
            raise ValueError("CommandLimits: each minimum must be ≤ its maximum")
        if not (self.u_min.shape == self.u_max.shape == self.rate_min.shape == self.rate_max.shape):
            raise ValueError("CommandLimits: all four arrays must have the same shape")

    @staticmethod
    def unlimited(m: int) -> CommandLimits:
        inf = np.full(m, np.inf)
        return CommandLimits(-inf, inf, -inf, inf)


@dataclass(frozen=True, slots=True)
class PidStep:
    """One tick of the velocity-form PID.

    u : (m,) command after the tick; u_dot : (m,) applied rate (after clipping);
    u_dot_raw : (m,) the law's rate before clipping; rate_limited / value_limited : (m,) bool.
    """

    u: np.ndarray
    u_dot: np.ndarray
    u_dot_raw: np.ndarray
    rate_limited: np.ndarray
    value_limited: np.ndarray

    @property
    def saturated(self) -> bool:
        """True when any limit was active this tick (the velocity-form model did not hold)."""
        return any(self.rate_limited.tolist()) or any(self.value_limited.tolist())


def pid_step(
    u: np.ndarray,
    e: np.ndarray,
    e_dot: np.ndarray,
    K: np.ndarray,
    limits: CommandLimits,
    dt_s: float,
    Kd: np.ndarray | None = None,
    e_ddot: np.ndarray | None = None,
) -> PidStep:
    """Advance the velocity-form PID by dt_s.

    u̇ = Ki e + Kp ė + Kd ë,  K = (Kp | Ki) : (m, 2n); u, u̇ : (m,); e, ė, ë : (n,).
    u̇ ← clip(u̇, u̇_min, u̇_max);  u ← clip(u + dt u̇, u_min, u_max).
    Raises ValueError on non-finite inputs (the caller decides the fallback).
    """
    if not (dt_s > 0.0 and math.isfinite(dt_s)):
        raise ValueError(f"dt_s must be finite and > 0, got {dt_s}")
    n = K.shape[1] // 2
    # u̇ = Kp ė + Ki e  (K ẽ with ẽ = (ė, e))
    with np.errstate(over="ignore", invalid="ignore"):  # overflow is caught just below
        u_dot_raw = K[:, :n] @ e_dot + K[:, n:] @ e
        if Kd is not None and e_ddot is not None:
            u_dot_raw = u_dot_raw + Kd @ e_ddot
    if not (all_finite(u_dot_raw) and all_finite(u)):
        raise ValueError("non-finite PID input")
    # ndarray.clip is what np.clip calls, without its dispatch (both arrays are fresh results here)
    u_dot = u_dot_raw.clip(limits.rate_min, limits.rate_max)
    rate_limited = u_dot != u_dot_raw
    u_free = u + dt_s * u_dot
    u_new = u_free.clip(limits.u_min, limits.u_max)
    value_limited = u_new != u_free
    # the rate actually realised when the value clipped
    u_dot = (u_new - u) / dt_s
    return PidStep(u=u_new, u_dot=u_dot, u_dot_raw=u_dot_raw, rate_limited=rate_limited, value_limited=value_limited)
