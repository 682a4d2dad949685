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

Modules: the problem data and its conic layout are ``stage2_region_problem``, the numpy verification
``stage2_region_verifier``; this module keeps the cvxpy backends, the backend factory and the policy.
"""

from __future__ import annotations

import math
import time
import warnings

import cvxpy as cp
import numpy as np

from fcbridge.control.stage2.backends.clarabel_backend import RawStage2Solution
from fcbridge.control.stage2.policy import Stage2Result, VerifiedFallbackPolicy
from fcbridge.control.stage2.problems.region import (
    RegionStage2Problem,
)
from fcbridge.control.stage2.verifier import (
    RegionVerifier,
)

__all__ = [
    "CvxpyRegionStage2Solver",
    "RebuiltRegionStage2Solver",
    "RegionCompensationPolicy",
    "RegionStage2Solver",
    "make_region_stage2_solver",
]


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
        from fcbridge.control.stage2.backends.native_region import make_fast_region_solver

        return make_fast_region_solver(problem)
    if backend == "clarabel":
        from fcbridge.control.stage2.backends.clarabel_region import ClarabelRegionStage2Solver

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
