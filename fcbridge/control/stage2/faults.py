"""Solver fault injection for testing the stage-2 fallbacks: a wrapper that fails on purpose, seeded."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from fcbridge.control.stage2.solution import RawStage2Solution

__all__ = ["FAULT_KINDS", "FaultInjectingSolver", "InjectedSolverError"]

#: The one list of fault kinds; config.CompensationConfig validates compensation.fault_kinds against it.
FAULT_KINDS: tuple[str, ...] = ("exception", "timeout", "infeasible", "nan", "wrong")


class InjectedSolverError(RuntimeError):
    """A deliberate failure raised by FaultInjectingSolver."""


@dataclass
class _Counts:
    injected: int = 0


class FaultInjectingSolver:
    """Wraps a stage-2 solver; with probability `rate` per call it fails in one of `kinds`:

    exception (raises), timeout (sleeps `timeout_s`, then answers), infeasible (status only),
    nan (claims success with a NaN ΔK), wrong (claims a large τ for a destabilising ΔK inside the box).

    The wrapped solver is either kind of stage-2 backend: ``solve(H, G)`` (the frozen-time problem, H : (N, N), G : (N, m))
    or ``solve(J, L2)`` (the region problem, J : (N, N), L2 : (N, m)); only the shapes of the two arrays are used.
    """

    def __init__(
        self,
        inner,
        rate: float,
        kinds: tuple[str, ...],
        rng: np.random.Generator,
        *,
        delta: float,
        timeout_s: float = 0.01,
    ) -> None:
        if not (0.0 <= rate <= 1.0):
            raise ValueError(f"fault rate must be in [0, 1], got {rate}")
        bad = [k for k in kinds if k not in FAULT_KINDS]
        if bad or not kinds:
            raise ValueError(f"fault kinds must be a non-empty subset of {FAULT_KINDS}, got {kinds}")
        self._inner, self._rate, self._kinds, self._rng = inner, rate, tuple(kinds), rng
        self._delta, self._timeout_s = delta, timeout_s
        self.counts = _Counts()

    def solve(self, H: np.ndarray, G: np.ndarray, *rest: object) -> RawStage2Solution:
        """The inner solve, or with probability `rate` an injected fault; (H, G) may also be (J, L2), and ``rest``
        (a tracking backend's objective) is passed on unchanged."""
        if self._rng.random() >= self._rate:
            return self._inner.solve(H, G, *rest)
        self.counts.injected += 1
        kind = self._kinds[int(self._rng.integers(len(self._kinds)))]
        m, N = G.shape[1], H.shape[0]
        if kind == "exception":
            raise InjectedSolverError("injected solver exception")
        if kind == "timeout":
            t0 = time.perf_counter()
            time.sleep(self._timeout_s)
            raw = self._inner.solve(H, G, *rest)
            return RawStage2Solution(raw.status, raw.delta_k, raw.tau, time.perf_counter() - t0, raw.iterations)
        if kind == "infeasible":
            return RawStage2Solution("infeasible", np.zeros((m, N)), math.nan, 1e-4, 0)
        if kind == "nan":
            return RawStage2Solution("solved", np.full((m, N), np.nan), 1.0, 1e-4, 0)
        # wrong: negative gains of the full box size — inside the box, so only the LMI check catches it
        return RawStage2Solution("solved", -self._delta * np.ones((m, N)), 5.0, 1e-4, 0)
