"""The stage-2 backends' registry: (problem kind, backend name) → a factory of the Stage2Solver for that problem.

A backend is one module here plus one line per problem kind it solves; a problem kind is one module in
``stage2.problems`` plus its lines. The factories import their module when called, so a daemon loads only the
backend it flies (and never cvxpy for a direct backend).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fcbridge.control.stage2.solution import Stage2Solver

__all__ = ["BACKENDS", "backend_names", "make_solver"]


def _frozen_clarabel(pr: Any) -> Stage2Solver:
    from fcbridge.control.stage2.backends.clarabel_backend import ClarabelStage2Solver

    return ClarabelStage2Solver(pr.P, pr.n_inputs, pr.delta, pr.rho, tau_max=pr.tau_max, K=pr.K, k_max=pr.k_solve)


def _frozen_fast(pr: Any) -> Stage2Solver:
    from fcbridge.control.stage2.backends.native_frozen_time import make_fast_bounded_solver, make_fast_stage2_solver

    if pr.K is not None:  # the norm bound: the compiled barrier method the region problem uses
        return make_fast_bounded_solver(pr)
    return make_fast_stage2_solver(pr.P, pr.n_inputs, pr.delta, pr.rho, tau_max=pr.tau_max)


def _frozen_cvxpy(pr: Any) -> Stage2Solver:
    from fcbridge.control.stage2.backends.cvxpy_backend import CvxpyStage2Solver

    return CvxpyStage2Solver(pr.P, pr.n_inputs, pr.delta, pr.rho, tau_max=pr.tau_max, K=pr.K, k_max=pr.k_solve)


def _frozen_rebuild(pr: Any) -> Stage2Solver:
    from fcbridge.control.stage2.backends.cvxpy_backend import RebuiltStage2Solver

    return RebuiltStage2Solver(pr.P, pr.n_inputs, pr.delta, pr.rho, tau_max=pr.tau_max, K=pr.K, k_max=pr.k_solve)


def _region_clarabel(pr: Any) -> Stage2Solver:
    from fcbridge.control.stage2.backends.clarabel_region import ClarabelRegionStage2Solver

    return ClarabelRegionStage2Solver(pr)


def _region_fast(pr: Any) -> Stage2Solver:
    from fcbridge.control.stage2.backends.native_region import make_fast_region_solver

    return make_fast_region_solver(pr)


def _region_cvxpy(pr: Any) -> Stage2Solver:
    from fcbridge.control.stage2.backends.cvxpy_backend import CvxpyRegionStage2Solver

    return CvxpyRegionStage2Solver(pr)


def _region_rebuild(pr: Any) -> Stage2Solver:
    from fcbridge.control.stage2.backends.cvxpy_backend import RebuiltRegionStage2Solver

    return RebuiltRegionStage2Solver(pr)


def _tracking_clarabel(pr: Any) -> Stage2Solver:
    from fcbridge.control.stage2.backends.tracking_clarabel import ClarabelTrackingSolver

    return ClarabelTrackingSolver(pr)


def _tracking_fast(pr: Any) -> Stage2Solver:
    from fcbridge.control.stage2.backends.native_tracking import make_fast_tracking_solver

    return make_fast_tracking_solver(pr)


def _tracking_cvxpy(pr: Any) -> Stage2Solver:
    from fcbridge.control.stage2.backends.tracking_cvxpy import CvxpyTrackingSolver

    return CvxpyTrackingSolver(pr)


#: (problem.kind, backend name) → factory(problem). "fast" falls back to Clarabel (warned once) where the
#: compiled library cannot run; "rebuild" builds a fresh cvxpy problem per call (benchmarks, cross-checks).
BACKENDS: dict[tuple[str, str], Callable[[Any], Stage2Solver]] = {
    ("frozen_time", "clarabel"): _frozen_clarabel,
    ("frozen_time", "fast"): _frozen_fast,
    ("frozen_time", "cvxpy"): _frozen_cvxpy,
    ("frozen_time", "rebuild"): _frozen_rebuild,
    ("region", "clarabel"): _region_clarabel,
    ("region", "fast"): _region_fast,
    ("region", "cvxpy"): _region_cvxpy,
    ("region", "rebuild"): _region_rebuild,
    ("tracking", "clarabel"): _tracking_clarabel,
    ("tracking", "fast"): _tracking_fast,
    ("tracking", "cvxpy"): _tracking_cvxpy,
    ("tracking", "rebuild"): _tracking_cvxpy,
}


def backend_names(kind: str) -> tuple[str, ...]:
    """The backends registered for a problem kind, in registry order."""
    return tuple(name for k, name in BACKENDS if k == kind)


def make_solver(problem: Any, backend: str) -> Stage2Solver:
    """The backend named like compensation.backend for this problem (its ``kind`` picks the registry rows)."""
    factory = BACKENDS.get((problem.kind, backend))
    if factory is None:
        names = ", ".join(backend_names(problem.kind))
        raise ValueError(f"unknown stage-2 backend {backend!r} for the {problem.kind} problem; expected {names}")
    return factory(problem)
