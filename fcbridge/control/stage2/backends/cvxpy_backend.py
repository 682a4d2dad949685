"""The stage-2 problems in cvxpy's own atoms (norm, abs, sigma_max, an LMI): the reference backend "cvxpy" (DPP,
built once with Parameters) and "rebuild" (a fresh Problem per call, the naive baseline of benchmarks and cross-checks).

Independent of the conic layouts the direct backends write by hand, so the tests hold those against these.
"""

from __future__ import annotations

import math
import time
import warnings

import cvxpy as cp
import numpy as np

from fcbridge.control.certificate import symmetric
from fcbridge.control.stage2.problems.region import RegionStage2Problem
from fcbridge.control.stage2.solution import RawStage2Solution

__all__ = ["CvxpyRegionStage2Solver", "CvxpyStage2Solver", "RebuiltRegionStage2Solver", "RebuiltStage2Solver"]


def _invalid(m: int, N: int, status: str = "invalid_input") -> RawStage2Solution:
    return RawStage2Solution(status=status, delta_k=np.zeros((m, N)), tau=math.nan, solve_time_s=0.0, iterations=0)


def _check(H: np.ndarray, G: np.ndarray, N: int, m: int) -> bool:
    return (
        isinstance(H, np.ndarray)
        and isinstance(G, np.ndarray)
        and H.shape == (N, N)
        and G.shape == (N, m)
        and bool(np.all(np.isfinite(H)))
        and bool(np.all(np.isfinite(G)))
    )


def _norm_rows(dK: cp.Variable, K: np.ndarray | None, k_max: float | None) -> list:
    """‖K + ΔK‖₂ ≤ k_max when the frozen-time problem has the bound, else nothing."""
    return [] if K is None or k_max is None else [cp.sigma_max(K + dK) <= k_max]


class CvxpyStage2Solver:
    """The frozen-time problem as a DPP cvxpy Problem: built once, H and G are Parameters.

    K, k_max: the norm bound ‖K + ΔK‖₂ ≤ k_max (the tightened one the problem gives the solvers), or None.
    """

    def __init__(
        self,
        P: np.ndarray,
        n_inputs: int,
        delta: float,
        rho: float,
        *,
        tau_max: float = 1e3,
        solver: str = "CLARABEL",
        K: np.ndarray | None = None,
        k_max: float | None = None,
    ) -> None:
        N = P.shape[0]
        self._N, self._m, self._solver = N, n_inputs, solver
        self._H = cp.Parameter((N, N), symmetric=True)
        self._G = cp.Parameter((N, n_inputs))
        self._dK = cp.Variable((n_inputs, N))
        self._tau = cp.Variable()
        GdK = self._G @ self._dK
        lmi = self._H + GdK + GdK.T + self._tau * P
        self._problem = cp.Problem(
            cp.Maximize(self._tau - rho * cp.sum_squares(self._dK)),
            [
                0.5 * (lmi + lmi.T) << 0,
                cp.abs(self._dK) <= delta,
                self._tau <= tau_max,
                *_norm_rows(self._dK, K, k_max),
            ],
        )

    def solve(self, H: np.ndarray, G: np.ndarray) -> RawStage2Solution:
        if not _check(H, G, self._N, self._m):
            return _invalid(self._m, self._N)
        self._H.value = symmetric(H)
        self._G.value = G
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                self._problem.solve(solver=self._solver)
        except (cp.error.SolverError, ValueError, ArithmeticError) as exc:  # judged below, never raised
            return RawStage2Solution(
                f"solver_error: {type(exc).__name__}",
                np.zeros((self._m, self._N)),
                math.nan,
                time.perf_counter() - t0,
                0,
            )
        dt = time.perf_counter() - t0
        if self._dK.value is None or self._tau.value is None:
            return RawStage2Solution(str(self._problem.status), np.zeros((self._m, self._N)), math.nan, dt, 0)
        status = "solved" if self._problem.status == "optimal" else str(self._problem.status)
        return RawStage2Solution(status, np.array(self._dK.value), float(self._tau.value), dt, 0)


