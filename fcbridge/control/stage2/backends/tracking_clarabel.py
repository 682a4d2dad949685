"""The tracking problem (stage2.problems.tracking) as one Clarabel conic program built once, data updated in place.

Variables x = (vec_r ΔK, τ, vec_r w); minimise ½xᵀQx + qᵀx (the tick's QuadraticObjective) subject to
s = b − A x ∈ K, the rows in this order:

* R₊^(p+1): the tracking problem's linear rows (the region rows with the box at min(δ, trust), then τ ≥ τ_floor);
* m second-order cones Q^(N+1): s = z0 + Z x (the level-set rows);
* S₊^N, the Schur form of the sector LMI: s = svec(−(Hs + PL2 ΔK + ΔKᵀ(PL2)ᵀ + τP));
* S₊^(m+N), the spectral norm: s = svec([[k I_m, K + ΔK], [(K + ΔK)ᵀ, k I_N]]).

svec is Clarabel's scaled upper triangle (stage2 region Clarabel backend's ``svec_maps``). Per call only the
sector rows (b and the ΔK columns of A, from Hs and PL2) and the objective (the upper triangle of Q's ΔK block,
stored dense, and q) change: the sparsity pattern is fixed, so each call rewrites four numpy arrays and calls
``solver.update``.
"""

from __future__ import annotations

import math
import time

import clarabel
import numpy as np
import scipy.sparse as sp

from fcbridge.control.stage2.backends.clarabel_region import svec_maps
from fcbridge.control.stage2.backends.tracking_cvxpy import valid_tracking_input
from fcbridge.control.stage2.problems.tracking import QuadraticObjective, TrackingProblem
from fcbridge.control.stage2.solution import RawStage2Solution

__all__ = ["ClarabelTrackingSolver"]

_STATUS = {
    clarabel.SolverStatus.Solved: "solved",
    clarabel.SolverStatus.AlmostSolved: "almost_solved",
    clarabel.SolverStatus.PrimalInfeasible: "infeasible",
    clarabel.SolverStatus.AlmostPrimalInfeasible: "almost_infeasible",
    clarabel.SolverStatus.MaxIterations: "max_iterations",
    clarabel.SolverStatus.NumericalError: "numerical_error",
    clarabel.SolverStatus.InsufficientProgress: "insufficient_progress",
}


def _conic_rows(pr: TrackingProblem, sec_rows: tuple[np.ndarray, np.ndarray, np.ndarray]):
    """(A, b, sector slice, cones) of the fixed part of the program (module docstring), sector block zero."""
    base = pr.base
    m, N = base.n_inputs, base.n_state
    nk, nv = m * N, base.n_vars
    A_lin, b_lin = pr.linear_rows()
    F0, F = base.spectral_lmi()
    sr, sc, ss = sec_rows
    kr, kc, ks = svec_maps(m + N)
    p, d = A_lin.shape[0], N + 1
    sec = slice(p + m * d, p + m * d + sr.size)
    rows = sec.stop + kr.size
    A, b = np.zeros((rows, nv)), np.zeros(rows)
    A[:p], b[:p] = A_lin, b_lin
    for i, (Z, z0) in enumerate(base.cone_rows()):
        A[p + i * d : p + (i + 1) * d], b[p + i * d : p + (i + 1) * d] = -Z, z0
    A[sec, nk] = ss * base.region.P[sr, sc]  # τ column: svec(P)
    A[sec.stop :] = -(F[:, kr, kc] * ks).T
    b[sec.stop :] = ks * F0[kr, kc]
    cones = (
        [clarabel.NonnegativeConeT(p)]
        + [clarabel.SecondOrderConeT(d) for _ in range(m)]
        + [clarabel.PSDTriangleConeT(N), clarabel.PSDTriangleConeT(m + N)]
    )
    return A, b, sec, cones


