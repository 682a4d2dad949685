"""Sound stage 2 (docs/design.md §4) as a Clarabel conic program built once and re-solved with data updated in place.

The problem solved at every call, for a fixed Lyapunov matrix ``P`` and the
current ``H``, ``G`` (N = 2n error-state size, m inputs)::

    maximise    τ − ρ‖ΔK‖_F²
    subject to  H + G ΔK + ΔKᵀ Gᵀ + τ P ⪯ 0        (N×N LMI)
                |ΔK_ij| ≤ δ                          (box)
                τ ≤ τ_max                            (safety cap)

with ``P : (N, N)`` symmetric positive definite, ``H : (N, N)`` symmetric,
``G : (N, m)``, ``ΔK : (m, N)``.  The problem is always feasible (ΔK = 0 and
τ → −∞ satisfy the LMI because P ≻ 0) and bounded (τ ≤ τ_max), so a healthy
solve always ends "solved".

Clarabel form: minimise ½ xᵀ P_c x + qᵀ x  s.t.  A x + s = b,  s ∈ K, with

* x = (vec_r(ΔK), τ), length m·N + 1, where vec_r is row-major:
  x[i·N + j] = ΔK_ij, x[m·N] = τ;
* P_c = 2ρ I on the ΔK block (zero on τ), q = (0, …, 0, −1);
* K = R₊^(2mN+1) × S₊^N (Clarabel's ``PSDTriangleConeT``);
* rows 0 … mN−1:        +ΔK_ij + s = δ     (ΔK_ij ≤ δ)
  rows mN … 2mN−1:      −ΔK_ij + s = δ     (−ΔK_ij ≤ δ)
  row 2mN:              +τ + s = τ_max
  rows 2mN+1 …:         svec(G ΔK + ΔKᵀ Gᵀ + τ P) + s = svec(−H),
  i.e. s = svec(−(H + G ΔK + ΔKᵀ Gᵀ + τ P)) ⪰ 0.

svec is Clarabel's scaled triangle vector: upper triangle, column by column,
(0,0), (0,1), (1,1), (0,2), (1,2), (2,2), …, entry (r, c) (r ≤ c) at index
c(c+1)/2 + r, off-diagonal entries multiplied by √2 (so that ⟨svec X, svec Y⟩
= tr XY).  This was checked against cvxpy and against λ_min of a test matrix.

Only the values of A (the G-dependent entries) and of b (the svec(−H) rows)
change between calls; the sparsity pattern of A is fixed at construction, so
each call writes two preallocated numpy arrays through precomputed index maps
and hands them to ``clarabel.DefaultSolver.update`` (presolve and chordal
decomposition must be off for that).
"""

from __future__ import annotations

import math
import time
from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp

from fcbridge.control.stage2.solution import SOLUTION_STATUSES, RawStage2Solution

__all__ = ["ClarabelStage2Solver"]


# Clarabel status → our status string.  The problem can never be truly
# infeasible or unbounded (see module docstring); those statuses mean bad data.
_STATUS_MAP: dict[Any, str] = {
    clarabel.SolverStatus.Solved: "solved",
    clarabel.SolverStatus.AlmostSolved: "almost_solved",
    clarabel.SolverStatus.PrimalInfeasible: "infeasible",
    clarabel.SolverStatus.AlmostPrimalInfeasible: "almost_infeasible",
    clarabel.SolverStatus.DualInfeasible: "unbounded",
    clarabel.SolverStatus.AlmostDualInfeasible: "almost_unbounded",
    clarabel.SolverStatus.MaxIterations: "max_iterations",
    clarabel.SolverStatus.MaxTime: "max_time",
    clarabel.SolverStatus.NumericalError: "numerical_error",
    clarabel.SolverStatus.InsufficientProgress: "insufficient_progress",
    clarabel.SolverStatus.CallbackTerminated: "callback_terminated",
    clarabel.SolverStatus.Unsolved: "unsolved",
}

