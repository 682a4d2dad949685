"""The region stage-2 problem by the compiled log-barrier method (_native/fcb_stage2_region.c), Clarabel as fallback.

The C solver sees the region problem (``stage2.problems.region``) as dense conic data in the variables
x = (vec_r ΔK, τ, vec_r w): the linear rows, the m inclusion cones and two LMIs,

    LMI 0:  −Hs − Σ_ij ΔK_ij (g_i e_jᵀ + e_j g_iᵀ) − τ P ⪰ 0     (the sector LMI in Schur form, g_i = (PL2)_:,i)
    LMI 1:  [[k I_m, K + ΔK], [(K + ΔK)ᵀ, k I_N]] ⪰ 0            (‖K + ΔK‖₂ ≤ k)

Everything but LMI 0's constant and ΔK coefficients is fixed per problem and written once into one
data buffer; a call writes −Hs and those coefficients (one product with a constant map from
vec(PL2)) and calls the library through ctypes. A barrier method's iterates are strictly feasible,
so its answer passes the exact numpy verification with a small positive margin. Why a plain
barrier method and not the primal-dual one of ``fcb_stage2.c``: with second-order cones and two
LMIs the primal-dual scaling grows a lot of code, while ≈ 30 Newton steps on 13 variables (a
predictor step along the central path after each centring, ν/t ≤ 1e-7 at the end: τ within ≈ 1e-7
of Clarabel's) cost ≈ 0.13 ms on this machine, against ≈ 0.02 ms for the frozen-time
problem's primal-dual solver (tools/bench.py measures both).

As with ``native_frozen_time`` (the loader and fallback are ``native``'s): the library is an optional extension; without it ``make_fast_region_solver``
warns once (FastSolverFallbackWarning) and returns the Clarabel solver, and a solve the native
code cannot finish (including a K that is not strictly inside the rows, where the barrier has no
start) is re-solved by Clarabel in the same call and counted in ``native_failures``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fcbridge.control.stage2.backends.clarabel_region import ClarabelRegionStage2Solver
from fcbridge.control.stage2.backends.native import (
    REGION_LIBRARY,
    FastSolverUnavailable,
    NativeLibrary,
    load_native,
    resolve_failed_native,
    warn_unavailable_once,
)
from fcbridge.control.stage2.problems.region import RegionStage2Problem
from fcbridge.control.stage2.solution import SOLUTION_STATUSES, RawStage2Solution

__all__ = [
    "STATUS",
    "FastRegionSettings",
    "FastRegionStage2Solver",
    "gain_map",
    "make_fast_region_solver",
    "start_point",
]

STATUS = {
    0: "solved",
    1: "max_iterations",
    2: "numerical_error",
    3: "invalid_input",
    4: "almost_solved",
    5: "infeasible_start",
}


@dataclass(frozen=True, slots=True)
class FastRegionSettings:
    """Barrier schedule: t0, t ← μ t, stop when ν/t ≤ gap_tol·max(1, |f0|); centring stops at λ²/2 ≤ newton_tol.

    loose_tol: a run that ends early (rounding, budget) returns its last centred point as "almost_solved"
    when that point's ν/t meets it; max_newton: the budget of Newton steps over all stages; stage_tol:
    the looser centring of the stages before the last.
    """

    t0: float = 10.0
    mu: float = 20.0
    gap_tol: float = 1e-7
    newton_tol: float = 1e-7
    max_newton: int = 300
    loose_tol: float = 1e-6
    stage_tol: float = 0.1


def start_point(problem: RegionStage2Problem) -> np.ndarray:
    """x0 = (ΔK = 0, τ = 0, w = |K − G|_{:, :n} + ε) with ε using half of each row's slack (≤ 0.5).

    τ is fixed up by the C code; the other rows are strictly feasible iff K is strictly inside them.
    """
    reg, n = problem.region, problem.n_dist
    KG = problem.K - reg.G
    absd = np.abs(KG[:, :n])
    used = math.sqrt(reg.level) * np.linalg.norm(KG @ problem.P_inv_root.T, axis=1) + absd @ reg.d_bar
    slack = problem.r_solve - used
    dsum = float(np.sum(reg.d_bar))
    eps = np.where(slack > 0, np.minimum(0.5, 0.5 * slack / max(dsum, 1e-12)), 0.5)
    x0 = np.zeros(problem.n_vars)
    x0[problem.n_inputs * problem.n_state + 1 :] = (absd + eps[:, None]).ravel()
    return x0


def _data_parts(pr: RegionStage2Problem) -> list[np.ndarray]:
    """The blocks of the compiled solver's data buffer, in its order: A, b, the cones' Z and z0, the sector LMI's
    F0 = −Hs (zeros here, filled per tick) and coefficients (ΔK's filled per tick, τ's −P, w's 0), the norm LMI's
    F0 and F."""
    N, nk = pr.n_state, pr.n_inputs * pr.n_state
    A, b = pr.linear_rows()
    cones = pr.cone_rows()
    F0s, Fs = pr.spectral_lmi()
    Fsec = np.zeros((pr.n_vars, N, N))
    Fsec[nk] = -pr.region.P
    return [
        A.ravel(),
        b,
        np.concatenate([Z.ravel() for Z, _ in cones]),
        np.concatenate([z0 for _, z0 in cones]),
        np.zeros(N * N),
        Fsec.ravel(),
        F0s.ravel(),
        Fs.ravel(),
    ]


def gain_map(m: int, N: int) -> np.ndarray:
    """The constant map vec_r(PL2) → −vec(F_ij) : (mN·N², Nm), F_ij[r, c] = g_i[r] δ_jc + δ_jr g_i[c],
    g_i[r] = PL2[r, i]: the ΔK coefficients of the sector LMI as one matrix product per tick."""
    Mmap = np.zeros((m * N * N * N, N * m))
    for i in range(m):
        for j in range(N):
            base = (i * N + j) * N * N
            for r in range(N):
                Mmap[base + r * N + j, r * m + i] -= 1.0
                Mmap[base + j * N + r, r * m + i] -= 1.0
    return Mmap


class FastRegionStage2Solver:
    """Region backend "fast": the compiled barrier method, Clarabel direct for what it cannot finish.

    Raises FastSolverUnavailable when the library cannot be loaded or the problem exceeds its sizes.
    One instance per thread (it owns its buffers).
    """

    def __init__(
        self,
        problem: RegionStage2Problem,
        *,
        settings: FastRegionSettings | None = None,
        native: NativeLibrary | None = None,
    ) -> None:
        pr = problem
        self._pr = pr
        self._fallback = ClarabelRegionStage2Solver(pr)
        lib = native if native is not None else load_native(REGION_LIBRARY)
        m, N = pr.n_inputs, pr.n_state
        nk, nv = m * N, pr.n_vars
        parts = _data_parts(pr)
        n_linear = parts[1].size  # b: one bound per row of A x ≤ b
        self._dims = np.array([nv, nk, n_linear, m, N + 1, N, m + N], dtype=np.intc)
        size = int(lib.data_size(self._dims.ctypes.data))
        if size < 0:
            raise FastSolverUnavailable(f"problem sizes {self._dims.tolist()} exceed the compiled solver's limits")
        self._data = np.ascontiguousarray(np.concatenate(parts))
        if self._data.size != size:
            raise FastSolverUnavailable(
                f"{lib.path.name} expects {size} data values, the wrapper has "
                f"{self._data.size}: rebuild it (pip install -e .)"
            )
        off = sum(p.size for p in parts[:4])
        self._h_view = self._data[off : off + N * N].reshape(N, N)  # F0 of LMI 0 = −Hs (a view)
        self._g_view = self._data[off + N * N : off + N * N + nk * N * N]  # ΔK coefficients of LMI 0
        self._Mmap = gain_map(m, N)
        s = settings or FastRegionSettings()
        opts = [pr.rho, s.t0, s.mu, s.gap_tol, s.newton_tol, float(s.max_newton), float(nk), s.loose_tol, s.stage_tol]
        if len(opts) != lib.n_options:
            raise FastSolverUnavailable(f"{lib.path.name} expects {lib.n_options} options: rebuild it")
        self._opts = np.array(opts, dtype=float)
        self._x0 = start_point(pr)
        self._x = self._x0.copy()
        self._info = np.zeros(lib.n_info)
        self._ptrs = (
            self._dims.ctypes.data,
            self._data.ctypes.data,
            self._opts.ctypes.data,
            self._x.ctypes.data,
            self._info.ctypes.data,
        )
        self._lib = lib
        self._nk, self._dk_shape = nk, (m, N)
        self._zero = np.zeros((m, N))
        self._zero.flags.writeable = False
        self._P = pr.region.P
        self._GT = pr.region.G.T * pr.region.T  # Gᵀ diag(T)
        self._two_T = 2.0 * pr.region.T
        self.native_failures = 0
        self.last_iterations = 0

    @property
    def problem(self) -> RegionStage2Problem:
        return self._pr

    @property
    def library_path(self) -> Path:
        return self._lib.path

    @property
    def last_info(self) -> dict[str, float]:
        """Newton steps, outer stages, final ν/t, t and decrement of the last native call."""
        return dict(zip(("newton", "outer", "gap", "t", "decrement"), map(float, self._info)))

    def data_buffer(self, J: np.ndarray, L2: np.ndarray) -> np.ndarray:
        """A copy of the data the C code gets for this state (for brute-force checks of the assembly)."""
        self._fill(J, L2)
        return self._data.copy()

    def _fill(self, J: np.ndarray, L2: np.ndarray) -> None:
        # RegionStage2Problem.sector_data with GᵀT and 2T kept from construction (the same operations, same bits)
        P = self._P
        PL2 = P @ L2
        C = -PL2 + self._GT
        self._fill_terms(J, PL2, (C / self._two_T) @ C.T)

    def _fill_terms(self, J: np.ndarray, PL2: np.ndarray, Q: np.ndarray) -> None:
        P = self._P
        Hs = J.T @ P + P @ J + Q
        # −(½(Hs + Hsᵀ)) written in place: (−0.5)·a is −(0.5·a) bit for bit (rounding is symmetric in sign)
        np.multiply(Hs + Hs.T, -0.5, out=self._h_view)
        np.matmul(self._Mmap, PL2.ravel(), out=self._g_view)

    def solve_native(self, J: np.ndarray, L2: np.ndarray) -> RawStage2Solution:
        """The compiled solver alone, without the Clarabel fallback (tests and benchmarks)."""
        t0 = time.perf_counter()
        if not self._pr.valid(J, L2):
            return RawStage2Solution("invalid_input", self._zero, math.nan, time.perf_counter() - t0, 0)
        return self._solve_native(J, L2, t0)

    def _solve_native(self, J: np.ndarray, L2: np.ndarray, t0: float) -> RawStage2Solution:
        self._fill(J, L2)
        return self._run_native(t0)

    def _run_native(self, t0: float) -> RawStage2Solution:
        self._x[:] = self._x0
        code = self._lib.solve(*self._ptrs)
        status = STATUS.get(code, "unknown")
        it = int(self._info[0])
        self.last_iterations = it
        if status not in SOLUTION_STATUSES:
            return RawStage2Solution(status, self._zero, math.nan, time.perf_counter() - t0, it)
        nk = self._nk
        dk = self._x[:nk].reshape(self._dk_shape).copy()
        dk.flags.writeable = False
        return RawStage2Solution(status, dk, float(self._x[nk]), time.perf_counter() - t0, it)

    def solve(self, J: np.ndarray, L2: np.ndarray) -> RawStage2Solution:
        """Solve (never raises); the answer is NOT verified: see RegionCompensationPolicy."""
        return self._with_fallback(self.solve_native(J, L2), J, L2)

    def solve_with_terms(self, J: np.ndarray, L2: np.ndarray, PL2: np.ndarray, Q: np.ndarray) -> RawStage2Solution:
        """``solve`` for (J, L2) already checked with ``RegionStage2Problem.valid``, given this tick's
        ``RegionVerifier.sector_terms(L2)`` = (PL2, Q) of the same problem (the policy shares them)."""
        t0 = time.perf_counter()
        self._fill_terms(J, PL2, Q)
        return self._with_fallback(self._run_native(t0), J, L2)

    def _with_fallback(self, sol: RawStage2Solution, J: np.ndarray, L2: np.ndarray) -> RawStage2Solution:
        if sol.status in SOLUTION_STATUSES:  # the common case, without building the fallback's closure
            return sol
        return resolve_failed_native(self, sol, lambda: self._fallback.solve(J, L2), "fast region", stacklevel=4)


def make_fast_region_solver(
    problem: RegionStage2Problem, *, loader=lambda: load_native(REGION_LIBRARY)
) -> FastRegionStage2Solver | ClarabelRegionStage2Solver:
    """The compiled region backend if it can run here, else ClarabelRegionStage2Solver (warned once per reason)."""
    try:
        return FastRegionStage2Solver(problem, native=loader())
    except FastSolverUnavailable as exc:
        warn_unavailable_once("region stage-2", str(exc))
        return ClarabelRegionStage2Solver(problem)
