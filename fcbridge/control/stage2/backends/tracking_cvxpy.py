"""The tracking problem (stage2.problems.tracking) in cvxpy's own atoms: the reference the direct backends match.

    minimise   ½ x_kᵀ Q_kk x_k + q_kᵀ x_k        (the tick's QuadraticObjective; τ and w carry no cost)
    s.t.       (J + L2ΔK)ᵀP + P(J + L2ΔK) + C(2T)⁻¹Cᵀ + τP ⪯ 0,   τ_floor ≤ τ ≤ τ_max        (sector LMI)
               √c ‖(K + ΔK − G)_i‖_{P⁻¹} + d̄ᵀ|((K + ΔK − G) D)_i| ≤ r_i                    (level-set rows)
               ‖K + ΔK‖₂ ≤ k_max,   |ΔK_ij| ≤ box

written with norm, abs and sigma_max, independent of the conic layout the direct backends build. Built once
(DPP): Hs, PL2, a factor F of Q_kk (FᵀF = Q_kk) and q_k are Parameters.
"""

from __future__ import annotations

import math
import time
import warnings

import cvxpy as cp
import numpy as np

from fcbridge.control.stage2.problems.tracking import QuadraticObjective, TrackingProblem
from fcbridge.control.stage2.solution import RawStage2Solution

__all__ = ["CvxpyTrackingSolver", "objective_factor", "valid_tracking_input"]


def valid_tracking_input(problem: TrackingProblem, J: object, L2: object, objective: object) -> bool:
    """J : (N, N), L2 : (N, m) finite arrays and a finite QuadraticObjective of the problem's size."""
    N, m, nv = problem.base.n_state, problem.base.n_inputs, problem.n_vars
    return (
        isinstance(J, np.ndarray)
        and isinstance(L2, np.ndarray)
        and J.shape == (N, N)
        and L2.shape == (N, m)
        and bool(np.isfinite(J).all())
        and bool(np.isfinite(L2).all())
        and isinstance(objective, QuadraticObjective)
        and objective.Q.shape == (nv, nv)
        and objective.q.shape == (nv,)
        and bool(np.isfinite(objective.Q).all())
        and bool(np.isfinite(objective.q).all())
    )


def objective_factor(objective: QuadraticObjective, nk: int) -> np.ndarray:
    """F : (nk, nk) with FᵀF = Q_kk (the ΔK block), from its eigen-decomposition (negative rounding clipped)."""
    w, V = np.linalg.eigh(objective.Q[:nk, :nk])
    return (V * np.sqrt(np.clip(w, 0.0, None))).T


class CvxpyTrackingSolver:
    """Reference backend: ``solve(J, L2, objective)`` → unverified RawStage2Solution, never raises."""

    def __init__(self, problem: TrackingProblem) -> None:
        base = problem.base
        reg = base.region
        m, N, n = base.n_inputs, base.n_state, base.n_dist
        nk = m * N
        self._pr = problem
        self._Hs = cp.Parameter((N, N), symmetric=True)
        self._PL2 = cp.Parameter((N, m))
        self._F = cp.Parameter((nk, nk))
        self._q = cp.Parameter(nk)
        self._x = cp.Variable(nk)
        self._tau = cp.Variable()
        dK = cp.reshape(self._x, (m, N), order="C")
        PdK = self._PL2 @ dK
        lmi = self._Hs + PdK + PdK.T + self._tau * reg.P
        Kt = base.K + dK
        cons = [
            0.5 * (lmi + lmi.T) << 0,
            cp.abs(self._x) <= problem.box,
            self._tau >= problem.tau_floor,
            self._tau <= base.tau_max,
            cp.sigma_max(Kt) <= base.k_solve,
        ]
        sc = math.sqrt(reg.level)
        for i in range(m):
            row = Kt[i, :] - reg.G[i]
            cons.append(sc * cp.norm(base.P_inv_root @ row) + reg.d_bar @ cp.abs(row[:n]) <= base.r_solve[i])
        cost = 0.5 * cp.sum_squares(self._F @ self._x) + self._q @ self._x
        self._prob = cp.Problem(cp.Minimize(cost), cons)
        self._zero = np.zeros((m, N))

    @property
    def problem(self) -> TrackingProblem:
        return self._pr

    def solve(self, J: np.ndarray, L2: np.ndarray, objective: QuadraticObjective) -> RawStage2Solution:
        """Solve at J : (N, N), L2 : (N, m) with this tick's objective; the answer is NOT verified."""
        pr = self._pr
        if not valid_tracking_input(pr, J, L2, objective):
            return RawStage2Solution("invalid_input", self._zero, math.nan, 0.0, 0)
        t0 = time.perf_counter()
        nk = pr.base.n_inputs * pr.base.n_state
        self._Hs.value, self._PL2.value = pr.base.sector_data(J, L2)
        self._F.value = objective_factor(objective, nk)
        self._q.value = objective.q[:nk]
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                self._prob.solve(solver="CLARABEL")
        except (cp.error.SolverError, ValueError, ArithmeticError) as exc:  # judged by the caller, never raised
            return RawStage2Solution(f"solver_error: {type(exc).__name__}", self._zero, math.nan, 0.0, 0)
        dt = time.perf_counter() - t0
        if self._x.value is None or self._tau.value is None:
            return RawStage2Solution(str(self._prob.status), self._zero, math.nan, dt, 0)
        status = {"optimal": "solved", "optimal_inaccurate": "almost_solved"}.get(str(self._prob.status), "failed")
        dk = np.array(self._x.value).reshape(pr.base.n_inputs, pr.base.n_state)
        return RawStage2Solution(status, dk, float(self._tau.value), dt, 0)
