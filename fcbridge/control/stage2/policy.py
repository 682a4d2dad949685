"""Stage 2: the online gain compensation ΔK at the current state, verified before it may be applied.

Sound problem (docs/design.md §4), P fixed from stage 1, at the current (x, u)::

    H = J_K(x,u)ᵀ P + P J_K(x,u),   G = P L2(x,u)
    maximise τ − ρ‖ΔK‖²_F  s.t.  H + G ΔK + ΔKᵀ Gᵀ + τ P ⪯ 0,  |ΔK_ij| ≤ δ

A solution is applied only if numpy confirms, from (H, G, P, ΔK) alone, that the certified rate
τ_cert = −λ_max(P^{-½}(H + GΔK + ΔKᵀGᵀ)P^{-½}) is ≥ τ_min and the box holds. Otherwise the policy
falls back to the last verified ΔK (re-checked at this state), then to ΔK = 0 if K alone
certifies, else ΔK = 0 reported as uncertified.

Paper-faithful EVP2 (paper eq. EVP2, P = ε_P I)::

    min λ over ΔK  s.t.  ε_P(L2 ΔK + ΔKᵀL2ᵀ + ΔL2 K + KᵀΔL2ᵀ + ΔL1 + ΔL1ᵀ) − ε_Q I ⪯ λ I

whose value is bounded below by −ε_Q (zero lower-right block) and whose minimiser set is
unbounded in ΔK; `paper_evp2` detects and reports that instead of returning an arbitrary ΔK.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import cvxpy as cp
import numpy as np

from fcbridge.control.certificate import (
    certified_decay_rate,
    certified_decay_rate_factored,
    inverse_cholesky_factor,
    symmetric,
)
from fcbridge.control.stage2.backends.clarabel_backend import ClarabelStage2Solver, RawStage2Solution

__all__ = [
    "Stage2Solver",
    "CvxpyStage2Solver",
    "RebuiltStage2Solver",
    "Stage2Result",
    "CompensationPolicy",
    "VerifiedFallbackPolicy",
    "PaperStage2Result",
    "paper_evp2",
    "make_stage2_solver",
    "verified_rate",
]


class Stage2Solver(Protocol):
    """A stage-2 backend: data (H, G) in, an unverified RawStage2Solution out, never raises."""

    def solve(self, H: np.ndarray, G: np.ndarray) -> RawStage2Solution: ...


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


class CvxpyStage2Solver:
    """The sound stage-2 problem as a DPP cvxpy Problem: built once, H and G are Parameters."""

    def __init__(
        self, P: np.ndarray, n_inputs: int, delta: float, rho: float, *, tau_max: float = 1e3, solver: str = "CLARABEL"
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
            [0.5 * (lmi + lmi.T) << 0, cp.abs(self._dK) <= delta, self._tau <= tau_max],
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

    def __init__(self, P: np.ndarray, n_inputs: int, delta: float, rho: float, *, tau_max: float = 1e3) -> None:
        self._P, self._m, self._delta, self._rho, self._tau_max = P, n_inputs, delta, rho, tau_max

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
            [0.5 * (lmi + lmi.T) << 0, cp.abs(dK) <= self._delta, tau <= self._tau_max],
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


def make_stage2_solver(backend: str, P: np.ndarray, n_inputs: int, delta: float, rho: float) -> Stage2Solver:
    """The stage-2 backend named in the config: "clarabel" (direct, default), "fast" (compiled, falls back
    to Clarabel when unavailable), "cvxpy" (DPP) or "rebuild"."""
    if backend == "clarabel":
        return ClarabelStage2Solver(P, n_inputs, delta, rho)
    if backend == "fast":
        from fcbridge.control.stage2.backends.native import make_fast_stage2_solver

        return make_fast_stage2_solver(P, n_inputs, delta, rho)
    if backend == "cvxpy":
        return CvxpyStage2Solver(P, n_inputs, delta, rho)
    if backend == "rebuild":
        return RebuiltStage2Solver(P, n_inputs, delta, rho)
    raise ValueError(f"unknown stage-2 backend {backend!r}; expected clarabel, fast, cvxpy or rebuild")


def verified_rate(
    H: np.ndarray, G: np.ndarray, P: np.ndarray, delta_k: np.ndarray, delta: float, P_factor: np.ndarray | None = None
) -> float:
    """Independent numpy certificate of a candidate ΔK: τ_cert with H + GΔK + ΔKᵀGᵀ + τ_cert P ⪯ 0.

    Returns −inf if ΔK is non-finite, has the wrong shape, or leaves the box |ΔK_ij| ≤ δ.
    P_factor: L⁻¹ of P = LLᵀ if already known (P is fixed for a policy's life).
    """
    if delta_k.shape != (G.shape[1], H.shape[0]) or not np.all(np.isfinite(delta_k)):
        return float("-inf")
    if np.any(np.abs(delta_k) > delta * (1.0 + 1e-9) + 1e-12):
        return float("-inf")
    GdK = G @ delta_k
    if P_factor is not None:
        return certified_decay_rate_factored(H + GdK + GdK.T, P_factor)
    return certified_decay_rate(H + GdK + GdK.T, P)


@dataclass(frozen=True, slots=True)
class Stage2Result:
    """The compensation decided for one tick.

    status: the solver's status (or "invalid_input"); source: where the applied ΔK came from
    ("solver", "last_verified", "zero", "zero_uncertified"); delta_k : (m, 2n) applied;
    tau: the independently certified rate of K + ΔK at this state (−inf if none);
    tau_solver: what the solver claimed; verified: tau ≥ τ_min for the applied ΔK.
    """

    status: str
    source: str
    delta_k: np.ndarray
    tau: float
    tau_solver: float
    verified: bool
    solve_time_s: float


class VerifiedFallbackPolicy:
    """The decision rule every stage-2 policy shares: solve, verify independently, else fall back.

    A subclass supplies the data for one tick: a call of its solver and an independent verifier
    ``verify(ΔK) -> τ_cert`` (−inf when ΔK fails any check). The answer is applied when
    τ_cert ≥ τ_min; otherwise the last verified ΔK re-checked at this state, then ΔK = 0 if K alone
    passes, else ΔK = 0 reported as uncertified. Counters: solver exceptions, answers over the time
    budget, answers failing verification, ticks that fell back.
    """

    def __init__(self, tau_min: float, budget_s: float | None) -> None:
        if not (np.isfinite(tau_min) and tau_min > 0):
            raise ValueError(f"tau_min must be finite and > 0, got {tau_min}")
        if budget_s is not None and not (np.isfinite(budget_s) and budget_s > 0):
            raise ValueError(f"budget_s must be finite and > 0, got {budget_s}")
        self._tau_min, self._budget_s = tau_min, budget_s
        self._last: np.ndarray | None = None
        self.exceptions = 0
        self.overruns = 0
        self.rejected = 0
        self.fallbacks = 0

    def reset(self) -> None:
        self._last = None

    @property
    def last_verified(self) -> np.ndarray | None:
        return None if self._last is None else self._last.copy()

    def _decide(
        self, solve: Callable[[], RawStage2Solution], verify: Callable[[np.ndarray], float], zero: np.ndarray
    ) -> Stage2Result:
        """One tick's decision from a solver call and a verifier (see the class docstring)."""
        t0 = time.perf_counter()
        try:
            raw = solve()
        except Exception as exc:  # noqa: BLE001 - a solver must never take the tick down with it
            self.exceptions += 1
            raw = RawStage2Solution(f"exception: {type(exc).__name__}", zero, math.nan, time.perf_counter() - t0, 0)
        if self._budget_s is not None and raw.solve_time_s > self._budget_s:
            # too late to use in real time: the tick flies the last verified gains instead
            self.overruns += 1
            raw = RawStage2Solution("overrun", zero, math.nan, raw.solve_time_s, raw.iterations)
        if raw.status in ("solved", "almost_solved"):
            tau = verify(raw.delta_k)
            if tau >= self._tau_min:
                self._last = np.array(raw.delta_k, copy=True)
                return Stage2Result(raw.status, "solver", self._last.copy(), tau, raw.tau, True, raw.solve_time_s)
            self.rejected += 1
        self.fallbacks += 1
        if self._last is not None:
            tau = verify(self._last)
            if tau >= self._tau_min:
                return Stage2Result(
                    raw.status, "last_verified", self._last.copy(), tau, raw.tau, True, raw.solve_time_s
                )
        tau0 = verify(zero)
        if tau0 >= self._tau_min:
            return Stage2Result(raw.status, "zero", zero, tau0, raw.tau, True, raw.solve_time_s)
        return Stage2Result(raw.status, "zero_uncertified", zero, tau0, raw.tau, False, raw.solve_time_s)


class CompensationPolicy(VerifiedFallbackPolicy):
    """Runs the stage-2 solver every tick, verifies the answer, and falls back safely."""

    def __init__(
        self, solver: Stage2Solver, P: np.ndarray, delta: float, tau_min: float = 1e-3, *, budget_s: float | None = None
    ) -> None:
        super().__init__(tau_min, budget_s)
        self._solver, self._P, self._delta = solver, P, delta
        self._Li = inverse_cholesky_factor(P)
        if self._Li is None:
            raise ValueError("P must be symmetric positive definite")

    def step(self, J: np.ndarray, L2: np.ndarray) -> Stage2Result:
        """One tick: J = J_K(x,u) : (2n, 2n), L2 = L2(x,u) : (2n, m)."""
        N, m = L2.shape
        zero = np.zeros((m, N))
        if not (J.shape == (N, N) and np.all(np.isfinite(J)) and np.all(np.isfinite(L2))):
            return Stage2Result("invalid_input", "zero_uncertified", zero, float("-inf"), math.nan, False, 0.0)
        P = self._P
        H = symmetric(J.T @ P + P @ J)
        G = P @ L2
        # ΔK = 0 in the verifier reproduces the rate of K alone exactly (H + 0 + 0 = H)
        return self._decide(
            lambda: self._solver.solve(H, G), lambda dk: verified_rate(H, G, P, dk, self._delta, self._Li), zero
        )


@dataclass(frozen=True, slots=True)
class PaperStage2Result:
    """Paper EVP2 as printed, with what an honest reader needs to know about its answer."""

    status: str
    lam: float | None
    delta_k: np.ndarray | None
    lower_bound: float
    at_lower_bound: bool
    argmin_unbounded: bool
    independent_max_eig: float | None
    notes: tuple[str, ...]


def _evp2_matrix(L1, L2, L1_0, L2_0, K, dK, eps_p, eps_q):
    dL1, dL2 = L1 - L1_0, L2 - L2_0
    N = L1.shape[0]
    return eps_p * (L2 @ dK + (L2 @ dK).T + dL2 @ K + (dL2 @ K).T + dL1 + dL1.T) - eps_q * np.eye(N)


def paper_evp2(
    L1: np.ndarray,
    L2: np.ndarray,
    L1_0: np.ndarray,
    L2_0: np.ndarray,
    K: np.ndarray,
    eps_p: float = 1.0,
    eps_q: float = 1.0,
    probe_bound: float = 1e4,
) -> PaperStage2Result:
    """Solve the paper's EVP2 exactly as printed and probe whether its minimiser is unique.

    After min λ, a second problem maximises a fixed linear functional of ΔK over the optimal set
    {ΔK : matrix ⪯ (λ* + tol) I, |ΔK| ≤ probe_bound}; reaching the probe bound means the set of
    minimisers is unbounded, so the ΔK a solver returns is arbitrary.
    """
    N, m = L2.shape
    dK = cp.Variable((m, N))
    lam = cp.Variable()
    dL1, dL2 = L1 - L1_0, L2 - L2_0
    M = eps_p * (L2 @ dK + dK.T @ L2.T + dL2 @ K + K.T @ dL2.T + dL1 + dL1.T) - eps_q * np.eye(N)
    prob = cp.Problem(cp.Minimize(lam), [0.5 * (M + M.T) << lam * np.eye(N)])
    notes: list[str] = []
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver="CLARABEL")
    except cp.error.SolverError as exc:
        return PaperStage2Result(f"solver_error: {exc}", None, None, -eps_q, False, False, None, ())
    if dK.value is None or lam.value is None:
        return PaperStage2Result(str(prob.status), None, None, -eps_q, False, False, None, ())
    lam_star = float(lam.value)
    dK_star = np.array(dK.value)
    max_eig = float(np.linalg.eigvalsh(symmetric(_evp2_matrix(L1, L2, L1_0, L2_0, K, dK_star, eps_p, eps_q)))[-1])
    n = N // 2
    at_lb = abs(lam_star + eps_q) <= 1e-6 * max(1.0, eps_q)
    notes.append(
        f"λ* = {lam_star:.6g}; the lower-right {n}×{n} block of the EVP2 matrix is −ε_Q I for every ΔK, "
        f"so λ ≥ −ε_Q = {-eps_q:g}"
    )
    tol = 1e-6 * max(1.0, abs(lam_star))
    # probe along a fixed direction (all-ones): unbounded optimal set ⇒ the probe hits its box
    probe = cp.Problem(
        cp.Maximize(cp.sum(dK)),
        [0.5 * (M + M.T) << (lam_star + tol) * np.eye(N), cp.abs(dK) <= probe_bound, lam == lam_star + tol],
    )
    unbounded = False
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            probe.solve(solver="CLARABEL")
        if dK.value is not None and float(np.max(np.abs(dK.value))) >= 0.99 * probe_bound:
            unbounded = True
            notes.append(
                f"the set of minimisers is unbounded: a ΔK with max|ΔK_ij| = {float(np.max(np.abs(dK.value))):.3g} "
                f"attains the same λ*; the returned ΔK is arbitrary and is not applied"
            )
    except cp.error.SolverError:
        notes.append("the unboundedness probe failed to solve")
    return PaperStage2Result(str(prob.status), lam_star, dK_star, -eps_q, at_lb, unbounded, max_eig, tuple(notes))
