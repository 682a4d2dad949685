"""The region stage-2 problem (stage2.problems.region) as a Clarabel conic program built once, data updated in place.

Variables x = (vec_r ΔK, τ, vec_r w) (RegionStage2Problem layout); minimise ½xᵀQx + qᵀx with
Q = 2ρ I on ΔK, q = −e_τ, subject to s = b − A x ∈ K, the rows in this order:

* R₊^p: the linear rows A_lin x ≤ b_lin (box, τ ≤ τ_max, ±(K + ΔK − G)_ij ≤ w_ij, w ≤ w_cap);
* m second-order cones Q^(N+1): s = z0 + Z x (z_0 = r_i − d̄ᵀw_i, z_1: = √c R(K − G + ΔK)_iᵀ);
* S₊^N, the Schur form of the sector LMI: s = svec(−(Hs + PL2 ΔK + ΔKᵀ(PL2)ᵀ + τP));
* S₊^(m+N), the spectral norm: s = svec([[k I_m, K + ΔK], [(K + ΔK)ᵀ, k I_N]]).

svec is Clarabel's scaled upper triangle, column by column, off-diagonal entries times √2 (the
layout of clarabel_backend). Only b's sector rows (svec(−Hs)) and A's sector-row entries in the ΔK
columns (from PL2) change per call; the sparsity pattern is fixed (the whole sector block is
stored, zeros included), so each call rewrites two numpy arrays and calls ``solver.update``.
"""

from __future__ import annotations

import math
import time
from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp

from fcbridge.control.stage2.backends.clarabel_backend import _STATUS_MAP
from fcbridge.control.stage2.problems.region import RegionStage2Problem
from fcbridge.control.stage2.solution import SOLUTION_STATUSES, RawStage2Solution

__all__ = ["ClarabelRegionStage2Solver", "svec_maps"]

_SQRT2 = math.sqrt(2.0)


def svec_maps(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, scale) of Clarabel's svec of an n×n matrix: entry t is scale[t]·X[rows[t], cols[t]]."""
    rows, cols = [], []
    for c in range(n):
        for r in range(c + 1):
            rows.append(r)
            cols.append(c)
    r_a, c_a = np.array(rows), np.array(cols)
    return r_a, c_a, np.where(r_a == c_a, 1.0, _SQRT2)


