"""What every stage-1 design returns (Stage1Result) and what the designs share: solver, tolerances, helpers."""

from __future__ import annotations

from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

__all__ = ["CERT_TOL", "SOLVER", "STRICT_MARGIN", "Stage1Result", "eig_pairs", "solver_status", "symmetric_expr"]

SOLVER = "CLARABEL"
# LMI margin for "strict" inequalities: a solver only ever returns ⪯, never ≺.
STRICT_MARGIN = 1e-7
CERT_TOL = 1e-6


@dataclass(frozen=True, slots=True)
class Stage1Result:
    """A stage-1 design and its independent check.

    K : (m, 2n) = (Kp | Ki); P : (2n, 2n) or None (paper modes report ε_P I as P).
    alpha: certified decay rate (sound); lam: the EVP value λ (paper).
    certificate_ok: from numpy eigenvalues, never from the solver status.
    """

    mode: str
    method: str
    status: str
    K: np.ndarray | None
    P: np.ndarray | None
    alpha: float | None
    lam: float | None
    certificate_ok: bool
    certificate_max_eig: float | None
    eigenvalues: np.ndarray | None
    hinf_bound: float | None = None
    solve_time_s: float = 0.0
    notes: tuple[str, ...] = field(default_factory=tuple)

    @classmethod
    def failed(
        cls,
        mode: str,
        method: str,
        status: str,
        *,
        P: np.ndarray | None = None,
        alpha: float | None = None,
        solve_time_s: float = 0.0,
        notes: tuple[str, ...] = (),
    ) -> Stage1Result:
        """A design that returned no K: nothing certified, no eigenvalues."""
        return cls(
            mode, method, status, None, P, alpha, None, False, None, None, solve_time_s=solve_time_s, notes=notes
        )


def eig_pairs(J: np.ndarray) -> np.ndarray:
    """Eigenvalues of J sorted by real part, then imaginary part (a stable order to report and compare)."""
    ev = np.linalg.eigvals(J)
    return ev[np.lexsort((ev.imag, ev.real))]


def solver_status(problem: cp.Problem) -> str:
    """cvxpy's status of the last solve, as a plain string."""
    return str(problem.status)


def symmetric_expr(M: cp.Expression) -> cp.Expression:
    """(M + Mᵀ)/2 for a cvxpy expression (makes the PSD constraint's symmetry explicit)."""
    return 0.5 * (M + M.T)
