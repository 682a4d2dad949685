"""The stage-2 problem inside the stage-1 saturation region: its data, and its conic layout.

With P, T, G, c, r, d̄, k_max fixed by stage 1 (a SaturationRegion), K : (m, N) the base gain,
J = J_K(x, u) : (N, N) and L2 = L2(x, u) : (N, m) at the current state (N = 2n, D = [I_n; 0])::

    maximise τ − ρ‖ΔK‖²_F   over ΔK : (m, N), τ
    s.t.  [[(J + L2ΔK)ᵀP + P(J + L2ΔK) + τP,  −P L2 + GᵀT], [·, −2T]] ⪯ 0          (sector LMI)
          √c ‖(K + ΔK − G)_i‖_{P⁻¹} + d̄ᵀ|((K + ΔK − G) D)_i| ≤ r_i,  i = 1..m     (SOCs)
          ‖K + ΔK‖₂ ≤ k_max,   |ΔK_ij| ≤ δ,   τ ≤ τ_max

Because −2T ≺ 0 is constant, the sector LMI is, by the Schur complement, exactly

    Hs + PL2 ΔK + ΔKᵀ (PL2)ᵀ + τP ⪯ 0,   Hs = JᵀP + PJ + C (2T)⁻¹ Cᵀ,   C = −P L2 + GᵀT,

the N×N form of the frozen-time problem with H replaced by Hs. The conic backends solve it in the variables
x = (vec_r ΔK, τ, vec_r w) : (mN + 1 + mn,), w : (m, n) with w_ij ≥ |(K + ΔK − G)_ij| for j < n (the |·| of
the d̄ tightening, capped above so that the feasible set is bounded when some d̄_j = 0): the linear rows
A x ≤ b (box, τ cap, the |·|, w cap), one second-order cone per input (the inclusion row) and the LMI of
‖K + ΔK‖₂ ≤ k_max. The solvers use r and k_max tightened by CONSTRAINT_TIGHTENING so that an answer meeting a
solver's own tolerance still passes the exact numpy verification (``stage2.verifier``), which never tightens
and which every answer must pass before it is flown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from fcbridge.control.region.certificate import SaturationRegion

__all__ = ["CONSTRAINT_TIGHTENING", "RegionStage2Problem", "region_stage2_problem"]

#: Relative tightening of r and k_max inside the solvers (never in the verifier).
CONSTRAINT_TIGHTENING = 1e-7


@dataclass(frozen=True, slots=True)
class RegionStage2Problem:
    """The data of the per-tick problem that do not change from tick to tick.

    region: the stage-1 certificate; K : (m, N) base gain; delta: box δ; rho: ρ ≥ 0; tau_max: cap on τ;
    P_inv_root : (N, N) R with P⁻¹ = RᵀR (R = L⁻¹ for P = LLᵀ), so ‖a‖_{P⁻¹} = ‖R aᵀ‖;
    r_solve : (m,) and k_solve: the tightened r and k_max the solvers use;
    w_cap : (m, n) upper bound of the auxiliary w (|K − G|_ij + δ + 1: never active).
    Its backends solve ``solve(J, L2)``.
    """

    kind: ClassVar[str] = "region"

    region: SaturationRegion
    K: np.ndarray
    delta: float
    rho: float
    tau_max: float
    P_inv_root: np.ndarray
    r_solve: np.ndarray
    k_solve: float
    w_cap: np.ndarray

    @property
    def n_state(self) -> int:
        """N = 2n."""
        return int(self.K.shape[1])

    @property
    def n_inputs(self) -> int:
        """m."""
        return int(self.K.shape[0])

    @property
    def n_dist(self) -> int:
        """n, the disturbance channels (columns of D)."""
        return int(self.region.d_bar.shape[0])

    @property
    def n_vars(self) -> int:
        """mN + 1 + mn: ΔK, τ, w."""
        return self.n_inputs * self.n_state + 1 + self.n_inputs * self.n_dist

    def valid(self, J: object, L2: object) -> bool:
        """J : (N, N) and L2 : (N, m), both finite arrays."""
        N, m = self.n_state, self.n_inputs
        return (
            isinstance(J, np.ndarray)
            and isinstance(L2, np.ndarray)
            and J.shape == (N, N)
            and L2.shape == (N, m)
            and bool(np.isfinite(J).all())
            and bool(np.isfinite(L2).all())
        )

    def sector_data(self, J: np.ndarray, L2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Hs, PL2): Hs = JᵀP + PJ + C(2T)⁻¹Cᵀ : (N, N), C = −PL2 + GᵀT; PL2 = P L2 : (N, m)."""
        P, T = self.region.P, self.region.T
        PL2 = P @ L2
        C = -PL2 + self.region.G.T * T  # Gᵀ diag(T)
        Hs = J.T @ P + P @ J + (C / (2.0 * T)) @ C.T
        return 0.5 * (Hs + Hs.T), PL2

    def linear_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, b) : ((p, n_vars), (p,)) with A x ≤ b: the box, τ ≤ τ_max, ±(K + ΔK − G)_ij ≤ w_ij, w ≤ w_cap.

        Row order: ΔK_a ≤ δ (mN), −ΔK_a ≤ δ (mN), τ ≤ τ_max, then for each (i, j < n):
        ΔK_ij − w_ij ≤ −(K − G)_ij, −ΔK_ij − w_ij ≤ (K − G)_ij, w_ij ≤ w_cap_ij.
        """
        m, N, n = self.n_inputs, self.n_state, self.n_dist
        nk, nv = m * N, self.n_vars
        KG = self.K - self.region.G
        A = np.zeros((2 * nk + 1 + 3 * m * n, nv))
        b = np.zeros(A.shape[0])
        A[:nk, :nk] = np.eye(nk)
        A[nk : 2 * nk, :nk] = -np.eye(nk)
        b[: 2 * nk] = self.delta
        A[2 * nk, nk] = 1.0
        b[2 * nk] = self.tau_max
        row = 2 * nk + 1
        for i in range(m):
            for j in range(n):
                a, w = i * N + j, nk + 1 + i * n + j
                A[row, a], A[row, w], b[row] = 1.0, -1.0, -KG[i, j]
                A[row + 1, a], A[row + 1, w], b[row + 1] = -1.0, -1.0, KG[i, j]
                A[row + 2, w], b[row + 2] = 1.0, self.w_cap[i, j]
                row += 3
        return A, b

    def cone_rows(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """One (Z, z0) per input i, Z : (N+1, n_vars), z = z0 + Z x in the second-order cone z_0 ≥ ‖z_1:‖:

        z_0 = r_i − d̄ᵀ w_i,   z_1: = √c R (K − G + ΔK)_iᵀ.
        """
        m, N, n = self.n_inputs, self.n_state, self.n_dist
        nk = m * N
        KG = self.K - self.region.G
        sc = math.sqrt(self.region.level)
        out = []
        for i in range(m):
            Z = np.zeros((N + 1, self.n_vars))
            z0 = np.zeros(N + 1)
            z0[0] = self.r_solve[i]
            Z[0, nk + 1 + i * n : nk + 1 + (i + 1) * n] = -self.region.d_bar
            z0[1:] = sc * self.P_inv_root @ KG[i]
            Z[1:, i * N : (i + 1) * N] = sc * self.P_inv_root
            out.append((Z, z0))
        return out

    def spectral_lmi(self) -> tuple[np.ndarray, np.ndarray]:
        """(F0, F) with F0 + Σ_k x_k F[k] ⪰ 0 ⇔ ‖K + ΔK‖₂ ≤ k_solve: [[k I_m, K + ΔK], [(K + ΔK)ᵀ, k I_N]].

        F0 : (m+N, m+N), F : (n_vars, m+N, m+N) (zero for τ and w).
        """
        m, N = self.n_inputs, self.n_state
        F0 = self.k_solve * np.eye(m + N)
        F0[:m, m:] = self.K
        F0[m:, :m] = self.K.T
        F = np.zeros((self.n_vars, m + N, m + N))
        for i in range(m):
            for j in range(N):
                F[i * N + j, i, m + j] = F[i * N + j, m + j, i] = 1.0
        return F0, F


def region_stage2_problem(
    region: SaturationRegion, K: np.ndarray, delta: float, rho: float, *, tau_max: float = 1e3
) -> RegionStage2Problem:
    """Validated problem data from a stage-1 region and the base gain K : (m, N)."""
    K = np.array(K, dtype=float)
    P = np.asarray(region.P, dtype=float)
    N = P.shape[0]
    if K.ndim != 2 or K.shape[1] != N or P.shape != (N, N):
        raise ValueError(f"K must be (m, {N}) for P of shape {P.shape}, got {K.shape}")
    m = K.shape[0]
    n = region.d_bar.shape[0]
    if region.G.shape != (m, N) or region.T.shape != (m,) or region.rate_limits.shape != (m,) or n > N:
        raise ValueError("region G (m, N), T (m,), rate_limits (m,) and d_bar (n ≤ N,) do not fit K")
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(P)) and np.all(region.T > 0)):
        raise ValueError("K and P must be finite and T positive")
    if not (math.isfinite(delta) and delta > 0 and math.isfinite(rho) and rho >= 0 and math.isfinite(tau_max)):
        raise ValueError(f"need δ > 0, ρ ≥ 0, finite τ_max; got {delta}, {rho}, {tau_max}")
    if not (math.isfinite(region.level) and region.level > 0 and math.isfinite(region.k_max) and region.k_max > 0):
        raise ValueError("region level c and k_max must be finite and > 0")
    try:
        L = np.linalg.cholesky(0.5 * (P + P.T))
    except np.linalg.LinAlgError:
        raise ValueError("P must be positive definite") from None
    R = np.linalg.solve(L, np.eye(N))
    r = np.asarray(region.rate_limits, dtype=float)
    w_cap = np.abs(K - region.G)[:, :n] + delta + 1.0
    return RegionStage2Problem(
        region,
        K,
        float(delta),
        float(rho),
        float(tau_max),
        R,
        r - CONSTRAINT_TIGHTENING * np.maximum(1.0, r),
        float(region.k_max) * (1.0 - CONSTRAINT_TIGHTENING),
        w_cap,
    )
