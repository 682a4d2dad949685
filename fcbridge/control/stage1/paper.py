"""Stage 1 as the paper prints it (Sec. 3, eqs. EVP1 and EVP1_2, P = ε_P I), solved and reported honestly::

    EVP1:    min λ  s.t.  L_K = L1 + L1ᵀ + L2 K + Kᵀ L2ᵀ ⪯ λ I
    EVP1_2:  min λ  s.t.  [[L_K, 0, I/ε_P], [*, −λI, 0], [*, *, −λI]] ≺ 0

With L1₂₂ = 0 and zero bottom rows of L2 (the paper's plant), L_K has a zero lower-right block for every K, so
EVP1 cannot reach λ < 0 and EVP1_2 is infeasible (zero_block_reason); each result carries a numpy check.
"""

from __future__ import annotations

import time

import cvxpy as cp
import numpy as np

from fcbridge.control.certificate import symmetric
from fcbridge.control.jacobian import closed_loop_jacobian
from fcbridge.control.stage1.result import (
    CERT_TOL,
    SOLVER,
    STRICT_MARGIN,
    Stage1Result,
    eig_pairs,
    solver_status,
    symmetric_expr,
)

__all__ = ["design_paper_evp1", "design_paper_evp1_hinf", "zero_block_reason"]


def zero_block_reason(L1: np.ndarray, L2: np.ndarray) -> str | None:
    """Why EVP1 cannot give λ < 0 for this (L1, L2), or None if the structure does not force it.

    The lower-right n×n block of L1 + L1ᵀ + L2K + KᵀL2ᵀ is (L1 + L1ᵀ)₂₂ + (L2K)₂₂ + (L2K)₂₂ᵀ; with
    L1₂₂ = 0 and the bottom rows of L2 zero it is 0 for every K, so λ_max ≥ 0.
    """
    n = L1.shape[0] // 2
    if np.allclose(L1[n:, n:], 0.0) and np.allclose(L2[n:, :], 0.0):
        return (
            "the lower-right n×n block of L1 + L1ᵀ + L2 K + Kᵀ L2ᵀ is identically zero for every K "
            "(L1 has a zero bottom-right block and L2 zero bottom rows), so λ_max ≥ 0: with P = ε_P I "
            "no λ < 0 exists and the decay certificate is vacuous"
        )
    return None


def design_paper_evp1(L1: np.ndarray, L2: np.ndarray, eps_p: float = 1.0) -> Stage1Result:
    """Paper EVP1: min λ over K s.t. L1 + L1ᵀ + L2 K + Kᵀ L2ᵀ ⪯ λ I, reported honestly.

    Also re-solves with λ ≤ −1e-6 added to show whether any negative λ exists.
    The "certificate" is P = ε_P I: certificate_ok iff λ_max(Jᵀ + J) < 0 by numpy.
    """
    N, m = L2.shape
    K = cp.Variable((m, N))
    lam = cp.Variable()
    LK = L1 + L1.T + L2 @ K + K.T @ L2.T
    t0 = time.perf_counter()
    prob = cp.Problem(cp.Minimize(lam), [LK << lam * np.eye(N)])
    try:
        prob.solve(solver=SOLVER)
    except cp.error.SolverError as exc:
        return Stage1Result.failed("paper", "EVP1", f"solver_error: {exc}")
    notes: list[str] = []
    reason = zero_block_reason(L1, L2)
    if reason:
        notes.append(reason)
    status = solver_status(prob)
    K_opt = None if K.value is None else np.array(K.value)
    lam_opt = None if lam.value is None else float(lam.value)
    neg = cp.Problem(cp.Minimize(lam), [LK << lam * np.eye(N), lam <= -1e-6])
    try:
        neg.solve(solver=SOLVER)
        notes.append(f"with λ ≤ −1e-6 added the solver reports: {neg.status}")
    except cp.error.SolverError as exc:
        notes.append(f"with λ ≤ −1e-6 added the solver failed: {exc}")
    elapsed = time.perf_counter() - t0
    if K_opt is None or lam_opt is None:
        return Stage1Result.failed(
            "paper", "EVP1", status, P=eps_p * np.eye(N), solve_time_s=elapsed, notes=tuple(notes)
        )
    Kv = K_opt
    J = closed_loop_jacobian(L1, L2, Kv)
    # independent value of the EVP objective for the returned K
    lam_check = float(np.linalg.eigvalsh(symmetric(J + J.T))[-1])
    notes.append(f"independent λ_max(J + Jᵀ) for the returned K: {lam_check:.3e}")
    return Stage1Result(
        mode="paper",
        method="EVP1",
        status=status,
        K=Kv,
        P=eps_p * np.eye(N),
        alpha=None,
        lam=lam_opt,
        certificate_ok=bool(lam_check < -CERT_TOL),
        certificate_max_eig=lam_check,
        eigenvalues=eig_pairs(J),
        solve_time_s=elapsed,
        notes=tuple(notes),
    )


