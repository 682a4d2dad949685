"""The tracking stage-2 problem by the compiled log-barrier method (_native/fcb_stage2_tracking.c), Clarabel as fallback.

The C solver is the region method (``native_region``) compiled for the objective ½xᵀQx + qᵀx + c: the data
buffer is the region solver's, with the tracking problem's linear rows (the box at min(δ, trust), then
−τ ≤ −τ_floor), followed by Q (nv², row-major), q (nv) and c, the tick's QuadraticObjective as the solvers
see it (scaled so that f(0) = 1). Per call the sector LMI's constant and ΔK coefficients (as in
``native_region``, or from the policy's shared sector terms: ``solve_with_terms``) and the objective are
written into the buffer, then one ctypes call. The same library builds the horizon objective
(fcb_tracking_horizon, ``objective``), equal to the numpy builder of stage2.problems.tracking to rounding;
the policy takes it from here.

Start: ΔK = 0 with τ midway between τ_floor and the decay rate K itself certifies at this state; where K
alone is slower than τ_floor the C code first maximises τ over the same set (phase I) and starts from there.
The barrier iterates are strictly feasible, so the answer passes the numpy verifier with a positive margin.

As with the region backend (the loader and fallback are ``native``'s): without the library
``make_fast_tracking_solver`` warns once (FastSolverFallbackWarning) and returns Clarabel direct, and a solve
the native code cannot finish (including a set with no point above τ_floor, where phase I finds no start) is
re-solved by Clarabel in the same call and counted in ``native_failures``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from fcbridge.control.stage2.backends.native import (
    TRACKING_LIBRARY,
    FastSolverUnavailable,
    NativeLibrary,
    load_native,
    resolve_failed_native,
    warn_unavailable_once,
)
from fcbridge.control.stage2.backends.native_region import STATUS, FastRegionSettings, gain_map, start_point
from fcbridge.control.stage2.backends.tracking_clarabel import ClarabelTrackingSolver
from fcbridge.control.stage2.backends.tracking_cvxpy import valid_tracking_input
from fcbridge.control.stage2.problems.tracking import QuadraticObjective, TrackingProblem
from fcbridge.control.stage2.solution import SOLUTION_STATUSES, RawStage2Solution

__all__ = ["TRACKING_SETTINGS", "FastTrackingSolver", "make_fast_tracking_solver"]

#: the gap ν/t ≤ 1e-7 (the objective's f(0) = 1 makes it an absolute bound on f − f*): agreement with Clarabel
#: is then Clarabel's own tolerance (≈ 1e-8); a later start than the region's, a smaller μ and intermediate stages
#: centred to λ²/2 ≤ 0.3 take the fewest Newton steps without a budget failure (intermediate stages centred only
#: to 1.0 leave the next one so far from its centre that the budget runs out on some ticks)
TRACKING_SETTINGS = FastRegionSettings(t0=1000.0, mu=15.0, gap_tol=1e-7, loose_tol=1e-6, stage_tol=0.3)


def _data_parts(pr: TrackingProblem) -> list[np.ndarray]:
    """The blocks of the compiled solver's data buffer: ``native_region``'s order with the tracking rows, then
    the objective's Q, q and c (zeros here, filled per tick)."""
    base = pr.base
    N, nk, nv = base.n_state, base.n_inputs * base.n_state, base.n_vars
    A, b = pr.linear_rows()
    F0s, Fs = base.spectral_lmi()
    Fsec = np.zeros((nv, N, N))
    Fsec[nk] = -base.region.P
    cones = base.cone_rows()
    return [
        A.ravel(),
        b,
        np.concatenate([Z.ravel() for Z, _ in cones]),
        np.concatenate([z0 for _, z0 in cones]),
        np.zeros(N * N),
        Fsec.ravel(),
        F0s.ravel(),
        Fs.ravel(),
        np.zeros(nv * nv + nv + 1),
    ]


