"""Independent numpy checks of Lyapunov decay certificates: no solver is trusted without these."""

from __future__ import annotations

import math

import numpy as np

try:
    # the LAPACK kernel np.linalg.eigvalsh calls for one real matrix (lower triangle), without its ≈ 4 µs of
    # argument checks and errstate: on success the kernel clears the FP flags, so the result is the same bits.
    # It is numpy's private module: a numpy without it gets the public function (same values, slower).
    from numpy.linalg import _umath_linalg

    _EIGVALSH_LO = _umath_linalg.eigvalsh_lo
except (ImportError, AttributeError):  # pragma: no cover - depends on the numpy release
    _EIGVALSH_LO = None

__all__ = [
    "symmetric",
    "lyapunov_residual_max_eig",
    "certified_decay_rate",
    "is_positive_definite",
    "inverse_cholesky_factor",
    "certified_decay_rate_factored",
    "max_eigvalsh",
]


def symmetric(M: np.ndarray) -> np.ndarray:
    """(M + Mᵀ)/2."""
    return 0.5 * (M + M.T)


def is_positive_definite(P: np.ndarray, min_eig: float = 0.0) -> bool:
    """True iff P is finite, symmetric to rounding, and λ_min(P) > min_eig."""
    if not np.all(np.isfinite(P)):
        return False
    if not np.allclose(P, P.T, rtol=1e-9, atol=1e-12 * max(1.0, float(np.abs(P).max()))):
        return False
    return bool(np.linalg.eigvalsh(symmetric(P))[0] > min_eig)


def lyapunov_residual_max_eig(J: np.ndarray, P: np.ndarray, alpha: float) -> float:
    """λ_max(Jᵀ P + P J + 2 α P): ≤ 0 certifies V = ẽᵀPẽ decays with V̇ ≤ −2αV.

    J, P : (N, N). Returns +inf on non-finite input.
    """
    M = J.T @ P + P @ J + 2.0 * alpha * P
    if not np.all(np.isfinite(M)):
        return float("inf")
    return float(np.linalg.eigvalsh(symmetric(M))[-1])


def certified_decay_rate(M: np.ndarray, P: np.ndarray) -> float:
    """The largest τ with M + τ P ⪯ 0, i.e. τ = −λ_max(L⁻¹ M L⁻ᵀ) with P = L Lᵀ.

    For M = Jᵀ P + P J this is the rate τ in V̇ ≤ −τ V for V = ẽᵀ P ẽ (frozen J).
    M, P : (N, N) symmetric, P ≻ 0. Returns −inf when the check cannot be made.
    """
    if not np.all(np.isfinite(P)):
        return float("-inf")
    Li = inverse_cholesky_factor(P)
    return float("-inf") if Li is None else certified_decay_rate_factored(M, Li)


def inverse_cholesky_factor(P: np.ndarray) -> np.ndarray | None:
    """L⁻¹ with P = L Lᵀ (P ≻ 0), or None if P is not positive definite. Computed once per P."""
    try:
        L = np.linalg.cholesky(symmetric(P))
    except np.linalg.LinAlgError:
        return None
    return np.linalg.solve(L, np.eye(L.shape[0]))


def max_eigvalsh(S: np.ndarray) -> float:
    """λ_max of a finite symmetric float64 S : (k, k), exactly np.linalg.eigvalsh(S)[-1] (the same kernel).

    A kernel that does not converge returns NaN; np.linalg.eigvalsh then raises its LinAlgError as before.
    """
    if _EIGVALSH_LO is None:
        return float(np.linalg.eigvalsh(S)[-1])
    lam = float(_EIGVALSH_LO(S, signature="d->d")[-1])
    if math.isnan(lam):
        return float(np.linalg.eigvalsh(S)[-1])
    return lam


def certified_decay_rate_factored(M: np.ndarray, Li: np.ndarray) -> float:
    """certified_decay_rate with the factor of P precomputed: τ = −λ_max(L⁻¹ M L⁻ᵀ)."""
    if not np.isfinite(M).all():
        return float("-inf")
    S = Li @ M @ Li.T
    return -max_eigvalsh(0.5 * (S + S.T))
