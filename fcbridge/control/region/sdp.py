"""The region SDP of fcbridge.control.region.design as one DPP-compliant cvxpy problem, compiled once per shape."""

from __future__ import annotations

import warnings

import cvxpy as cp
import numpy as np

from fcbridge.control.primal_solve import solve_primal

__all__ = ["RegionProblem"]

_SOLVER = "CLARABEL"


class RegionProblem:
    """The SDP of fcbridge.control.region.design's docstring, DPP-compliant: every case-dependent datum is a cvxpy
    Parameter, so one compiled problem serves every design of the same shape (design._compiled) and a solve only
    maps new parameter values into the solver's data.

    Solved in the scaled form: ξ₀ on the unit level of X⁻¹ and the rows relaxed by t,
    [[1, ξ₀ᵀ], [ξ₀, X]] ⪰ 0, [[X, (Y − W)ᵢᵀ], [·, t ρᵢ²]] ⪰ 0, hⱼXhⱼᵀ ≤ t bⱼ², minimise t; by homogeneity this
    is the η-problem with X/t, but X stays of the size of ξ₀ξ₀ᵀ, so the solver's tolerance is not
    magnified by a large P (α = t^(−½)). The parameters: K, per vertex L1ᵥ, L2ᵥ and L2ᵥK (a product of two
    parameters is not DPP), the value rows as vec(hⱼᵀhⱼ) (hⱼXhⱼᵀ = ⟨hⱼᵀhⱼ, X⟩), bⱼ², ξ₀, β and ρ².
    """

    def __init__(self, N: int, m: int, vertices: int, rows: int, margin: float) -> None:
        self.beta = cp.Parameter(nonneg=True)
        self.rho2 = cp.Parameter(m, nonneg=True)
        self.K = cp.Parameter((m, N))
        self.L1 = [cp.Parameter((N, N)) for _ in range(vertices)]
        self.L2 = [cp.Parameter((N, m)) for _ in range(vertices)]
        self.L2K = [cp.Parameter((N, N)) for _ in range(vertices)]
        self.Hout = cp.Parameter((rows, N * N))
        self.b2 = cp.Parameter(rows, nonneg=True)
        self.xi0 = cp.Parameter((N, 1))
        self.X = cp.Variable((N, N), symmetric=True)
        self.W = cp.Variable((m, N))
        self.s = cp.Variable(m)
        self.t = cp.Variable(nonneg=True)
        X, W, S = self.X, self.W, cp.diag(self.s)
        Y = self.K @ X
        cons = [self.s >= margin]
        for L1, L2, L2K in zip(self.L1, self.L2, self.L2K):
            LKX = L2K @ X
            top = L1 @ X + X @ L1.T + LKX + LKX.T + self.beta * X
            off = -L2 @ S + W.T
            M = cp.bmat([[top, off], [off.T, -2 * S]])
            cons.append(0.5 * (M + M.T) << -margin * np.eye(N + m))
        for i in range(m):
            row = cp.reshape(Y[i, :] - W[i, :], (1, N), order="C")
            corner = cp.reshape(self.t * self.rho2[i], (1, 1), order="C")
            cons.append(cp.bmat([[X, row.T], [row, corner]]) >> 0)
        if rows:
            cons.append(self.Hout @ cp.vec(X, order="F") <= cp.multiply(self.t, self.b2))
        cons.append(cp.bmat([[np.ones((1, 1)), self.xi0.T], [self.xi0, X]]) >> 0)
        self.problem = cp.Problem(cp.Minimize(self.t), cons)
        self._fresh = True

    def set_case(self, K, blocks, H, b, xi0) -> None:
        """The design's data: K (m, N), blocks [(L1ᵥ, L2ᵥ)], value rows H (q, N), bounds b (q,), ξ₀ (N,)."""
        self.K.value = K
        for (L1, L2), p1, p2, pk in zip(blocks, self.L1, self.L2, self.L2K):
            p1.value, p2.value, pk.value = L1, L2, L2 @ K
        if H.shape[0]:
            self.Hout.value = np.stack([np.outer(h, h).ravel(order="F") for h in H])
            self.b2.value = np.asarray(b, dtype=float) ** 2
        self.xi0.value = np.asarray(xi0, dtype=float).reshape(-1, 1)
        self._fresh = True

    def solve(self, beta: float, rho: np.ndarray):
        """(X, W, s, t) for this β and row bounds ρ, or None when infeasible."""
        self.beta.value = beta
        self.rho2.value = np.asarray(rho, dtype=float) ** 2
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                # a case's first solve builds a new solver (its own equilibration), the later ones update it:
                # a design never depends on the cases solved before it in this process
                warm, self._fresh = not self._fresh, False
                sol = solve_primal(self.problem, _SOLVER, warm)
        except cp.error.SolverError:
            return None
        X = sol.value(self.X)
        if sol.status not in ("optimal", "optimal_inaccurate") or X is None:
            return None
        return np.array(X), np.array(sol.value(self.W)), np.array(sol.value(self.s)), float(sol.value(self.t))
