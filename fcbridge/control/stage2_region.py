"""Stage 2 inside the stage-1 saturation region: the per-tick ΔK problem, its cvxpy backends, verifier and policy.

With P, T, G, c, r, d̄, k_max fixed by stage 1 (a SaturationRegion), K : (m, N) the base gain,
J = J_K(x, u) : (N, N) and L2 = L2(x, u) : (N, m) at the current state (N = 2n, D = [I_n; 0])::

    maximise τ − ρ‖ΔK‖²_F   over ΔK : (m, N), τ
    s.t.  [[(J + L2ΔK)ᵀP + P(J + L2ΔK) + τP,  −P L2 + GᵀT], [·, −2T]] ⪯ 0          (sector LMI)
          √c ‖(K + ΔK − G)_i‖_{P⁻¹} + d̄ᵀ|((K + ΔK − G) D)_i| ≤ r_i,  i = 1..m     (SOCs)
          ‖K + ΔK‖₂ ≤ k_max,   |ΔK_ij| ≤ δ,   τ ≤ τ_max

Because −2T ≺ 0 is constant, the sector LMI is, by the Schur complement, exactly

    Hs + PL2 ΔK + ΔKᵀ (PL2)ᵀ + τP ⪯ 0,   Hs = JᵀP + PJ + C (2T)⁻¹ Cᵀ,   C = −P L2 + GᵀT,

the N×N form of today's stage 2 with H replaced by Hs. The conic backends (this module's cvxpy
ones, ``stage2_region_clarabel``, ``stage2_region_fast``) solve the same problem in the variables
x = (vec_r ΔK, τ, vec_r w), w : (m, n) with w_ij ≥ |(K + ΔK − G)_ij| for j < n (the |·| of the d̄
tightening, capped above so that the feasible set is bounded when some d̄_j = 0), and with r and
k_max tightened by a relative 1e-7 so that an answer meeting a solver's own tolerance still passes
the exact numpy verification (``check_region_gain``), which every answer must pass before it is
flown.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from fcbridge.control.certificate import certified_decay_rate_factored
from fcbridge.control.region import (
    SaturationRegion,
    inclusion_margins,
    sector_decay_rate,
)
from fcbridge.control.stage2 import Stage2Result, VerifiedFallbackPolicy
from fcbridge.control.stage2_clarabel import RawStage2Solution

__all__ = [
    "CONSTRAINT_TIGHTENING",
    "CvxpyRegionStage2Solver",
    "RebuiltRegionStage2Solver",
    "RegionCompensationPolicy",
    "RegionGainCheck",
    "RegionStage2Problem",
    "RegionStage2Solver",
    "RegionVerifier",
    "check_region_gain",
    "make_region_stage2_solver",
    "region_stage2_problem",
    "region_verified_rate",
]

#: Relative tightening of r and k_max inside the solvers (never in the verifier).
CONSTRAINT_TIGHTENING = 1e-7


@dataclass(frozen=True, slots=True)
class RegionStage2Problem:
    """The data of the per-tick problem that do not change from tick to tick.

    region: the stage-1 certificate; K : (m, N) base gain; delta: box δ; rho: ρ ≥ 0; tau_max: cap on τ;
    P_inv_root : (N, N) R with P⁻¹ = RᵀR (R = L⁻¹ for P = LLᵀ), so ‖a‖_{P⁻¹} = ‖R aᵀ‖;
    r_solve : (m,) and k_solve: the tightened r and k_max the solvers use;
    w_cap : (m, n) upper bound of the auxiliary w (|K − G|_ij + δ + 1: never active).
    """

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


@dataclass(frozen=True, slots=True)
class RegionGainCheck:
    """The numpy verdict on K + ΔK at one state.

    tau: sector rate of K + ΔK (−inf if not computable); margins : (m,) inclusion margins (≥ 0 needed);
    spectral_norm: ‖K + ΔK‖₂; in_box: |ΔK_ij| ≤ δ; ok: all of the last three hold.
    """

    tau: float
    margins: np.ndarray
    spectral_norm: float
    in_box: bool
    ok: bool


def check_region_gain(
    problem: RegionStage2Problem, J: np.ndarray, L2: np.ndarray, delta_k: np.ndarray
) -> RegionGainCheck:
    """Verify ΔK with fcbridge.control.region: sector rate of J + L2ΔK, inclusion rows of K + ΔK, ‖K + ΔK‖₂, box.

    The tolerances are rounding only: box δ(1 + 1e-9) + 1e-12, spectral norm k_max(1 + 1e-12);
    the inclusion margins must be ≥ 0 exactly.
    """
    reg = problem.region
    m, N = problem.n_inputs, problem.n_state
    bad = RegionGainCheck(float("-inf"), np.full(m, -np.inf), math.inf, False, False)
    dk = np.asarray(delta_k, dtype=float)
    if dk.shape != (m, N) or not np.all(np.isfinite(dk)):
        return bad
    in_box = bool(np.all(np.abs(dk) <= problem.delta * (1.0 + 1e-9) + 1e-12))
    Kt = problem.K + dk
    margins = inclusion_margins(Kt, reg)
    norm = float(np.linalg.norm(Kt, 2))
    tau = sector_decay_rate(J + L2 @ dk, L2, reg.P, reg.T, reg.G)
    ok = in_box and bool(np.all(margins >= 0.0)) and norm <= reg.k_max * (1.0 + 1e-12)
    return RegionGainCheck(tau, margins, norm, in_box, ok)


def region_verified_rate(problem: RegionStage2Problem, J: np.ndarray, L2: np.ndarray, delta_k: np.ndarray) -> float:
    """The certified sector rate of K + ΔK at this state, or −inf if ΔK fails the rows, the norm or the box.

    The verdict of ``check_region_gain`` (tests hold them equal), computed with the factor R of P⁻¹
    kept by the problem instead of refactoring P three times per call: the policy runs it every tick
    (through a RegionVerifier that keeps the per-problem constants).
    """
    return RegionVerifier(problem).rate(J, L2, delta_k)


class RegionVerifier:
    """``region_verified_rate`` for one problem, with its constants computed once: GᵀT, 2T, √c, the bounds.

    The problem is frozen, so the constants can never go stale; the arithmetic is that of the function,
    operation for operation (the same bits).
    """

    __slots__ = ("problem", "_GT", "_two_T", "_sqrt_c", "_box", "_k_bound", "_RT", "_n", "_shape")

    def __init__(self, problem: RegionStage2Problem) -> None:
        reg = problem.region
        self.problem = problem
        self._GT = reg.G.T * reg.T  # Gᵀ diag(T)
        self._two_T = 2.0 * reg.T
        self._sqrt_c = math.sqrt(reg.level)
        self._box = problem.delta * (1.0 + 1e-9) + 1e-12
        self._k_bound = reg.k_max * (1.0 + 1e-12)
        self._RT = problem.P_inv_root.T
        self._n = problem.n_dist
        self._shape = (problem.n_inputs, problem.n_state)

    def sector_terms(self, L2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(PL2, Q) with PL2 = P L2 : (N, m), Q = C(2T)⁻¹Cᵀ : (N, N), C = −PL2 + GᵀT: what a tick's solve and
        verifications share (Hs = JᵀP + PJ + Q), computed once per tick with the operations of sector_data."""
        PL2 = self.problem.region.P @ L2
        C = -PL2 + self._GT
        return PL2, (C / self._two_T) @ C.T

    def rate(self, J: np.ndarray, L2: np.ndarray, delta_k: np.ndarray, Q: np.ndarray | None = None) -> float:
        """J : (N, N), L2 : (N, m) at the current state, ΔK : (m, N); see region_verified_rate.

        Q : (N, N) the sector term of ``sector_terms(L2)`` if the caller has it (the same bits as computing it).
        """
        pr = self.problem
        reg = pr.region
        m = self._shape[0]
        dk = np.asarray(delta_k, dtype=float)
        # one test for the box and finiteness: a NaN fails every comparison
        if dk.shape != self._shape or not float(np.abs(dk).max()) <= self._box:
            return float("-inf")
        Kt = pr.K + dk
        KG = Kt - reg.G
        # inclusion_margins: r − √c ‖(K − G)_i‖_{P⁻¹} − d̄ᵀ|((K − G)D)_i|, ‖a‖_{P⁻¹} = ‖R aᵀ‖
        KR = KG @ self._RT
        used = self._sqrt_c * np.sqrt(np.einsum("ij,ij->i", KR, KR))
        if (reg.rate_limits - used - np.abs(KG[:, : self._n]) @ reg.d_bar < 0.0).any():
            return float("-inf")
        # ‖K + ΔK‖₂² = λ_max(Kt Ktᵀ), in closed form for m = 2
        KK = Kt @ Kt.T
        if m == 2:
            k00, k01, k11 = float(KK[0, 0]), float(KK[0, 1]), float(KK[1, 1])
            half_tr, half_diff = 0.5 * (k00 + k11), 0.5 * (k00 - k11)
            norm2 = half_tr + math.sqrt(half_diff * half_diff + k01 * k01)
        else:
            norm2 = float(np.linalg.eigvalsh(KK)[-1])
        if not math.sqrt(max(norm2, 0.0)) <= self._k_bound:
            return float("-inf")
        # sector_decay_rate: −λ_max(R (JtᵀP + PJt + C(2T)⁻¹Cᵀ) Rᵀ), C = −P L2 + GᵀT
        P = reg.P
        Jt = J + L2 @ dk
        if Q is None:
            Q = self.sector_terms(L2)[1]
        M = Jt.T @ P + P @ Jt + Q
        return certified_decay_rate_factored(0.5 * (M + M.T), pr.P_inv_root)


