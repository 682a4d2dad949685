"""The closed-loop error Jacobian J_K = L1 + L2 K of the velocity-form MIMO PID (paper eq. for J̃_K)."""

from __future__ import annotations

import numpy as np

__all__ = ["SingularFeedthroughError", "closed_loop_blocks", "closed_loop_jacobian", "join_gains"]

# I + B Kd with a condition number beyond this is treated as singular: its inverse would
# amplify rounding into the Jacobian and make every certificate meaningless.
_MAX_COND = 1e10


class SingularFeedthroughError(ValueError):
    """I(Kd) = I + B Kd is singular (or numerically so): the velocity-form model does not exist."""


def closed_loop_blocks(A: np.ndarray, B: np.ndarray, Kd: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """L1, L2 of the error dynamics ẽ̇ = (L1 + L2 K) ẽ, ẽ = (ė, e).

    With I(Kd) = I + B Kd::

        L1 = [[I(Kd)⁻¹ A, 0], [I, 0]]      : (2n, 2n)
        L2 = [[−I(Kd)⁻¹ B], [0]]           : (2n, m)

    A : (n, n), B : (n, m), Kd : (m, n) or None (= 0).
    Raises SingularFeedthroughError when I(Kd) is singular.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n, m = B.shape
    if A.shape != (n, n):
        raise ValueError(f"A must be ({n}, {n}), got {A.shape}")
    if Kd is None or not np.any(Kd):
        inv_a, inv_b = A, B
    else:
        Kd = np.asarray(Kd, dtype=float)
        if Kd.shape != (m, n):
            raise ValueError(f"Kd must be ({m}, {n}), got {Kd.shape}")
        ikd = np.eye(n) + B @ Kd
        if not np.all(np.isfinite(ikd)) or np.linalg.cond(ikd) > _MAX_COND:
            raise SingularFeedthroughError("I + B Kd is singular; choose a different Kd")
        # solve instead of inv: I(Kd)⁻¹ [A B]
        sol = np.linalg.solve(ikd, np.hstack([A, B]))
        inv_a, inv_b = sol[:, :n], sol[:, n:]
    L1 = np.zeros((2 * n, 2 * n))
    L1[:n, :n] = inv_a
    L1[n:, :n].flat[:: n + 1] = 1.0  # the identity block, without building np.eye(n) every tick
    L2 = np.zeros((2 * n, m))
    L2[:n, :] = -inv_b
    return L1, L2


def closed_loop_jacobian(L1: np.ndarray, L2: np.ndarray, K: np.ndarray) -> np.ndarray:
    """J_K = L1 + L2 K : (2n, 2n), with K = (Kp | Ki) : (m, 2n)."""
    return L1 + L2 @ K


def join_gains(Kp: np.ndarray, Ki: np.ndarray) -> np.ndarray:
    """K = (Kp | Ki) : (m, 2n)."""
    return np.hstack([np.asarray(Kp, dtype=float), np.asarray(Ki, dtype=float)])
