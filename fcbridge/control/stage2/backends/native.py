"""Stage 2 (docs/design.md §4–5) by a tailored compiled interior-point method, with Clarabel direct as the fallback.

The problem is the one of ``stage2_clarabel`` (P fixed, H : (N, N) symmetric, G : (N, m))::

    maximise τ − ρ‖ΔK‖_F²   s.t.   H + G ΔK + ΔKᵀ Gᵀ + τ P ⪯ 0,   |ΔK_ij| ≤ δ,   τ ≤ τ_max

solved by ``_native/fcb_stage2.c``: primal-dual path following on the log-barrier central path
(Mehrotra predictor-corrector, HKM direction), one dense (mN+1)×(mN+1) Cholesky of the Newton
system per iteration, Cholesky tests of the N×N slack for the step length, about ten
iterations. The primal iterate is strictly feasible from the first to the last iteration, so the
returned (ΔK, τ) lies ≈ 1e-10 inside the LMI; callers verify it independently anyway. (A plain
primal barrier method, Newton steps on φ_t = t·objective − log det S − Σ log(box), was tried
first: after each increase of t its Newton steps are cut to ≈ 1/μ by the LMI, and it needed 60–80
of them, ≈ 70 µs; the primal-dual iteration needs about ten, ≈ 18 µs, on this machine.)

Why C loaded with ctypes (and not a CPython extension, cffi or numba): the library uses no
Python API, so building it needs only a C compiler (no Python headers, no extra build or run
dependency; numba would add a large dependency and JIT time at daemon start-up), and setuptools
builds it at ``pip install`` as an *optional* extension. When the
compiled library is missing (no compiler at install, an unusual platform) ``make_fast_stage2_solver``
says so once and returns the Clarabel solver, so installing never breaks. A solve the native
code cannot finish is re-solved by Clarabel in the same call, and counted.

The math layer imports no logging (tests/test_layers.py), so "says so" is a
FastSolverFallbackWarning, issued once per reason per process; ``logging.captureWarnings(True)``
in the application routes it to the log.
"""

from __future__ import annotations

import ctypes
import functools
import importlib.machinery
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fcbridge.control.stage2.backends.clarabel_backend import ClarabelStage2Solver, RawStage2Solution

__all__ = [
    "FastStage2Solver",
    "FastSolverUnavailable",
    "FastSolverFallbackWarning",
    "FastSettings",
    "NativeStage2Library",
    "load_native",
    "make_fast_stage2_solver",
    "resolve_failed_native",
    "MAX_N",
    "MAX_VARIABLES",
]

#: ABI version the wrapper expects from the compiled library (FCB_STAGE2_ABI in the C source).
_ABI = 2
_LIB_STEM = "_fcb_stage2"
_NATIVE_DIR = Path(__file__).resolve().parent / "_native"

#: Sizes the dense Newton system handles well; larger problems go to Clarabel.
MAX_N = 32
MAX_VARIABLES = 257

# C return codes → status strings of RawStage2Solution.
_STATUS = {0: "solved", 1: "max_iterations", 2: "numerical_error", 3: "invalid_input", 4: "almost_solved"}
_SOLUTION_STATUSES = frozenset({"solved", "almost_solved"})


class FastSolverUnavailable(RuntimeError):
    """The compiled stage-2 solver cannot be used here (library missing or stale, or size unsupported)."""


class FastSolverFallbackWarning(RuntimeWarning):
    """The "fast" backend handed a problem, or all problems, to Clarabel."""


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


class NativeStage2Library:
    """The loaded shared library: ``solve(N, m, P, H, G, opts, x, info, work)`` on raw pointers."""

    def __init__(self, path: Path) -> None:
        try:
            lib = ctypes.CDLL(str(path))
            abi = int(lib.fcb_stage2_abi_version())
        except (OSError, AttributeError) as exc:
            raise FastSolverUnavailable(f"cannot load {path.name}: {exc}") from None
        if abi != _ABI:
            raise FastSolverUnavailable(
                f"{path.name} has ABI {abi}, this fcbridge expects {_ABI}: rebuild it (pip install -e .)"
            )
        vp, ci = ctypes.c_void_p, ctypes.c_int
        lib.fcb_stage2_solve.argtypes = [ci, ci, vp, vp, vp, vp, vp, vp, vp]
        lib.fcb_stage2_solve.restype = ci
        lib.fcb_stage2_work_size.argtypes = [ci, ci]
        lib.fcb_stage2_work_size.restype = ctypes.c_long
        self.path = path
        self.solve = lib.fcb_stage2_solve
        self.work_size = lib.fcb_stage2_work_size
        self.n_options = int(lib.fcb_stage2_n_options())
        self.n_info = int(lib.fcb_stage2_n_info())
        self._lib = lib  # keeps the library mapped while solvers use its functions