# Settings that would make in-place data updates impossible.
_FORBIDDEN_SETTINGS = {"presolve_enable": False, "chordal_decomposition_enable": False, "input_sparse_dropzeros": False}

_SQRT2 = math.sqrt(2.0)


def _svec_index(r: int, c: int) -> int:
    """Index of entry (r, c), r ≤ c, in Clarabel's column-wise upper-triangle svec."""
    return c * (c + 1) // 2 + r


def _checked_inputs(P: np.ndarray, n_inputs: int, delta: float, rho: float, tau_max: float) -> np.ndarray:
    """P symmetrised after the checks of the class docstring (ValueError naming what is wrong)."""
    P = np.array(P, dtype=float, copy=True)
    if P.ndim != 2 or P.shape[0] != P.shape[1] or P.shape[0] < 1:
        raise ValueError(f"P must be a square (N, N) matrix, got shape {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError("P must be finite")
    p_scale = float(np.max(np.abs(P)))
    if np.max(np.abs(P - P.T)) > 1e-9 * max(p_scale, 1.0):
        raise ValueError("P must be symmetric")
    P = 0.5 * (P + P.T)
    try:
        np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        raise ValueError("P must be positive definite (Cholesky failed)") from None
    if isinstance(n_inputs, bool) or not isinstance(n_inputs, (int, np.integer)) or n_inputs < 1:
        raise ValueError(f"n_inputs must be an integer >= 1, got {n_inputs!r}")
    if not (math.isfinite(delta) and delta > 0.0):
        raise ValueError(f"delta must be finite and > 0, got {delta!r}")
    if not (math.isfinite(rho) and rho >= 0.0):
        raise ValueError(f"rho must be finite and >= 0, got {rho!r}")
    if not math.isfinite(tau_max):
        raise ValueError(f"tau_max must be finite, got {tau_max!r}")
    return P


def _svec_maps(N: int) -> tuple[np.ndarray, np.ndarray]:
    """(row, column) of each entry of Clarabel's scaled svec of an (N, N) symmetric matrix."""
    n_svec = N * (N + 1) // 2
    svec_r = np.empty(n_svec, dtype=np.intp)
    svec_c = np.empty(n_svec, dtype=np.intp)
    for c in range(N):
        for r in range(c + 1):
            t = _svec_index(r, c)
            svec_r[t], svec_c[t] = r, c
    return svec_r, svec_c


def _constraint_columns(
    P: np.ndarray,
    m: int,
    n_dk: int,
    n_box: int,
    n_svec: int,
    svec_r: np.ndarray,
    svec_c: np.ndarray,
    svec_scale: np.ndarray,
    norm_rows: int | None = None,
) -> tuple[list[int], list[int], list[float], list[int], list[int], list[float]]:
    """A in CSC (indptr, indices, data), built column by column so the position of every G-dependent value in
    A.data is known (g_pos), with its source in G (g_src, row-major G[r, i] → r·m + i) and factor (g_coef).

    Column (i, j) = ∂svec(GΔK + ΔKᵀGᵀ)/∂ΔK_ij = svec(g_i e_jᵀ + e_j g_iᵀ), g_i = G[:, i]: entry (r, j) is
    G[r, i] (·√2 off the diagonal) and entry (j, j) is 2 G[j, i]. The last column is τ: the cap row and svec(P).
    With the norm bound, its block starts at row norm_rows: column (i, j) has −√2 at entry (i, m + j) of
    svec([[k I_m, K + ΔK], [·, k I_N]]).
    """
    N = P.shape[0]
    indptr = [0]
    indices: list[int] = []
    data: list[float] = []
    g_pos: list[int] = []
    g_src: list[int] = []
    g_coef: list[float] = []
    for i in range(m):
        for j in range(N):
            k = i * N + j
            indices += [k, n_dk + k]
            data += [1.0, -1.0]
            psd = sorted((_svec_index(min(r, j), max(r, j)), r) for r in range(N))
            for t, r in psd:
                g_pos.append(len(data))
                g_src.append(r * m + i)
                g_coef.append(2.0 if r == j else _SQRT2)
                indices.append(n_box + t)
                data.append(0.0)
            if norm_rows is not None:
                indices.append(norm_rows + _svec_index(i, m + j))
                data.append(-_SQRT2)
            indptr.append(len(data))
    indices.append(2 * n_dk)
    data.append(1.0)
    for t in range(n_svec):
        indices.append(n_box + t)
        data.append(svec_scale[t] * P[svec_r[t], svec_c[t]])
    indptr.append(len(data))
    return indptr, indices, data, g_pos, g_src, g_coef


def _norm_block(K: np.ndarray | None, k_max: float | None, m: int, N: int) -> np.ndarray:
    """svec([[k I_m, K], [Kᵀ, k I_N]]), the constant of the norm bound's PSD rows (empty without the bound)."""
    if K is None or k_max is None:
        return np.zeros(0)
    F0 = k_max * np.eye(m + N)
    F0[:m, m:] = K
    F0[m:, :m] = np.asarray(K).T
    r, c = _svec_maps(m + N)
    return np.where(r == c, 1.0, _SQRT2) * F0[r, c]


class ClarabelStage2Solver:
    """Persistent Clarabel solver for the stage-2 SDP (see module docstring).

    Parameters
    ----------
    P : (N, N) ndarray
        Lyapunov matrix from stage 1; symmetric positive definite, finite.
    n_inputs : int
        m, the number of plant inputs (rows of ΔK).
    delta : float
        Box bound δ > 0 on every entry of ΔK.
    rho : float
        Regulariser ρ ≥ 0 on ‖ΔK‖_F².
    tau_max : float
        Finite cap on τ (keeps the problem bounded whatever H, G are).
    settings : dict, optional
        Overrides of ``clarabel.DefaultSettings`` attributes (e.g.
        ``{"tol_gap_rel": 1e-9, "max_iter": 50}``).  ``verbose`` defaults to
        False; presolve, chordal decomposition and zero-dropping must stay off.
    H_nominal, G_nominal : ndarray, optional
        Representative data, (N, N) and (N, m), used only to build the
        problem (Clarabel's equilibration scaling is computed once from it and
        kept across updates).  Default: H = −P, G = P·I_(N×m) (the first m columns of P).
    K, k_max : (m, N) ndarray and float, optional
        The norm bound ‖K + ΔK‖₂ ≤ k_max, an extra PSD cone of size m + N with constant data.

    Raises
    ------
    ValueError
        On a non-SPD or non-finite P, δ ≤ 0, ρ < 0, bad n_inputs, non-finite
        τ_max, or an unknown / forbidden setting.
    """

    def __init__(
        self,
        P: np.ndarray,
        n_inputs: int,
        delta: float,
        rho: float,
        *,
        tau_max: float = 1e3,
        settings: dict[str, Any] | None = None,
        H_nominal: np.ndarray | None = None,
        G_nominal: np.ndarray | None = None,
        K: np.ndarray | None = None,
        k_max: float | None = None,
    ) -> None:
        P = _checked_inputs(P, n_inputs, delta, rho, tau_max)
        N = P.shape[0]
        m = int(n_inputs)
        self._N = N
        self._m = m
        self._P = P
        self._delta = float(delta)
        self._rho = float(rho)
        self._tau_max = float(tau_max)
        n_dk = m * N
        n_box = 2 * n_dk + 1
        n_svec = N * (N + 1) // 2

        clarabel_settings = self._make_settings(settings)

        # svec gather map for H: b_psd[t] = −svec_scale[t] · H[svec_r[t], svec_c[t]].
        svec_r, svec_c = _svec_maps(N)
        self._svec_flat = svec_r * N + svec_c
        self._svec_scale = np.where(svec_r == svec_c, 1.0, _SQRT2)

        # the norm bound ‖K + ΔK‖₂ ≤ k_max as a PSD block of constant data after the sector rows
        norm_b = _norm_block(K, k_max, m, N)
        self._norm = norm_b.size
        indptr, indices, data, g_pos, g_src, g_coef = _constraint_columns(
            P, m, n_dk, n_box, n_svec, svec_r, svec_c, self._svec_scale, n_box + n_svec if self._norm else None
        )

        self._A_data = np.array(data, dtype=float)
        self._g_pos = np.array(g_pos, dtype=np.intp)
        self._g_src = np.array(g_src, dtype=np.intp)
        self._g_coef = np.array(g_coef, dtype=float)
        self._b = np.concatenate([np.full(2 * n_dk, self._delta), [self._tau_max], np.zeros(n_svec), norm_b])
        self._psd_rows = slice(n_box, n_box + n_svec)

        H0, G0 = self._nominal_data(H_nominal, G_nominal)
        self._fill(H0, G0)
        self._solver = self._build_solver(indices, indptr, n_box, n_svec, clarabel_settings)
        self._zero_dk = np.zeros((m, N))
        self._zero_dk.flags.writeable = False

    def _nominal_data(self, H_nominal: Any, G_nominal: Any) -> tuple[np.ndarray, np.ndarray]:
        """(H0, G0) the problem is built with: the given pair, checked, or H = −P, G = P·I_(N×m)."""
        if (H_nominal is None) != (G_nominal is None):
            raise ValueError("give both H_nominal and G_nominal, or neither")
        if H_nominal is None:
            return -self._P, self._P @ np.eye(self._N, self._m)
        H0, G0, why = self._check_data(H_nominal, G_nominal)
        if why:
            raise ValueError(f"nominal data invalid: {why}")
        return H0, G0

    def _build_solver(
        self, indices: list[int], indptr: list[int], n_box: int, n_svec: int, clarabel_settings: Any
    ) -> Any:
        """The Clarabel solver of the module docstring: A (pattern fixed, current values), P_c, q, cones, b."""
        n_dk = self._m * self._N
        n_var = n_dk + 1
        A = sp.csc_matrix(
            (self._A_data.copy(), np.array(indices, dtype=np.int64), np.array(indptr, dtype=np.int64)),
            shape=(n_box + n_svec + self._norm, n_var),
        )
        # ½ xᵀ P_c x = ρ‖ΔK‖_F²; upper triangle (diagonal) only, as Clarabel expects.
        if self._rho > 0.0:
            Pc = sp.csc_matrix(sp.diags(np.r_[np.full(n_dk, 2.0 * self._rho), 0.0]))
        else:
            Pc = sp.csc_matrix((n_var, n_var))
        q = np.zeros(n_var)
        q[-1] = -1.0  # maximise τ ⇔ minimise −τ
        cones = [clarabel.NonnegativeConeT(n_box), clarabel.PSDTriangleConeT(self._N)]
        if self._norm:
            cones.append(clarabel.PSDTriangleConeT(self._m + self._N))
        solver = clarabel.DefaultSolver(Pc, q, A, self._b.copy(), cones, clarabel_settings)
        if not solver.is_data_update_allowed():
            raise ValueError("Clarabel does not allow data updates with these settings")
        return solver

    @property
    def n_state(self) -> int:
        """N, the error-state dimension (columns of ΔK)."""
        return self._N

    @property
    def n_inputs(self) -> int:
        """m, the number of inputs (rows of ΔK)."""
        return self._m

    @staticmethod
    def _make_settings(overrides: dict[str, Any] | None) -> Any:
        s = clarabel.DefaultSettings()
        s.verbose = False
        s.presolve_enable = False
        s.chordal_decomposition_enable = False
        s.input_sparse_dropzeros = False
        for key, value in (overrides or {}).items():
            if key in _FORBIDDEN_SETTINGS and bool(value) != _FORBIDDEN_SETTINGS[key]:
                raise ValueError(f"setting {key}={value!r} would forbid in-place data updates")
            if key.startswith("_") or not hasattr(s, key):
                raise ValueError(f"unknown Clarabel setting {key!r}")
            try:
                setattr(s, key, value)
            except (TypeError, ValueError, AttributeError) as exc:
                raise ValueError(f"bad value for Clarabel setting {key!r}: {value!r} ({exc})") from None
        return s

    def _check_data(self, H: Any, G: Any) -> tuple[np.ndarray, np.ndarray, str]:
        """Return (H_sym, G, "") or (_, _, reason) if the data are unusable."""
        N, m = self._N, self._m
        try:
            H = np.asarray(H, dtype=float)
            G = np.asarray(G, dtype=float)
        except (TypeError, ValueError):
            return np.empty(0), np.empty(0), "H and G must be real arrays"
        if H.shape != (N, N):
            return H, G, f"H must have shape {(N, N)}, got {H.shape}"
        if G.shape != (N, m):
            return H, G, f"G must have shape {(N, m)}, got {G.shape}"
        if not (np.all(np.isfinite(H)) and np.all(np.isfinite(G))):
            return H, G, "H and G must be finite"
        h_scale = float(np.max(np.abs(H)))
        if np.max(np.abs(H - H.T)) > 1e-9 * max(h_scale, 1.0):
            return H, G, "H must be symmetric"
        return 0.5 * (H + H.T), G, ""

    def _fill(self, H: np.ndarray, G: np.ndarray) -> None:
        """Write the G entries of A.data and the svec(−H) rows of b in place."""
        self._A_data[self._g_pos] = self._g_coef * G.ravel()[self._g_src]
        self._b[self._psd_rows] = -self._svec_scale * H.ravel()[self._svec_flat]

    def solve(self, H: np.ndarray, G: np.ndarray) -> RawStage2Solution:
        """Solve stage 2 for ``H : (N, N)`` symmetric and ``G : (N, m)``.

        Maximises τ − ρ‖ΔK‖_F² s.t. H + GΔK + ΔKᵀGᵀ + τP ⪯ 0, |ΔK_ij| ≤ δ,
        τ ≤ τ_max.  Never raises: unusable data give status "invalid_input",
        solver trouble gives the mapped Clarabel status.  The result is NOT
        verified; check λ_max(H + GΔK + ΔKᵀGᵀ + τP) ≤ 0 before trusting τ.
        """
        # Wall-clock measurement of this call only; no control decision uses it.
        t0 = time.perf_counter()
        Hs, Gc, why = self._check_data(H, G)
        if why:
            return RawStage2Solution("invalid_input", self._zero_dk, math.nan, time.perf_counter() - t0, 0)
        self._fill(Hs, Gc)
        try:
            self._solver.update(A=self._A_data, b=self._b)
            sol = self._solver.solve()
        except Exception:  # noqa: BLE001 - the Rust extension may raise anything; never propagate
            return RawStage2Solution("solver_error", self._zero_dk, math.nan, time.perf_counter() - t0, 0)
        status = _STATUS_MAP.get(sol.status, "unknown")
        iterations = int(sol.iterations)
        if status in SOLUTION_STATUSES:
            x = np.asarray(sol.x, dtype=float)
            delta_k = x[:-1].reshape(self._m, self._N).copy()
            tau = float(x[-1])
            if not (np.all(np.isfinite(delta_k)) and math.isfinite(tau)):
                return RawStage2Solution(
                    "numerical_error", self._zero_dk, math.nan, time.perf_counter() - t0, iterations
                )
            delta_k.flags.writeable = False
            return RawStage2Solution(status, delta_k, tau, time.perf_counter() - t0, iterations)
        return RawStage2Solution(status, self._zero_dk, math.nan, time.perf_counter() - t0, iterations)