class RebuiltStage2Solver:
    """The naive baseline: a fresh cvxpy Problem for every call (for benchmarks and cross-checks)."""

    def __init__(
        self,
        P: np.ndarray,
        n_inputs: int,
        delta: float,
        rho: float,
        *,
        tau_max: float = 1e3,
        K: np.ndarray | None = None,
        k_max: float | None = None,
    ) -> None:
        self._P, self._m, self._delta, self._rho, self._tau_max = P, n_inputs, delta, rho, tau_max
        self._K, self._k_max = K, k_max

    def solve(self, H: np.ndarray, G: np.ndarray) -> RawStage2Solution:
        N = self._P.shape[0]
        if not _check(H, G, N, self._m):
            return _invalid(self._m, N)
        t0 = time.perf_counter()
        dK = cp.Variable((self._m, N))
        tau = cp.Variable()
        lmi = symmetric(H) + G @ dK + (G @ dK).T + tau * self._P
        prob = cp.Problem(
            cp.Maximize(tau - self._rho * cp.sum_squares(dK)),
            [
                0.5 * (lmi + lmi.T) << 0,
                cp.abs(dK) <= self._delta,
                tau <= self._tau_max,
                *_norm_rows(dK, self._K, self._k_max),
            ],
        )
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                prob.solve(solver="CLARABEL")
        except (cp.error.SolverError, ValueError, ArithmeticError) as exc:
            return RawStage2Solution(
                f"solver_error: {type(exc).__name__}", np.zeros((self._m, N)), math.nan, time.perf_counter() - t0, 0
            )
        dt = time.perf_counter() - t0
        if dK.value is None or tau.value is None:
            return RawStage2Solution(str(prob.status), np.zeros((self._m, N)), math.nan, dt, 0)
        status = "solved" if prob.status == "optimal" else str(prob.status)
        return RawStage2Solution(status, np.array(dK.value), float(tau.value), dt, 0)


def _cvxpy_program(pr: RegionStage2Problem, Hs, PL2) -> tuple[cp.Problem, cp.Variable, cp.Variable]:
    """The region problem in cvxpy's own atoms.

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


class CvxpyRegionStage2Solver:
    """The region problem as a DPP cvxpy Problem built once: Hs and PL2 are Parameters."""

    def __init__(self, problem: RegionStage2Problem) -> None:
        N, m = problem.n_state, problem.n_inputs
        self._pr = problem
        self._Hs = cp.Parameter((N, N), symmetric=True)
        self._PL2 = cp.Parameter((N, m))
        self._prob, self._dK, self._tau = _cvxpy_program(problem, self._Hs, self._PL2)

    def solve(self, J: np.ndarray, L2: np.ndarray) -> RawStage2Solution:
        pr = self._pr
        if not pr.valid(J, L2):
            return RawStage2Solution("invalid_input", np.zeros((pr.n_inputs, pr.n_state)), math.nan, 0.0, 0)
        t0 = time.perf_counter()
        Hs, PL2 = pr.sector_data(J, L2)
        self._Hs.value, self._PL2.value = Hs, PL2
        return _run_cvxpy(self._prob, self._dK, self._tau, pr.n_inputs, pr.n_state, t0)


class RebuiltRegionStage2Solver:
    """The naive baseline: a fresh cvxpy Problem for every call (benchmarks and cross-checks)."""

    def __init__(self, problem: RegionStage2Problem) -> None:
        self._pr = problem

    def solve(self, J: np.ndarray, L2: np.ndarray) -> RawStage2Solution:
        pr = self._pr
        if not pr.valid(J, L2):
            return RawStage2Solution("invalid_input", np.zeros((pr.n_inputs, pr.n_state)), math.nan, 0.0, 0)
        t0 = time.perf_counter()
        prob, dK, tau = _cvxpy_program(pr, *pr.sector_data(J, L2))
        return _run_cvxpy(prob, dK, tau, pr.n_inputs, pr.n_state, t0)