def _candidates(directory: Path) -> list[Path]:
    # the name setuptools gives the built extension (…cpython-311-x86_64-linux-gnu.so, .pyd, …)
    return [directory / f"{_LIB_STEM}{suffix}" for suffix in importlib.machinery.EXTENSION_SUFFIXES]


@functools.cache
def _load_default() -> NativeStage2Library:
    found = [p for p in _candidates(_NATIVE_DIR) if p.is_file()]
    if not found:
        raise FastSolverUnavailable(
            f"compiled solver {_LIB_STEM}* not found in {_NATIVE_DIR} (built by "
            "`pip install -e .` with a C compiler present)"
        )
    return NativeStage2Library(found[0])


def load_native(path: str | Path | None = None) -> NativeStage2Library:
    """The compiled solver: the one built next to this package by default, or the library at ``path``.

    Raises FastSolverUnavailable with the reason when it cannot be used.
    """
    if path is None:
        return _load_default()
    p = Path(path)
    if not p.is_file():
        raise FastSolverUnavailable(f"compiled solver not found at {p}")
    return NativeStage2Library(p)


class FastStage2Solver:
    """Stage-2 backend "fast": the compiled interior-point method, Clarabel direct for what it cannot finish.

    Parameters are those of ClarabelStage2Solver: P : (N, N) ≻ 0, n_inputs = m, δ > 0, ρ ≥ 0,
    finite τ_max. ``native`` is the library to use (default: ``load_native()``). An instance owns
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
        native: NativeStage2Library | None = None,
    ) -> None:
        # Clarabel validates P, m, δ, ρ, τ_max with the same messages; it is also the fallback.
        self._fallback = ClarabelStage2Solver(P, n_inputs, delta, rho, tau_max=tau_max)
        N, m = self._fallback.n_state, self._fallback.n_inputs
        if N > MAX_N or m * N + 1 > MAX_VARIABLES:
            raise FastSolverUnavailable(
                f"the fast stage-2 solver handles N ≤ {MAX_N} and m·N + 1 ≤ "
                f"{MAX_VARIABLES} variables, got N = {N}, m = {m}"
            )
        lib = native if native is not None else load_native()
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
        if status not in _SOLUTION_STATUSES:
            return RawStage2Solution(status, self._zero, math.nan, time.perf_counter() - t0, iterations)
        delta_k = self._x[:-1].reshape(self._m, self._N).copy()
        delta_k.flags.writeable = False
        return RawStage2Solution(status, delta_k, float(self._x[-1]), time.perf_counter() - t0, iterations)

    def solve(self, H: np.ndarray, G: np.ndarray) -> RawStage2Solution:
        """Solve stage 2 (never raises). The result is NOT verified: see CompensationPolicy."""
        return resolve_failed_native(self, self.solve_native(H, G), lambda: self._fallback.solve(H, G), "fast")


def resolve_failed_native(
    solver: Any, sol: RawStage2Solution, resolve: Callable[[], RawStage2Solution], what: str, stacklevel: int = 3
) -> RawStage2Solution:
    """The compiled solver's answer, or Clarabel's where it ended without a solution (iteration budget,
    rounding trouble: rare); the time and iterations of both count, solver.native_failures counts the cases
    and only the first one warns."""
    if sol.status in _SOLUTION_STATUSES or sol.status == "invalid_input":
        return sol
    if solver.native_failures == 0:
        warnings.warn(
            f"{what} stage-2 solve ended {sol.status}; re-solved with Clarabel (further cases are "
            "counted in native_failures)",
            FastSolverFallbackWarning,
            stacklevel=stacklevel,
        )
    solver.native_failures += 1
    ref = resolve()
    return RawStage2Solution(
        ref.status, ref.delta_k, ref.tau, sol.solve_time_s + ref.solve_time_s, sol.iterations + ref.iterations
    )


@functools.cache
def _warn_fallback_once(reason: str) -> None:
    # the cache makes it once per reason whatever the warnings filters say
    warnings.warn(
        f"stage-2 backend 'fast' unavailable ({reason}); using Clarabel direct", FastSolverFallbackWarning, stacklevel=4
    )


def make_fast_stage2_solver(
    P: np.ndarray,
    n_inputs: int,
    delta: float,
    rho: float,
    *,
    tau_max: float = 1e3,
    loader: Callable[[], NativeStage2Library] = load_native,
) -> FastStage2Solver | ClarabelStage2Solver:
    """The "fast" backend if it can run here, else ClarabelStage2Solver (said once per reason in the log)."""
    try:
        return FastStage2Solver(P, n_inputs, delta, rho, tau_max=tau_max, native=loader())
    except FastSolverUnavailable as exc:
        _warn_fallback_once(str(exc))
        return ClarabelStage2Solver(P, n_inputs, delta, rho, tau_max=tau_max)
