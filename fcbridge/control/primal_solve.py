"""A cvxpy problem solved for its primal answer only: Problem.solve's solver data and solver calls, no dual recovery."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np

__all__ = ["PrimalSolution", "solve_primal"]


@dataclass(frozen=True, slots=True)
class PrimalSolution:
    """status: cvxpy's status name ("optimal", "infeasible", ...); values: variable id → its value (empty when the
    solver returned no point)."""

    status: str
    values: dict[int, np.ndarray]

    def value(self, var: cp.Variable) -> np.ndarray | None:
        return self.values.get(var.id)


class _WithoutDual:
    """The solver's answer with its dual z left out: cvxpy's chain inverts a solution without duals by skipping
    their recovery (for PSD constraints the unpacking of every dual matrix, the larger part of a small SDP's
    post-processing). The attributes are those cvxpy's Clarabel interface reads."""

    __slots__ = ("x", "z", "s", "status", "obj_val", "solve_time", "iterations")

    def __init__(self, raw: Any) -> None:
        self.x, self.z, self.s = raw.x, None, raw.s
        self.status, self.obj_val = raw.status, raw.obj_val
        self.solve_time, self.iterations = raw.solve_time, raw.iterations


def solve_primal(problem: cp.Problem, solver: str, warm_start: bool) -> PrimalSolution:
    """problem.solve(solver=solver, warm_start=warm_start) for the primal variables alone.

    The steps of Problem.solve through its documented lower-level API (get_problem_data, then the chain's
    solve_via_data with the problem's own solver cache, so warm_start reuses the same solver object), except
    that the solution is inverted without its dual: cvxpy has no switch to skip the dual recovery, and a design
    that never reads a dual pays ≈ 3 ms per small SDP for it. The same solver data, solver and settings, so the
    primal values have the bits Problem.solve gives them. The problem's own status and variable values are not
    set. Raises cvxpy.error.SolverError when the solver fails, as Problem.solve does."""
    data, chain, inverse = problem.get_problem_data(solver, solver_opts={})
    raw = chain.solve_via_data(problem, data, warm_start=warm_start, verbose=False, solver_opts={})
    try:
        solution = chain.invert(_WithoutDual(raw), inverse)
    except (AttributeError, TypeError, KeyError, IndexError):
        # a cvxpy whose solver interface reads more of the answer than _WithoutDual carries: the full inversion
        # (the same primal values, with the duals), never a failed design
        solution = chain.invert(raw, inverse)
    if solution.status in cp.settings.ERROR:
        raise cp.error.SolverError(f"Solver '{solver}' failed.")
    return PrimalSolution(str(solution.status), dict(solution.primal_vars))