class FastTrackingSolver:
    """Tracking backend "fast": ``solve(J, L2, objective)`` by the compiled barrier method, Clarabel direct for
    what it cannot finish. Raises FastSolverUnavailable when the library cannot be loaded or the problem exceeds
    its sizes. One instance per thread (it owns its buffers)."""

    def __init__(
        self,
        problem: TrackingProblem,
        *,
        settings: FastRegionSettings | None = None,
        native: NativeLibrary | None = None,
    ) -> None:
        pr = self._pr = problem
        base = pr.base
        self._fallback = ClarabelTrackingSolver(pr)
        lib = native if native is not None else load_native(TRACKING_LIBRARY)
        m, N = base.n_inputs, base.n_state
        nk, nv = m * N, base.n_vars
        parts = _data_parts(pr)
        self._dims = np.array([nv, nk, parts[1].size, m, N + 1, N, m + N], dtype=np.intc)
        size = int(lib.data_size(self._dims.ctypes.data))
        if size < 0:
            raise FastSolverUnavailable(f"problem sizes {self._dims.tolist()} exceed the compiled solver's limits")
        # one slot past the solver's data: fcb_tracking_horizon writes Q, q, c in place and the scale after them
        self._buffer = np.concatenate([*parts, np.zeros(1)])
        self._data = self._buffer[:-1]
        if self._data.size != size:
            raise FastSolverUnavailable(
                f"{lib.path.name} expects {size} data values, the wrapper has {self._data.size}"
            )
        off = sum(p.size for p in parts[:4])
        self._h_view = self._data[off : off + N * N]
        self._h_sq = self._h_view.reshape(N, N)
        self._g_view = self._data[off + N * N : off + N * N + nk * N * N]
        self._Q_view = self._data[size - nv * nv - nv - 1 : size - nv - 1]
        self._q_view = self._data[size - nv - 1 : size - 1]
        self._Mmap = gain_map(m, N)
        s = settings or TRACKING_SETTINGS
        opts = [base.rho, s.t0, s.mu, s.gap_tol, s.newton_tol, float(s.max_newton), float(nk), s.loose_tol, s.stage_tol]
        if len(opts) != lib.n_options:
            raise FastSolverUnavailable(f"{lib.path.name} expects {lib.n_options} options: rebuild it")
        self._opts = np.array(opts, dtype=float)
        self._x0 = start_point(base)
        self._x = self._x0.copy()
        self._info = np.zeros(lib.n_info)
        self._ptrs = tuple(a.ctypes.data for a in (self._dims, self._data, self._opts, self._x, self._info))
        self._lib = lib
        self._zero = np.zeros((m, N))
        self._zero.flags.writeable = False
        self._nk, self._dk_shape = nk, (m, N)
        self.native_failures = 0
        self.last_iterations = 0
        self._init_horizon(m, N, nv)

    def _init_horizon(self, m: int, N: int, nv: int) -> None:
        """The compiled horizon builder's buffers: sizes, data (J, L2, ẽ, W), parameters and output, filled per tick."""
        st = self._pr.settings
        self._h_sizes = np.array([N, m, st.horizon_steps, nv], dtype=np.intc)
        self._h_in = np.zeros(2 * N * N + N * m + N)
        self._h_in[N * N + N * m + N :] = self._pr.W.ravel()
        self._h_J = self._h_in[: N * N].reshape(N, N)
        self._h_L2 = self._h_in[N * N : N * N + N * m].reshape(N, m)
        self._h_xi = self._h_in[N * N + N * m : N * N + N * m + N]
        weights = st.row_weights(m, N)[::N]  # w_i, one per input row of ΔK
        self._h_par = np.array([st.horizon_s / st.horizon_steps, st.rho_error, st.rho_floor, *weights])
        self._h_out = self._buffer[-(nv * nv + nv + 2) :]  # the data's Q, q, c and the extra slot (scale)
        self._h_ptrs = tuple(a.ctypes.data for a in (self._h_sizes, self._h_in, self._h_par, self._h_out))
        self._nv = nv
        self._built: QuadraticObjective | None = None  # the last objective built here (known finite, right sizes)
        self._in_data: QuadraticObjective | None = None  # the objective whose Q, q, c the data buffer holds

    @property
    def problem(self) -> TrackingProblem:
        return self._pr

    @property
    def library_path(self) -> Path:
        return self._lib.path

    @property
    def last_info(self) -> dict[str, float]:
        """Newton steps (both phases), outer stages, final ν/t, t and decrement of the last native call."""
        return dict(zip(("newton", "outer", "gap", "t", "decrement"), map(float, self._info)))

    def objective(self, J: np.ndarray, L2: np.ndarray, xi: np.ndarray) -> QuadraticObjective:
        """This tick's objective, the problem's ``objective(J, L2, xi)``; the horizon form is built by the compiled
        fcb_tracking_horizon (equal to the numpy one to rounding), the others by numpy. The caller validates the
        inputs (TrackingCompensationPolicy.step); data the C code refuses are built by numpy."""
        if self._pr.settings.objective != "horizon":
            return self._pr.objective(J, L2, xi)
        self._h_J[:] = J
        self._h_L2[:] = L2
        self._h_xi[:] = xi
        self._in_data = None
        if self._lib.horizon(*self._h_ptrs) != 0:
            return self._pr.objective(J, L2, xi)
        nv, out = self._nv, self._h_out
        Q = out[: nv * nv].reshape(nv, nv).copy()
        q = out[nv * nv : nv * nv + nv].copy()
        for a in (Q, q):
            a.flags.writeable = False
        self._built = self._in_data = QuadraticObjective(Q, q, float(out[-2]), float(out[-1]))
        return self._built

    def _fill(self, J: np.ndarray, L2: np.ndarray, objective: QuadraticObjective) -> None:
        Hs, PL2 = self._pr.base.sector_data(J, L2)
        np.negative(Hs.ravel(), out=self._h_view)  # sector_data's Hs is symmetric already
        self._fill_rest(PL2, objective)

    def _fill_rest(self, PL2: np.ndarray, objective: QuadraticObjective) -> None:
        np.matmul(self._Mmap, PL2.ravel(), out=self._g_view)
        if objective is not self._in_data:  # the compiled builder wrote its objective in place
            self._Q_view[:] = objective.Q.ravel()
            self._q_view[:] = objective.q
            self._data[-1] = objective.constant
            self._in_data = objective

    def solve_native(self, J: np.ndarray, L2: np.ndarray, objective: QuadraticObjective) -> RawStage2Solution:
        """The compiled solver alone, without the Clarabel fallback (tests and benchmarks)."""
        t0 = time.perf_counter()
        built = objective is not None and objective is self._built  # built here: finite, of the right sizes
        ok = self._pr.base.valid(J, L2) if built else valid_tracking_input(self._pr, J, L2, objective)
        if not ok:
            return RawStage2Solution("invalid_input", self._zero, math.nan, time.perf_counter() - t0, 0)
        self._fill(J, L2, objective)
        return self._run_native(t0)

    def _run_native(self, t0: float) -> RawStage2Solution:
        self._x[:] = self._x0
        status = STATUS.get(self._lib.solve(*self._ptrs), "unknown")
        it = self.last_iterations = int(self._info[0])
        if status not in SOLUTION_STATUSES:
            return RawStage2Solution(status, self._zero, math.nan, time.perf_counter() - t0, it)
        nk = self._nk
        dk = self._x[:nk].reshape(self._dk_shape).copy()
        dk.flags.writeable = False
        return RawStage2Solution(status, dk, float(self._x[nk]), time.perf_counter() - t0, it)

    def solve_with_terms(
        self, J: np.ndarray, L2: np.ndarray, objective: QuadraticObjective, PL2: np.ndarray, Q: np.ndarray
    ) -> RawStage2Solution:
        """``solve`` for (J, L2) already checked with ``RegionStage2Problem.valid``, given this tick's
        ``RegionVerifier.sector_terms(L2)`` = (PL2, Q) of the same region problem (the policy shares them)."""
        t0 = time.perf_counter()
        if not (objective is self._built or valid_tracking_input(self._pr, J, L2, objective)):
            return RawStage2Solution("invalid_input", self._zero, math.nan, time.perf_counter() - t0, 0)
        P = self._pr.base.region.P
        Hs = J.T @ P + P @ J + Q  # RegionStage2Problem.sector_data with the shared Q: the same operations
        # −(½(Hs + Hsᵀ)) in place: (−0.5)·a is −(0.5·a) bit for bit (rounding is symmetric in sign)
        np.multiply(Hs + Hs.T, -0.5, out=self._h_sq)
        self._fill_rest(PL2, objective)
        sol = self._run_native(t0)
        if sol.status in SOLUTION_STATUSES:  # the common case, without building the fallback's closure
            return sol
        return resolve_failed_native(
            self, sol, lambda: self._fallback.solve(J, L2, objective), "fast tracking", stacklevel=3
        )

    def solve(self, J: np.ndarray, L2: np.ndarray, objective: QuadraticObjective) -> RawStage2Solution:
        """Solve (never raises); the answer is NOT verified: see TrackingCompensationPolicy."""
        sol = self.solve_native(J, L2, objective)
        return resolve_failed_native(
            self, sol, lambda: self._fallback.solve(J, L2, objective), "fast tracking", stacklevel=3
        )


def make_fast_tracking_solver(
    problem: TrackingProblem, *, loader=lambda: load_native(TRACKING_LIBRARY)
) -> FastTrackingSolver | ClarabelTrackingSolver:
    """The compiled tracking backend if it can run here, else ClarabelTrackingSolver (warned once per reason)."""
    try:
        return FastTrackingSolver(problem, native=loader())
    except FastSolverUnavailable as exc:
        warn_unavailable_once("tracking stage-2", str(exc))
        return ClarabelTrackingSolver(problem)
