"""Stage 2 (docs/design.md §4–5) by a tailored compiled interior-point method, with Clarabel direct as the fallback.

The frozen-time problem (``stage2.problems.frozen_time``; P fixed, H : (N, N) symmetric, G : (N, m))::

    maximise τ − ρ‖ΔK‖_F²   s.t.   H + G ΔK + ΔKᵀ Gᵀ + τ P ⪯ 0,   |ΔK_ij| ≤ δ,   τ ≤ τ_max

solved by ``_native/fcb_stage2.c``: primal-dual path following on the log-barrier central path
(Mehrotra predictor-corrector, HKM direction), one dense (mN+1)×(mN+1) Cholesky of the Newton
system per iteration, Cholesky tests of the N×N slack for the step length, about ten
iterations. The primal iterate is strictly feasible from the first to the last iteration, so the
returned (ΔK, τ) lies ≈ 1e-10 inside the LMI; callers verify it independently anyway. (A plain
primal barrier method, Newton steps on φ_t = t·objective − log det S − Σ log(box), was tried
first: after each increase of t its Newton steps are cut to ≈ 1/μ by the LMI, and it needed 60–80
of them, ≈ 70 µs; the primal-dual iteration needs about ten, ≈ 18 µs, on this machine.)

The loader, the fallback and its warning are ``native``'s.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fcbridge.control.stage2.backends.clarabel_backend import ClarabelStage2Solver
from fcbridge.control.stage2.backends.native import (
    FROZEN_TIME_LIBRARY,
    REGION_LIBRARY,
    FastSolverUnavailable,
    NativeLibrary,
    load_native,
    resolve_failed_native,
    warn_unavailable_once,
)
from fcbridge.control.stage2.backends.native_region import STATUS as REGION_STATUS
from fcbridge.control.stage2.backends.native_region import FastRegionSettings, gain_map
from fcbridge.control.stage2.problems.frozen_time import FrozenTimeProblem
from fcbridge.control.stage2.solution import SOLUTION_STATUSES, RawStage2Solution

__all__ = [
    "MAX_N",
    "MAX_VARIABLES",
    "FastBoundedStage2Solver",
    "FastSettings",
    "FastStage2Solver",
    "make_fast_bounded_solver",
    "make_fast_stage2_solver",
]

MAX_N = 32
MAX_VARIABLES = 257

# C return codes → status strings of RawStage2Solution.
_STATUS = {0: "solved", 1: "max_iterations", 2: "numerical_error", 3: "invalid_input", 4: "almost_solved"}


@dataclass(frozen=True, slots=True)
class FastSettings:
    """Stopping rule and step rule of the native solver.

    gap_tol: ⟨S, Z⟩ + sᵀz ≤ gap_tol · max(1, |objective|); feas_tol: ‖dual residual‖_∞;
    loose_tol: both measures, for an "almost_solved" answer when rounding stops the run early;
    max_iter: iteration budget; step_fraction: fraction of the distance to the cone boundary.
    """

    gap_tol: float = 1e-9
    feas_tol: float = 1e-9
    loose_tol: float = 1e-6
    max_iter: int = 60
    step_fraction: float = 0.99


class FastStage2Solver:
    """Stage-2 backend "fast": the compiled interior-point method, Clarabel direct for what it cannot finish.

    Parameters are those of ClarabelStage2Solver: P : (N, N) ≻ 0, n_inputs = m, δ > 0, ρ ≥ 0,
    finite τ_max. ``native`` is the library to use (default: ``load_native(FROZEN_TIME_LIBRARY)``). An instance owns
    its buffers: use one per thread, as with ClarabelStage2Solver.

    Raises ValueError on bad parameters (as Clarabel would) and FastSolverUnavailable when the
    library cannot be loaded or N > MAX_N or mN + 1 > MAX_VARIABLES.
    """

    def __init__(
        self,
        P: np.ndarray,
        n_inputs: int,
        delta: float,
        rho: float,
        *,
        tau_max: float = 1e3,
        settings: FastSettings | None = None,
        native: NativeLibrary | None = None,
    ) -> None:
        # Clarabel validates P, m, δ, ρ, τ_max with the same messages; it is also the fallback.
        self._fallback = ClarabelStage2Solver(P, n_inputs, delta, rho, tau_max=tau_max)
        N, m = self._fallback.n_state, self._fallback.n_inputs
        if N > MAX_N or m * N + 1 > MAX_VARIABLES:
            raise FastSolverUnavailable(
                f"the fast stage-2 solver handles N ≤ {MAX_N} and m·N + 1 ≤ "
                f"{MAX_VARIABLES} variables, got N = {N}, m = {m}"
            )
        lib = native if native is not None else load_native(FROZEN_TIME_LIBRARY)
        s = settings or FastSettings()
        self._lib, self._N, self._m = lib, N, m
        self._P = np.ascontiguousarray(0.5 * (np.asarray(P, dtype=float) + np.asarray(P, dtype=float).T))
        opts = [delta, rho, tau_max, s.gap_tol, s.feas_tol, float(s.max_iter), s.step_fraction, s.loose_tol]
        if len(opts) != lib.n_options:
            raise FastSolverUnavailable(
                f"{lib.path.name} expects {lib.n_options} options, this wrapper passes "
                f"{len(opts)}: rebuild it (pip install -e .)"
            )
        self._opts = np.array(opts, dtype=float)
        self._H = np.zeros((N, N))
        self._G = np.zeros((N, m))
        self._x = np.zeros(m * N + 1)
        self._info = np.zeros(lib.n_info)
        self._work = np.zeros(int(lib.work_size(N, m)))
        # raw addresses, computed once: the per-call cost is then one ctypes call
        self._ptrs = tuple(
            a.ctypes.data for a in (self._P, self._H, self._G, self._opts, self._x, self._info, self._work)
        )
        self._zero = np.zeros((m, N))
        self._zero.flags.writeable = False
        self.native_failures = 0
        self.last_iterations = 0

    @property
    def n_state(self) -> int:
        return self._N

    @property
    def n_inputs(self) -> int:
        return self._m

    @property
    def library_path(self) -> Path:
        return self._lib.path

    def solve_native(self, H: np.ndarray, G: np.ndarray) -> RawStage2Solution:
        """The compiled solver alone, without the Clarabel fallback (for tests and benchmarks)."""
        t0 = time.perf_counter()
        try:
            Ha = np.asarray(H, dtype=float)
            Ga = np.asarray(G, dtype=float)
        except (TypeError, ValueError):
            return RawStage2Solution("invalid_input", self._zero, math.nan, time.perf_counter() - t0, 0)
        if Ha.shape != self._H.shape or Ga.shape != self._G.shape:
            return RawStage2Solution("invalid_input", self._zero, math.nan, time.perf_counter() - t0, 0)
        self._H[...] = Ha
        self._G[...] = Ga
        pP, pH, pG, pO, pX, pI, pW = self._ptrs
        # the C code checks finiteness and symmetry (|H − Hᵀ| ≤ 1e-9 max(1, max|H|)) itself
        code = self._lib.solve(self._N, self._m, pP, pH, pG, pO, pX, pI, pW)
        status = _STATUS.get(code, "unknown")
        iterations = int(self._info[0])
        self.last_iterations = iterations
        if status not in SOLUTION_STATUSES:
            return RawStage2Solution(status, self._zero, math.nan, time.perf_counter() - t0, iterations)
        delta_k = self._x[:-1].reshape(self._m, self._N).copy()
        delta_k.flags.writeable = False
        return RawStage2Solution(status, delta_k, float(self._x[-1]), time.perf_counter() - t0, iterations)

    def solve(self, H: np.ndarray, G: np.ndarray) -> RawStage2Solution:
        """Solve stage 2 (never raises). The result is NOT verified: see CompensationPolicy."""
        return resolve_failed_native(self, self.solve_native(H, G), lambda: self._fallback.solve(H, G), "fast")


def make_fast_stage2_solver(
    P: np.ndarray,
    n_inputs: int,
    delta: float,
    rho: float,
    *,
    tau_max: float = 1e3,
    loader: Callable[[], NativeLibrary] = lambda: load_native(FROZEN_TIME_LIBRARY),
) -> FastStage2Solver | ClarabelStage2Solver:
    """The "fast" backend if it can run here, else ClarabelStage2Solver (said once per reason in the log)."""
    try:
        return FastStage2Solver(P, n_inputs, delta, rho, tau_max=tau_max, native=loader())
    except FastSolverUnavailable as exc:
        warn_unavailable_once("stage-2", str(exc))
        return ClarabelStage2Solver(P, n_inputs, delta, rho, tau_max=tau_max)


class FastBoundedStage2Solver:
    """Backend "fast" for the frozen-time problem with its norm bound: the compiled barrier method of the region
    problem (``_native/fcb_stage2_region.c``) on its conic form without the inclusion cones, Clarabel for what it
    cannot finish.

    Variables x = (vec_r ΔK, τ); the box and τ cap as linear rows; LMI 0: −H − Σ_ij ΔK_ij (g_i e_jᵀ + e_j g_iᵀ)
    − τ P ⪰ 0 (g_i = G[:, i]); LMI 1: [[k I_m, K + ΔK], [·, k I_N]] ⪰ 0. The start ΔK = 0 needs ‖K‖₂ < k.
    Raises FastSolverUnavailable as FastRegionStage2Solver does, and when ‖K‖₂ is not below the bound.
    """

    def __init__(
        self,
        problem: FrozenTimeProblem,
        *,
        settings: FastRegionSettings | None = None,
        native: NativeLibrary | None = None,
    ) -> None:
        pr = problem
        if pr.K is None or pr.k_solve is None:
            raise ValueError("the problem has no norm bound: use FastStage2Solver")
        if not float(np.linalg.norm(pr.K, 2)) < pr.k_solve:
            # a base gain at its own bound (designed outside the budget): no interior point to start from
            raise FastSolverUnavailable("‖K‖₂ is at the norm bound, the barrier method has no interior start")
        m, N = pr.n_inputs, pr.n_state
        nk, nv = m * N, m * N + 1
        self._pr, self._m, self._N = pr, m, N
        self._fallback = ClarabelStage2Solver(pr.P, m, pr.delta, pr.rho, tau_max=pr.tau_max, K=pr.K, k_max=pr.k_solve)
        lib = native if native is not None else load_native(REGION_LIBRARY)
        A = np.zeros((2 * nk + 1, nv))
        A[:nk, :nk], A[nk : 2 * nk, :nk], A[2 * nk, nk] = np.eye(nk), -np.eye(nk), 1.0
        b = np.r_[np.full(2 * nk, pr.delta), pr.tau_max]
        Fsec = np.zeros((nv, N, N))
        Fsec[nk] = -pr.P
        F0n = pr.k_solve * np.eye(m + N)
        F0n[:m, m:], F0n[m:, :m] = pr.K, pr.K.T
        Fn = np.zeros((nv, m + N, m + N))
        for i in range(m):
            for j in range(N):
                Fn[i * N + j, i, m + j] = Fn[i * N + j, m + j, i] = 1.0
        parts = [A.ravel(), b, np.zeros(0), np.zeros(0), np.zeros(N * N), Fsec.ravel(), F0n.ravel(), Fn.ravel()]
        self._dims = np.array([nv, nk, b.size, 0, N + 1, N, m + N], dtype=np.intc)
        self._data = np.ascontiguousarray(np.concatenate(parts))
        if int(lib.data_size(self._dims.ctypes.data)) != self._data.size:
            raise FastSolverUnavailable(f"{lib.path.name} does not take problem sizes {self._dims.tolist()}")
        off = A.size + b.size
        self._h_view = self._data[off : off + N * N]
        self._g_view = self._data[off + N * N : off + N * N + nk * N * N]
        self._Mmap = gain_map(m, N)
        s = settings or FastRegionSettings()
        opts = [pr.rho, s.t0, s.mu, s.gap_tol, s.newton_tol, float(s.max_newton), float(nk), s.loose_tol, s.stage_tol]
        self._opts = np.array(opts, dtype=float)
        self._x = np.zeros(nv)
        self._info = np.zeros(lib.n_info)
        self._ptrs = tuple(a.ctypes.data for a in (self._dims, self._data, self._opts, self._x, self._info))
        self._lib = lib
        self._zero = np.zeros((m, N))
        self._zero.flags.writeable = False
        self.native_failures = 0
        self.last_iterations = 0

    @property
    def problem(self) -> FrozenTimeProblem:
        return self._pr

    def solve_native(self, H: np.ndarray, G: np.ndarray) -> RawStage2Solution:
        """The compiled solver alone, without the Clarabel fallback (tests and benchmarks)."""
        t0 = time.perf_counter()
        N, m = self._N, self._m
        if not (
            isinstance(H, np.ndarray)
            and isinstance(G, np.ndarray)
            and H.shape == (N, N)
            and G.shape == (N, m)
            and np.all(np.isfinite(H))
            and np.all(np.isfinite(G))
        ):
            return RawStage2Solution("invalid_input", self._zero, math.nan, time.perf_counter() - t0, 0)
        self._h_view[:] = -(0.5 * (H + H.T)).ravel()
        np.matmul(self._Mmap, G.ravel(), out=self._g_view)
        self._x[:] = 0.0
        status = REGION_STATUS.get(self._lib.solve(*self._ptrs), "unknown")
        it = int(self._info[0])
        self.last_iterations = it
        if status not in SOLUTION_STATUSES:
            return RawStage2Solution(status, self._zero, math.nan, time.perf_counter() - t0, it)
        dk = self._x[: m * N].reshape(m, N).copy()
        dk.flags.writeable = False
        return RawStage2Solution(status, dk, float(self._x[m * N]), time.perf_counter() - t0, it)

    def solve(self, H: np.ndarray, G: np.ndarray) -> RawStage2Solution:
        """Solve (never raises); the answer is NOT verified: see CompensationPolicy."""
        sol = self.solve_native(H, G)
        return resolve_failed_native(self, sol, lambda: self._fallback.solve(H, G), "fast bounded")


def make_fast_bounded_solver(problem: FrozenTimeProblem) -> FastBoundedStage2Solver | ClarabelStage2Solver:
    """The compiled backend for the frozen-time problem with its norm bound if it can run here, else Clarabel."""
    try:
        return FastBoundedStage2Solver(problem)
    except FastSolverUnavailable as exc:
        warn_unavailable_once("stage-2", str(exc))
        pr = problem
        return ClarabelStage2Solver(pr.P, pr.n_inputs, pr.delta, pr.rho, tau_max=pr.tau_max, K=pr.K, k_max=pr.k_solve)
