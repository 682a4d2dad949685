"""The region policy for the error-dependent objectives: build the tick's objective, solve, verify, fall back.

The verifier, the fallbacks and the counters are RegionCompensationPolicy's (its ``problem`` is the region
problem, so a certified tick means what it means with the decay objective); only the solver call differs:
it gets the tick's QuadraticObjective, built from ẽ = ξ̂ (stage2.problems.tracking).
"""

from __future__ import annotations

import math

import numpy as np

from fcbridge.control.stage2.policy import RegionCompensationPolicy
from fcbridge.control.stage2.problems.tracking import QuadraticObjective, TrackingProblem
from fcbridge.control.stage2.solution import Stage2Result

__all__ = ["TrackingCompensationPolicy"]


class TrackingCompensationPolicy(RegionCompensationPolicy):
    """``step(J, L2, xi)``: the tracking objective at ẽ = ξ̂ : (N,), solved by ``solver.solve(J, L2, objective)``.

    ``last_objective`` is the objective of the last call (None before the first valid one).
    """

    def __init__(
        self, solver, problem: TrackingProblem, tau_min: float = 1e-3, *, budget_s: float | None = None
    ) -> None:
        if problem.tau_floor < tau_min:
            raise ValueError(f"the problem's τ floor {problem.tau_floor} is below the policy's τ_min {tau_min}")
        super().__init__(solver, problem.base, tau_min, budget_s=budget_s)
        self._tracking = problem
        self._solve_terms = None  # the solver takes an objective, never the region backends' shared terms
        # a backend that builds the same objective faster (the compiled horizon form) offers it as .objective
        self._objective = getattr(solver, "objective", problem.objective)
        # and one for this very problem that takes the tick's shared sector terms (fast) gets them
        with_terms = getattr(solver, "solve_with_terms", None)
        self._tracking_terms = with_terms if getattr(solver, "problem", None) is problem else None
        self.last_objective: QuadraticObjective | None = None

    @property
    def tracking_problem(self) -> TrackingProblem:
        return self._tracking

    def step(self, J: np.ndarray, L2: np.ndarray, xi: np.ndarray | None = None) -> Stage2Result:
        """One tick: J : (N, N), L2 : (N, m), ξ̂ : (N,) the certificate state estimate."""
        base = self._tracking.base
        zero = np.zeros((base.n_inputs, base.n_state))
        ok = isinstance(xi, np.ndarray) and xi.shape == (base.n_state,) and bool(np.isfinite(xi).all())
        if not (ok and base.valid(J, L2)):
            return Stage2Result("invalid_input", "zero_uncertified", zero, float("-inf"), math.nan, False, 0.0)
        objective = self._objective(J, L2, xi)
        self.last_objective = objective
        verifier = self._verifier
        PL2, Q = verifier.sector_terms(L2)
        with_terms = self._tracking_terms
        if with_terms is not None:
            solve = lambda: with_terms(J, L2, objective, PL2, Q)  # noqa: E731
        else:
            solve = lambda: self._solver.solve(J, L2, objective)  # noqa: E731
        return self._decide(solve, lambda dk: verifier.rate(J, L2, dk, Q), zero)