class RegionStage2Solver:
    """Protocol-like base of the region backends: (J, L2) in, an unverified RawStage2Solution out, never raises."""

    def solve(self, J: np.ndarray, L2: np.ndarray) -> RawStage2Solution:  # pragma: no cover - interface
        raise NotImplementedError


def _valid(problem: RegionStage2Problem, J: object, L2: object) -> bool:
    N, m = problem.n_state, problem.n_inputs
    return (
        isinstance(J, np.ndarray)
        and isinstance(L2, np.ndarray)
        and J.shape == (N, N)
        and L2.shape == (N, m)
        and bool(np.isfinite(J).all())
        and bool(np.isfinite(L2).all())
    )


def _cvxpy_program(pr: RegionStage2Problem, Hs, PL2) -> tuple[cp.Problem, cp.Variable, cp.Variable]:
    """The problem in cvxpy's own atoms (norm, abs, sigma_max): independent of the conic layout above.

    Hs, PL2: numpy arrays (rebuilt baseline) or cvxpy Parameters (DPP).
    """
    reg = pr.region
    m, N, n = pr.n_inputs, pr.n_state, pr.n_dist
    dK = cp.Variable((m, N))
    tau = cp.Variable()
    PdK = PL2 @ dK
    lmi = Hs + PdK + PdK.T + tau * reg.P
    Kt = pr.K + dK
    cons = [0.5 * (lmi + lmi.T) << 0, cp.abs(dK) <= pr.delta, tau <= pr.tau_max, cp.sigma_max(Kt) <= pr.k_solve]
    sc = math.sqrt(reg.level)
    for i in range(m):
        row = Kt[i, :] - reg.G[i]
        cons.append(sc * cp.norm(pr.P_inv_root @ row) + reg.d_bar @ cp.abs(row[:n]) <= pr.r_solve[i])
    prob = cp.Problem(cp.Maximize(tau - pr.rho * cp.sum_squares(dK)), cons)
    return prob, dK, tau