class ClarabelTrackingSolver:
    """Persistent Clarabel solver for the tracking problem; ``solve(J, L2, objective)``. One instance per thread."""

    def __init__(self, problem: TrackingProblem) -> None:
        pr = self._pr = problem
        base = pr.base
        m, N = base.n_inputs, base.n_state
        nk, nv = m * N, base.n_vars
        self._sr, self._sc, self._ss = svec_maps(N)
        A, b, self._sec, cones = _conic_rows(pr, (self._sr, self._sc, self._ss))
        mask = A != 0.0
        mask[self._sec, :nk] = True  # the PL2-dependent block, stored whatever its values
        self._A, self._b, self._maskT = A, b, mask.T.copy()
        cols, rws = np.nonzero(self._maskT)
        indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=nv))])
        Acsc = sp.csc_matrix((A.T[self._maskT], rws.astype(np.int64), indptr.astype(np.int64)), shape=A.shape)
        # Q: the upper triangle of the ΔK block, column by column (Clarabel's CSC of an upper-triangular P)
        self._qr, self._qc = np.triu_indices(nk)
        order = np.lexsort((self._qr, self._qc))
        self._qr, self._qc = self._qr[order], self._qc[order]
        Pcsc = sp.csc_matrix(((self._qr == self._qc).astype(float), (self._qr, self._qc)), shape=(nv, nv))
        s = clarabel.DefaultSettings()
        s.verbose = False
        s.presolve_enable = False
        s.chordal_decomposition_enable = False
        s.input_sparse_dropzeros = False
        self._solver = clarabel.DefaultSolver(Pcsc, np.zeros(nv), Acsc, b.copy(), cones, s)
        if not self._solver.is_data_update_allowed():
            raise ValueError("Clarabel does not allow data updates with these settings")
        self._zero = np.zeros((m, N))
        self._zero.flags.writeable = False

    @property
    def problem(self) -> TrackingProblem:
        return self._pr

    def _fill(self, Hs: np.ndarray, PL2: np.ndarray) -> None:
        """Sector rows: b = svec(−Hs); A[:, ΔK_ij] = svec(g_i e_jᵀ + e_j g_iᵀ), g_i = PL2[:, i]."""
        m, N = self._pr.base.n_inputs, self._pr.base.n_state
        r, c, sc = self._sr, self._sc, self._ss
        self._b[self._sec] = -sc * Hs[r, c]
        j = np.arange(N)[:, None]
        for i in range(m):
            g = PL2[:, i]
            self._A[self._sec, i * N : (i + 1) * N] = (sc * (g[r] * (c == j) + (r == j) * g[c])).T

    def solve(self, J: np.ndarray, L2: np.ndarray, objective: QuadraticObjective) -> RawStage2Solution:
        """Solve at J : (N, N), L2 : (N, m) with this tick's objective; never raises, the answer is NOT verified."""
        t0 = time.perf_counter()
        pr = self._pr
        if not valid_tracking_input(pr, J, L2, objective):
            return RawStage2Solution("invalid_input", self._zero, math.nan, time.perf_counter() - t0, 0)
        self._fill(*pr.base.sector_data(J, L2))
        try:
            self._solver.update(
                P=np.ascontiguousarray(objective.Q[self._qr, self._qc]),
                q=np.ascontiguousarray(objective.q),
                A=self._A.T[self._maskT],
                b=self._b,
            )
            sol = self._solver.solve()
        except Exception:  # noqa: BLE001 - the Rust extension may raise anything; never propagate
            return RawStage2Solution("solver_error", self._zero, math.nan, time.perf_counter() - t0, 0)
        status = _STATUS.get(sol.status, "unknown")
        it = int(sol.iterations)
        if status not in ("solved", "almost_solved"):
            return RawStage2Solution(status, self._zero, math.nan, time.perf_counter() - t0, it)
        x = np.asarray(sol.x, dtype=float)
        nk = pr.base.n_inputs * pr.base.n_state
        dk = x[:nk].reshape(pr.base.n_inputs, pr.base.n_state).copy()
        tau = float(x[nk])
        if not (np.all(np.isfinite(dk)) and math.isfinite(tau)):
            return RawStage2Solution("numerical_error", self._zero, math.nan, time.perf_counter() - t0, it)
        dk.flags.writeable = False
        return RawStage2Solution(status, dk, tau, time.perf_counter() - t0, it)
