"""The paper's EVP2 exactly as printed (paper eq. EVP2, P = ε_P I), and the facts an honest reader needs about it::

    min λ over ΔK  s.t.  ε_P(L2 ΔK + ΔKᵀL2ᵀ + ΔL2 K + KᵀΔL2ᵀ + ΔL1 + ΔL1ᵀ) − ε_Q I ⪯ λ I

whose value is bounded below by −ε_Q (zero lower-right block) and whose minimiser set is
unbounded in ΔK; `paper_evp2` detects and reports that instead of returning an arbitrary ΔK.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from fcbridge.control.certificate import symmetric

__all__ = ["PaperStage2Result", "paper_evp2"]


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