def _run_cvxpy(prob: cp.Problem, dK: cp.Variable, tau: cp.Variable, m: int, N: int, t0: float) -> RawStage2Solution:
    zero = np.zeros((m, N))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver="CLARABEL")
    except (cp.error.SolverError, ValueError, ArithmeticError) as exc:  # judged by the caller, never raised
        return RawStage2Solution(f"solver_error: {type(exc).__name__}", zero, math.nan, time.perf_counter() - t0, 0)
    dt = time.perf_counter() - t0
    if dK.value is None or tau.value is None:
        return RawStage2Solution(str(prob.status), zero, math.nan, dt, 0)
    status = {"optimal": "solved", "optimal_inaccurate": "almost_solved"}.get(str(prob.status), str(prob.status))
    return RawStage2Solution(status, np.array(dK.value), float(tau.value), dt, 0)


class CvxpyRegionStage2Solver(RegionStage2Solver):
    """The region problem as a DPP cvxpy Problem built once: Hs and PL2 are Parameters."""

    def __init__(self, problem: RegionStage2Problem) -> None:
        N, m = problem.n_state, problem.n_inputs
        self._pr = problem
        self._Hs = cp.Parameter((N, N), symmetric=True)
        self._PL2 = cp.Parameter((N, m))
        self._prob, self._dK, self._tau = _cvxpy_program(problem, self._Hs, self._PL2)

    def solve(self, J: np.ndarray, L2: np.ndarray) -> RawStage2Solution:
        pr = self._pr
        if not _valid(pr, J, L2):
            return RawStage2Solution("invalid_input", np.zeros((pr.n_inputs, pr.n_state)), math.nan, 0.0, 0)
        t0 = time.perf_counter()
        Hs, PL2 = pr.sector_data(J, L2)
        self._Hs.value, self._PL2.value = Hs, PL2
        return _run_cvxpy(self._prob, self._dK, self._tau, pr.n_inputs, pr.n_state, t0)