def design_paper_evp1_hinf(L1: np.ndarray, L2: np.ndarray, eps_p: float = 1.0) -> Stage1Result:
    """Paper EVP1_2 as printed: min λ s.t. [[L_K, 0, I/ε_P], [*, −λI, 0], [*, *, −λI]] ≺ 0.

    The strict inequality is imposed with a small margin. Because L_K has a zero lower-right block
    the (1,1) block can never be ≺ 0, so the problem is infeasible for every λ; the result says so.
    """
    N, m = L2.shape
    K = cp.Variable((m, N))
    lam = cp.Variable()
    LK = L1 + L1.T + L2 @ K + K.T @ L2.T
    Z = np.zeros((N, N))
    M = cp.bmat([[LK, Z, np.eye(N) / eps_p], [Z, -lam * np.eye(N), Z], [np.eye(N) / eps_p, Z, -lam * np.eye(N)]])
    t0 = time.perf_counter()
    prob = cp.Problem(cp.Minimize(lam), [symmetric_expr(M) << -STRICT_MARGIN * np.eye(3 * N)])
    notes: list[str] = []
    reason = zero_block_reason(L1, L2)
    if reason:
        notes.append(reason + "; EVP1_2 needs L_K ≺ 0 and is therefore infeasible for every λ")
    try:
        prob.solve(solver=SOLVER)
    except cp.error.SolverError as exc:
        return Stage1Result.failed("paper", "EVP1_2", f"solver_error: {exc}", P=eps_p * np.eye(N), notes=tuple(notes))
    elapsed = time.perf_counter() - t0
    if K.value is None or lam.value is None:
        return Stage1Result.failed(
            "paper", "EVP1_2", solver_status(prob), P=eps_p * np.eye(N), solve_time_s=elapsed, notes=tuple(notes)
        )
    Kv = np.array(K.value)
    J = closed_loop_jacobian(L1, L2, Kv)
    # verify the returned point: the solver's "optimal" is not evidence (SCS once said so wrongly)
    LKv = L1 + L1.T + L2 @ Kv + Kv.T @ L2.T
    Mv = np.block(
        [[LKv, Z, np.eye(N) / eps_p], [Z, -lam.value * np.eye(N), Z], [np.eye(N) / eps_p, Z, -lam.value * np.eye(N)]]
    )
    max_eig = float(np.linalg.eigvalsh(symmetric(Mv))[-1])
    notes.append(f"independent λ_max of the EVP1_2 matrix at the returned point: {max_eig:.3e}")
    status = solver_status(prob)
    if max_eig >= 0:
        status = f"{status}_but_violated"
        notes.append("the solver's returned point violates the EVP1_2 LMI: the reported status is not evidence")
    return Stage1Result(
        "paper",
        "EVP1_2",
        status,
        Kv,
        eps_p * np.eye(N),
        None,
        float(lam.value),
        bool(max_eig < 0),
        max_eig,
        eig_pairs(J),
        hinf_bound=float(lam.value),
        solve_time_s=elapsed,
        notes=tuple(notes),
    )