class ClarabelRegionStage2Solver:
    """Persistent Clarabel solver for the region problem (module docstring). One instance per thread.

    settings: overrides of clarabel.DefaultSettings (presolve and chordal decomposition stay off).
    """

    def __init__(self, problem: RegionStage2Problem, *, settings: dict[str, Any] | None = None) -> None:
        pr = problem
        self._pr = pr
        m, N = pr.n_inputs, pr.n_state
        nk, nv = m * N, pr.n_vars
        A_lin, b_lin = pr.linear_rows()
        cones = pr.cone_rows()
        F0, F = pr.spectral_lmi()
        self._sr, self._sc, self._ss = svec_maps(N)
        kr, kc, ks = svec_maps(m + N)
        n_sec, n_spec = len(self._sr), len(kr)
        p, d = A_lin.shape[0], N + 1
        self._sec = slice(p + m * d, p + m * d + n_sec)
        rows = p + m * d + n_sec + n_spec
        A = np.zeros((rows, nv))
        b = np.zeros(rows)
        A[:p], b[:p] = A_lin, b_lin
        for i, (Z, z0) in enumerate(cones):
            A[p + i * d : p + (i + 1) * d], b[p + i * d : p + (i + 1) * d] = -Z, z0
        A[self._sec, nk] = self._ss * pr.region.P[self._sr, self._sc]  # τ column: svec(P)
        spec = slice(self._sec.stop, rows)
        A[spec] = -(F[:, kr, kc] * ks).T
        b[spec] = ks * F0[kr, kc]
        mask = A != 0.0
        mask[self._sec, :nk] = True  # the PL2-dependent block, stored whatever its values
        self._A, self._b, self._maskT = A, b, mask.T.copy()
        self._fill(*pr.sector_data(-np.eye(N), np.eye(N, m)))
        cols, rws = np.nonzero(self._maskT)
        indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=nv))])
        Acsc = sp.csc_matrix((self._A.T[self._maskT], rws.astype(np.int64), indptr.astype(np.int64)), shape=(rows, nv))
        Q = (
            sp.csc_matrix(sp.diags(np.r_[np.full(nk, 2.0 * pr.rho), np.zeros(nv - nk)]))
            if pr.rho > 0
            else sp.csc_matrix((nv, nv))
        )
        q = np.zeros(nv)
        q[nk] = -1.0
        s = clarabel.DefaultSettings()
        s.verbose = False
        s.presolve_enable = False
        s.chordal_decomposition_enable = False
        s.input_sparse_dropzeros = False
        for key, value in (settings or {}).items():
            if key in ("presolve_enable", "chordal_decomposition_enable", "input_sparse_dropzeros") and value:
                raise ValueError(f"setting {key}={value!r} would forbid in-place data updates")
            if key.startswith("_") or not hasattr(s, key):
                raise ValueError(f"unknown Clarabel setting {key!r}")
            setattr(s, key, value)
        cone_list = (
            [clarabel.NonnegativeConeT(p)]
            + [clarabel.SecondOrderConeT(d) for _ in range(m)]
            + [clarabel.PSDTriangleConeT(N), clarabel.PSDTriangleConeT(m + N)]
        )
        self._solver = clarabel.DefaultSolver(Q, q, Acsc, self._b.copy(), cone_list, s)
        if not self._solver.is_data_update_allowed():
            raise ValueError("Clarabel does not allow data updates with these settings")
        self._zero = np.zeros((m, N))
        self._zero.flags.writeable = False

    @property
    def problem(self) -> RegionStage2Problem:
        return self._pr

    def _fill(self, Hs: np.ndarray, PL2: np.ndarray) -> None:
        """Sector rows: b = svec(−Hs); A[:, ΔK_ij] = svec(g_i e_jᵀ + e_j g_iᵀ), g_i = PL2[:, i]."""
        m, N = self._pr.n_inputs, self._pr.n_state
        r, c, sc = self._sr, self._sc, self._ss
        self._b[self._sec] = -sc * Hs[r, c]
        # entry (r, c) of g_i e_jᵀ + e_j g_iᵀ is g_i[r] δ_jc + δ_jr g_i[c]
        j = np.arange(N)[:, None]
        for i in range(m):
            g = PL2[:, i]
            self._A[self._sec, i * N : (i + 1) * N] = (sc * (g[r] * (c == j) + (r == j) * g[c])).T

    def solve(self, J: np.ndarray, L2: np.ndarray) -> RawStage2Solution:
        """Solve at J = J_K(x, u) : (N, N), L2 : (N, m); never raises, the answer is NOT verified."""
        t0 = time.perf_counter()
        if not self._pr.valid(J, L2):
            return RawStage2Solution("invalid_input", self._zero, math.nan, time.perf_counter() - t0, 0)
        self._fill(*self._pr.sector_data(J, L2))
        try:
            self._solver.update(A=self._A.T[self._maskT], b=self._b)
            sol = self._solver.solve()
        except Exception:  # noqa: BLE001 - the Rust extension may raise anything; never propagate
            return RawStage2Solution("solver_error", self._zero, math.nan, time.perf_counter() - t0, 0)
        status = _STATUS_MAP.get(sol.status, "unknown")
        it = int(sol.iterations)
        if status not in SOLUTION_STATUSES:
            return RawStage2Solution(status, self._zero, math.nan, time.perf_counter() - t0, it)
        x = np.asarray(sol.x, dtype=float)
        nk = self._pr.n_inputs * self._pr.n_state
        dk = x[:nk].reshape(self._pr.n_inputs, self._pr.n_state).copy()
        tau = float(x[nk])
        if not (np.all(np.isfinite(dk)) and math.isfinite(tau)):
            return RawStage2Solution("numerical_error", self._zero, math.nan, time.perf_counter() - t0, it)
        dk.flags.writeable = False
        return RawStage2Solution(status, dk, tau, time.perf_counter() - t0, it)