class RebuiltRegionStage2Solver(RegionStage2Solver):
    """The naive baseline: a fresh cvxpy Problem for every call (benchmarks and cross-checks)."""

    def __init__(self, problem: RegionStage2Problem) -> None:
        self._pr = problem

    def solve(self, J: np.ndarray, L2: np.ndarray) -> RawStage2Solution:
        pr = self._pr
        if not _valid(pr, J, L2):
            return RawStage2Solution("invalid_input", np.zeros((pr.n_inputs, pr.n_state)), math.nan, 0.0, 0)
        t0 = time.perf_counter()
        prob, dK, tau = _cvxpy_program(pr, *pr.sector_data(J, L2))
        return _run_cvxpy(prob, dK, tau, pr.n_inputs, pr.n_state, t0)


def make_region_stage2_solver(backend: str, problem: RegionStage2Problem) -> RegionStage2Solver:
    """The region backend named like compensation.backend: "fast" (compiled, falls back to Clarabel),
    "clarabel" (direct), "cvxpy" (DPP) or "rebuild"."""
    if backend == "fast":
        from fcbridge.control.stage2_region_fast import make_fast_region_solver

        return make_fast_region_solver(problem)
    if backend == "clarabel":
        from fcbridge.control.stage2_region_clarabel import ClarabelRegionStage2Solver

        return ClarabelRegionStage2Solver(problem)
    if backend == "cvxpy":
        return CvxpyRegionStage2Solver(problem)
    if backend == "rebuild":
        return RebuiltRegionStage2Solver(problem)
    raise ValueError(f"unknown stage-2 backend {backend!r}; expected clarabel, fast, cvxpy or rebuild")


class RegionCompensationPolicy(VerifiedFallbackPolicy):
    """Stage 2 inside the saturation region: solve, verify with fcbridge.control.region, fall back.

    Same call, fallbacks and counters as CompensationPolicy; Stage2Result.tau is the verified sector
    rate of K + ΔK (the rows, the norm and the box must hold as well, else the answer is rejected).
    ``solver`` is any object with ``solve(J, L2) -> RawStage2Solution`` (a FaultInjectingSolver too).
    """

    def __init__(
        self, solver, problem: RegionStage2Problem, tau_min: float = 1e-3, *, budget_s: float | None = None
    ) -> None:
        super().__init__(tau_min, budget_s)
        self._solver, self._pr = solver, problem
        self._verifier = RegionVerifier(problem)
        # a backend for this very problem that takes the tick's shared sector terms (fast) is called without
        # checking (J, L2) again (step() has) and without recomputing them
        with_terms = getattr(solver, "solve_with_terms", None)
        self._solve_terms = with_terms if getattr(solver, "problem", None) is problem else None

    @property
    def problem(self) -> RegionStage2Problem:
        return self._pr

    def step(self, J: np.ndarray, L2: np.ndarray) -> Stage2Result:
        """One tick: J = J_K(x,u) : (N, N), L2 = L2(x,u) : (N, m)."""
        pr = self._pr
        zero = np.zeros((pr.n_inputs, pr.n_state))
        if not _valid(pr, J, L2):
            return Stage2Result("invalid_input", "zero_uncertified", zero, float("-inf"), math.nan, False, 0.0)
        verifier = self._verifier
        PL2, Q = verifier.sector_terms(L2)
        with_terms = self._solve_terms
        if with_terms is not None:
            solve = lambda: with_terms(J, L2, PL2, Q)  # noqa: E731
        else:
            solve = lambda: self._solver.solve(J, L2)  # noqa: E731
        return self._decide(solve, lambda dk: verifier.rate(J, L2, dk, Q), zero)
