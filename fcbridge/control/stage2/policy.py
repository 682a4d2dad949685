"""The stage-2 policies: solve, verify independently, else fall back; one per problem, never tied to a backend.

A solution is applied only if numpy confirms it from the tick's data alone (``stage2.verifier``): the
certified rate τ_cert of K + ΔK is ≥ τ_min and every constraint of the problem holds. Otherwise the policy
falls back to the last verified ΔK (re-checked at this state), then to ΔK = 0 if K alone certifies, else
ΔK = 0 reported as uncertified.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from fcbridge.control.certificate import inverse_cholesky_factor
from fcbridge.control.stage2.problems.frozen_time import FrozenTimeProblem
from fcbridge.control.stage2.problems.region import RegionStage2Problem
from fcbridge.control.stage2.solution import RawStage2Solution, Stage2Result, Stage2Solver
from fcbridge.control.stage2.verifier import RegionVerifier, verified_rate

__all__ = ["CompensationPolicy", "RegionCompensationPolicy", "VerifiedFallbackPolicy"]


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
    """The frozen-time problem every tick: ``solver.solve(H, G)``, verified with ``verified_rate`` (box, and the
    norm bound when the problem has it), fallbacks."""

    def __init__(
        self,
        solver: Stage2Solver,
        problem: FrozenTimeProblem,
        tau_min: float = 1e-3,
        *,
        budget_s: float | None = None,
    ) -> None:
        super().__init__(tau_min, budget_s)
        self._solver, self._pr = solver, problem
        self._Li = inverse_cholesky_factor(problem.P)
        if self._Li is None:
            raise ValueError("P must be symmetric positive definite")

    @property
    def problem(self) -> FrozenTimeProblem:
        return self._pr

    def step(self, J: np.ndarray, L2: np.ndarray) -> Stage2Result:
        """One tick: J = J_K(x,u) : (2n, 2n), L2 = L2(x,u) : (2n, m)."""
        pr = self._pr
        zero = np.zeros((pr.n_inputs, pr.n_state))
        if not pr.valid(J, L2):
            return Stage2Result("invalid_input", "zero_uncertified", zero, float("-inf"), math.nan, False, 0.0)
        H, G = pr.tick_data(J, L2)
        P, delta, Li, K, k_max = pr.P, pr.delta, self._Li, pr.K, pr.k_max
        # ΔK = 0 in the verifier reproduces the rate of K alone exactly (H + 0 + 0 = H)
        return self._decide(
            lambda: self._solver.solve(H, G), lambda dk: verified_rate(H, G, P, dk, delta, Li, K=K, k_max=k_max), zero
        )


class RegionCompensationPolicy(VerifiedFallbackPolicy):
    """Stage 2 inside the saturation region: ``solver.solve(J, L2)``, verified with RegionVerifier, fallbacks.

    Same call, fallbacks and counters as CompensationPolicy; Stage2Result.tau is the verified sector
    rate of K + ΔK (the rows, the norm and the box must hold as well, else the answer is rejected).
    """

    def __init__(
        self,
        solver: Stage2Solver,
        problem: RegionStage2Problem,
        tau_min: float = 1e-3,
        *,
        budget_s: float | None = None,
    ) -> None:
        super().__init__(tau_min, budget_s)
        self._solver, self._pr = solver, problem
        self._verifier = RegionVerifier(problem)
        # a backend for this very problem that takes the tick's shared sector terms (fast) is called without
        # checking (J, L2) again (step() has) and without recomputing them
        with_terms = getattr(solver, "solve_with_terms", None)
        self._solve_terms = with_terms if getattr(solver, "problem", None) is problem else None

    @property
    def problem(self) -> RegionStage2Problem:
        return self._pr

    def step(self, J: np.ndarray, L2: np.ndarray) -> Stage2Result:
        """One tick: J = J_K(x,u) : (N, N), L2 = L2(x,u) : (N, m)."""
        pr = self._pr
        zero = np.zeros((pr.n_inputs, pr.n_state))
        if not pr.valid(J, L2):
            return Stage2Result("invalid_input", "zero_uncertified", zero, float("-inf"), math.nan, False, 0.0)
        verifier = self._verifier
        PL2, Q = verifier.sector_terms(L2)
        with_terms = self._solve_terms
        if with_terms is not None:
            solve = lambda: with_terms(J, L2, PL2, Q)  # noqa: E731
        else:
            solve = lambda: self._solver.solve(J, L2)  # noqa: E731
        return self._decide(solve, lambda dk: verifier.rate(J, L2, dk, Q), zero)
