"""What every stage-2 backend and policy share: the Stage2Solver protocol, its raw answer and the tick's decision."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = ["SOLUTION_STATUSES", "RawStage2Solution", "Stage2Result", "Stage2Solver"]

#: Statuses whose ΔK a backend returns (the policy still verifies it); every other status carries ΔK = 0.
SOLUTION_STATUSES = frozenset({"solved", "almost_solved"})


@dataclass(frozen=True, slots=True)
class RawStage2Solution:
    """Unverified result of one stage-2 solve.

    status: "solved", "almost_solved", or why there is no solution ("infeasible", "max_iterations",
    "numerical_error", "solver_error", "invalid_input", …); delta_k : (m, N) the solver's ΔK for a solution
    status, zeros otherwise; tau: the claimed rate τ (nan without a solution); solve_time_s: wall time of the
    whole call; iterations: interior-point iterations (0 if no solver ran).
    """

    status: str
    delta_k: np.ndarray
    tau: float
    solve_time_s: float
    iterations: int


class Stage2Solver(Protocol):
    """A stage-2 backend for one problem: the tick's two arrays in, an unverified RawStage2Solution out, never raises.

    The arrays are those the problem names: (H, G) = (JᵀP + PJ, PL2) for the frozen-time problem,
    (J, L2) for the region problem; both (N, N) and (N, m).
    """

    def solve(self, a: np.ndarray, b: np.ndarray, /) -> RawStage2Solution: ...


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
