"""The frozen-time stage-2 problem (docs/design.md §4): P fixed from stage 1, the data of one tick from (J, L2).

At the current (x, u), with H = J_K(x,u)ᵀ P + P J_K(x,u) and G = P L2(x,u)::

    maximise τ − ρ‖ΔK‖²_F  s.t.  H + G ΔK + ΔKᵀ Gᵀ + τ P ⪯ 0,  |ΔK_ij| ≤ δ,  τ ≤ τ_max,
                                 ‖K + ΔK‖₂ ≤ k_max   (when the base gain K is given)

P : (N, N) symmetric positive definite, ΔK : (m, N). Its backends solve ``solve(H, G)``. The norm bound is the
stage-1 gain budget (design.k_max) that the region problem has too; it keeps the fallback problem's gains in the
same budget when stage 1 found no region. The solvers use k_max tightened by CONSTRAINT_TIGHTENING, the
verifier the exact bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from fcbridge.control.certificate import symmetric
from fcbridge.control.stage2.problems.region import CONSTRAINT_TIGHTENING

__all__ = ["FrozenTimeProblem", "frozen_time_problem"]


@dataclass(frozen=True, slots=True)
class FrozenTimeProblem:
    """The data of the frozen-time problem that do not change from tick to tick (see the module docstring).

    K : (m, N) base gain and k_max: the norm bound, both None for the problem without it.
    """

    kind: ClassVar[str] = "frozen_time"

    P: np.ndarray
    n_inputs: int
    delta: float
    rho: float
    tau_max: float
    K: np.ndarray | None = None
    k_max: float | None = None

    @property
    def k_solve(self) -> float | None:
        """k_max tightened for the solvers (None without the bound)."""
        return None if self.k_max is None else self.k_max * (1.0 - CONSTRAINT_TIGHTENING)

    @property
    def n_state(self) -> int:
        """N = 2n."""
        return int(self.P.shape[0])

    def valid(self, J: object, L2: object) -> bool:
        """J : (N, N) and L2 : (N, m), both finite arrays."""
        N, m = self.n_state, self.n_inputs
        return (
            isinstance(J, np.ndarray)
            and isinstance(L2, np.ndarray)
            and J.shape == (N, N)
            and L2.shape == (N, m)
            and bool(np.all(np.isfinite(J)))
            and bool(np.all(np.isfinite(L2)))
        )

    def tick_data(self, J: np.ndarray, L2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(H, G) = (sym(JᵀP + PJ), P L2) : ((N, N), (N, m)), what the backends solve."""
        P = self.P
        return symmetric(J.T @ P + P @ J), P @ L2


def frozen_time_problem(
    P: np.ndarray,
    n_inputs: int,
    delta: float,
    rho: float,
    *,
    tau_max: float = 1e3,
    K: np.ndarray | None = None,
    k_max: float | None = None,
) -> FrozenTimeProblem:
    """Validated problem data: P : (N, N) finite and square, m ≥ 1, δ > 0, ρ ≥ 0, finite τ_max (ValueError).

    With K : (m, N) and k_max > 0 the problem bounds ‖K + ΔK‖₂ by max(k_max, ‖K‖₂): ΔK never takes the gain
    beyond the budget, nor further beyond it than a base gain designed outside the budget already is.
    """
    P = np.array(P, dtype=float)
    if P.ndim != 2 or P.shape[0] != P.shape[1] or P.shape[0] < 1 or not np.all(np.isfinite(P)):
        raise ValueError(f"P must be a finite square (N, N) matrix, got shape {P.shape}")
    if isinstance(n_inputs, bool) or not isinstance(n_inputs, (int, np.integer)) or n_inputs < 1:
        raise ValueError(f"n_inputs must be an integer >= 1, got {n_inputs!r}")
    if not (math.isfinite(delta) and delta > 0 and math.isfinite(rho) and rho >= 0 and math.isfinite(tau_max)):
        raise ValueError(f"need δ > 0, ρ ≥ 0, finite τ_max; got {delta}, {rho}, {tau_max}")
    if (K is None) != (k_max is None):
        raise ValueError("give both K and k_max, or neither")
    if K is None:
        return FrozenTimeProblem(P, int(n_inputs), float(delta), float(rho), float(tau_max))
    K = np.array(K, dtype=float)
    if K.shape != (n_inputs, P.shape[0]) or not np.all(np.isfinite(K)):
        raise ValueError(f"K must be a finite ({n_inputs}, {P.shape[0]}) matrix, got shape {K.shape}")
    if not (math.isfinite(k_max) and k_max > 0):
        raise ValueError(f"k_max must be finite and > 0, got {k_max}")
    bound = max(float(k_max), float(np.linalg.norm(K, 2)))
    return FrozenTimeProblem(P, int(n_inputs), float(delta), float(rho), float(tau_max), K, bound)
