"""An LQR-designed PI: the velocity-form gain K = (Kp | Ki) from the continuous algebraic Riccati equation, under ‖K‖₂ ≤ k_max.

Derivation (docs/design.md §1, Kd = 0). With e = x_r − x, ė = −ẋ and ẋ = f(x, u) linearised at the trim,
ë = −ẍ = −A ẋ − B u̇ = A ė − B u̇. Taking the command rate v = u̇ as the input and ẽ = (ė, e) as the state::

    ẽ̇ = L1 ẽ + L2 v,   L1 = [[A, 0], [I, 0]] : (2n, 2n),   L2 = [[−B], [0]] : (2n, m)

(exactly jacobian.closed_loop_blocks). The cost and its Riccati equation (S ≻ 0 the stabilising solution)::

    J = ∫ ẽᵀ Q ẽ + vᵀ R v dt,   Q = diag(Q_ė, Q_e) : (2n, 2n) ⪰ 0,   R : (m, m) ≻ 0
    L1ᵀ S + S L1 − S L2 R⁻¹ L2ᵀ S + Q = 0
    v = K ẽ,   K = −R⁻¹ L2ᵀ S = R⁻¹ Bᵀ [S₁₁ | S₁₂]        i.e. Kp = R⁻¹ Bᵀ S₁₁, Ki = R⁻¹ Bᵀ S₁₂

so u̇ = Kp ė + Ki e is the project's velocity-form PID with the project's signs, and the closed loop
J_K = L1 + L2 K = L1 − L2 R⁻¹ L2ᵀ S is Hurwitz. A solution exists when (L1, L2) is stabilisable (B of full rank
n: no transmission zero at s = 0, needed for integral action) and (Q^½, L1) detectable (Q_e ≻ 0 suffices).

What the weights mean. Q_e weighs the tracking error e, Q_ė its rate ė = −ẋ (the course and flight-path rates),
R the command rate u̇ the PID integrates and clips every tick. The same matrices are also the textbook LQR with
integral action (LQI) one derivative lower: z = (e, ∫e) with input δu = u − u_trim obeys ż = L1 z + L2 δu, so the
same (Q, R) read as weights on (e, ∫e) and δu give the same K. The velocity reading is the one used here because
its quantities are the ones [limits] bounds (u̇ by the rate limits), which makes Bryson's rule (bryson_weights,
Q_ii = 1/ẽ_i,max², R_jj = 1/v_j,max²) a choice of limits, not of tuning.

The gain bound. ‖K‖₂ ≤ k_max is the bound the sound stage-1 design obeys. Clipping or scaling K down would give a
gain that is optimal for no cost; instead R is scaled, R = ρ R₀ with ρ ≥ 1: ρ = 1 when K(R₀) already meets the
bound (then the bound is inactive and K is the plain LQR gain), otherwise ρ is searched on log ρ for the smallest
value found with ‖K(ρ)‖₂ ≤ k_max (a bracketing search on log ρ, lqr_pi), so K is the exact LQR optimum of the cost with Q and the effort weight raised
just enough. At the trim of the paper's plant (A = 0, B = b I, diagonal weights) the channels are decoupled
double integrators with Ki_j = √(Q_e,j / (ρ R₀,j)) and Kp_j = √(Q_ė,j / (ρ R₀,j) + 2 Ki_j / b), both falling
as ρ grows, so the search finds the boundary. With an open-loop unstable mode K(ρ) tends to a nonzero
minimum-energy gain as ρ → ∞ and the bound can be out of reach: that raises.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from fcbridge.control.certificate import symmetric

__all__ = ["LqrResult", "bryson_weights", "care_residual", "lqr_gain", "lqr_pi"]

# ρ is searched in [1, 10^_MAX_DECADES]; far beyond any gain budget of a stabilisable plant with Re λ(A) ≤ 0
_MAX_DECADES = 12
# regula falsi iterations at most (it needs about ten; the cap only guards against a non-monotone ‖K(ρ)‖₂)
_MAX_ITER = 100


@dataclass(frozen=True, slots=True)
class LqrResult:
    """The LQR PI design and its checks.

    K : (m, 2n) = (Kp | Ki); S : (2n, 2n) the stabilising Riccati solution for (Q, R); Q : (2n, 2n);
    R : (m, m) the effort weight used (ρ R₀); r_scale: ρ ≥ 1; bound_active: ρ > 1 (the unconstrained
    gain broke ‖K‖₂ ≤ k_max); k_norm: ‖K‖₂; care_residual: max |CARE residual| from numpy;
    eigenvalues : (2n,) of J_K = L1 + L2 K, all with negative real part.
    """

    K: np.ndarray
    S: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    r_scale: float
    bound_active: bool
    k_norm: float
    care_residual: float
    eigenvalues: np.ndarray


def bryson_weights(maxima: np.ndarray) -> np.ndarray:
    """Bryson's rule: W = diag(1 / x_max²) : (k, k) for the largest acceptable sizes x_max : (k,) > 0."""
    x = np.asarray(maxima, dtype=float)
    if x.ndim != 1 or not np.all(np.isfinite(x)) or not np.all(x > 0):
        raise ValueError(f"Bryson maxima must be a finite positive vector, got {maxima!r}")
    return np.diag(1.0 / x**2)


def care_residual(L1: np.ndarray, L2: np.ndarray, Q: np.ndarray, R: np.ndarray, S: np.ndarray) -> np.ndarray:
    """L1ᵀ S + S L1 − S L2 R⁻¹ L2ᵀ S + Q : (2n, 2n) (zero for a solution of the CARE)."""
    return L1.T @ S + S @ L1 - S @ L2 @ np.linalg.solve(R, L2.T @ S) + Q


def lqr_gain(L1: np.ndarray, L2: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, S): the stabilising CARE solution S and K = −R⁻¹ L2ᵀ S : (m, 2n).

    L1 : (2n, 2n), L2 : (2n, m), Q : (2n, 2n) ⪰ 0, R : (m, m) ≻ 0.
    Raises ValueError when no stabilising solution exists (not stabilisable / not detectable).
    """
    try:
        S = symmetric(scipy.linalg.solve_continuous_are(L1, L2, Q, R))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"the Riccati equation has no stabilising solution: {exc}") from exc
    if not np.all(np.isfinite(S)):
        raise ValueError("the Riccati equation has no stabilising solution: non-finite S")
    return -np.linalg.solve(R, L2.T @ S), S


def _validate(L1: np.ndarray, L2: np.ndarray, Q: np.ndarray, R0: np.ndarray, k_max: float) -> None:
    N, m = L2.shape
    if L1.shape != (N, N) or Q.shape != (N, N) or R0.shape != (m, m):
        raise ValueError(f"shapes: L1 {L1.shape}, L2 {L2.shape}, Q {Q.shape}, R {R0.shape} do not agree")
    if not np.allclose(Q, Q.T) or np.linalg.eigvalsh(symmetric(Q))[0] < 0:
        raise ValueError("Q must be symmetric positive semidefinite")
    if not np.allclose(R0, R0.T) or np.linalg.eigvalsh(symmetric(R0))[0] <= 0:
        raise ValueError("R must be symmetric positive definite")
    if not (math.isfinite(k_max) and k_max > 0):
        raise ValueError(f"k_max must be finite and > 0, got {k_max}")


def _bracket_decades(
    gain: Callable[[float], tuple[np.ndarray, np.ndarray, float]], k_max: float, k_norm0: float
) -> tuple[float, float, float, tuple[np.ndarray, np.ndarray, float]]:
    """(lo, f_lo, hi, gain(hi)): log ρ stepped by decades from 0 (where ‖K‖₂ = k_norm0 > k_max) to the first hi
    with ‖K(hi)‖₂ ≤ k_max; lo is the last end that broke the bound, f = ‖K‖₂ − k_max there."""
    lo, f_lo = 0.0, k_norm0 - k_max
    for decade in range(1, _MAX_DECADES + 1):
        hi = decade * math.log(10.0)
        K, S, k_norm = gain(hi)
        if k_norm <= k_max:
            return lo, f_lo, hi, (K, S, k_norm)
        lo, f_lo = hi, k_norm - k_max
    raise ValueError(f"no effort weight up to 1e{_MAX_DECADES} × R brings ‖K‖₂ to k_max = {k_max}")


def _regula_falsi(
    gain: Callable[[float], tuple[np.ndarray, np.ndarray, float]],
    k_max: float,
    rel_tol: float,
    lo: float,
    f_lo: float,
    hi: float,
    at_hi: tuple[np.ndarray, np.ndarray, float],
) -> tuple[float, np.ndarray, np.ndarray, float]:
    """(hi, K, S, ‖K‖₂): the bracket [lo breaks the bound, hi meets it] narrowed by Illinois regula falsi,
    mid = hi − f_hi (hi − lo)/(f_hi − f_lo), until k_max (1 − rel_tol) ≤ ‖K(hi)‖₂; K always from the end hi."""
    K, S, k_norm = at_hi
    f_hi, side = k_norm - k_max, 0
    for _ in range(_MAX_ITER):
        if k_norm >= k_max * (1.0 - rel_tol) or hi - lo <= 1e-14 * max(1.0, hi):
            break
        mid = hi - f_hi * (hi - lo) / (f_hi - f_lo)
        if not lo < mid < hi:  # rounding at a tiny bracket: fall back to its middle
            mid = 0.5 * (lo + hi)
        Km, Sm, nm = gain(mid)
        if nm <= k_max:
            hi, f_hi, K, S, k_norm = mid, nm - k_max, Km, Sm, nm
            if side == -1:  # the same end moved twice: halve the other's weight (Illinois)
                f_lo *= 0.5
            side = -1
        else:
            lo, f_lo = mid, nm - k_max
            if side == 1:
                f_hi *= 0.5
            side = 1
    return hi, K, S, k_norm


def lqr_pi(
    L1: np.ndarray, L2: np.ndarray, Q: np.ndarray, R0: np.ndarray, k_max: float, rel_tol: float = 1e-10
) -> LqrResult:
    """The LQR PI gain with ‖K‖₂ ≤ k_max, reached by scaling R = ρ R₀ (module docstring).

    L1 : (2n, 2n), L2 : (2n, m) from jacobian.closed_loop_blocks at the trim; Q : (2n, 2n) ⪰ 0 on ẽ = (ė, e);
    R0 : (m, m) ≻ 0 on u̇. ρ = 1 when K(R₀) meets the bound. Otherwise log ρ is bracketed by decades and the
    bracket [breaks the bound, meets it] narrowed by regula falsi (the Illinois variant: a few Riccati solves
    instead of a bisection's sixty) until k_max (1 − rel_tol) ≤ ‖K‖₂ ≤ k_max; K is always taken from the end that
    meets the bound, so the returned K never breaks it.
    Raises ValueError when no stabilising solution exists or no ρ ≤ 10¹² meets the bound.
    """
    L1, L2, Q, R0 = (np.asarray(a, dtype=float) for a in (L1, L2, Q, R0))
    _validate(L1, L2, Q, R0, k_max)

    def gain(log_rho: float) -> tuple[np.ndarray, np.ndarray, float]:
        K, S = lqr_gain(L1, L2, Q, math.exp(log_rho) * R0)
        return K, S, float(np.linalg.norm(K, 2))

    K, S, k_norm = gain(0.0)
    hi = 0.0
    if k_norm > k_max:
        lo, f_lo, hi, (K, S, k_norm) = _bracket_decades(gain, k_max, k_norm)
        hi, K, S, k_norm = _regula_falsi(gain, k_max, rel_tol, lo, f_lo, hi, (K, S, k_norm))
    rho = math.exp(hi)
    R = rho * R0
    J = L1 + L2 @ K
    return LqrResult(
        K=K,
        S=S,
        Q=Q,
        R=R,
        r_scale=rho,
        bound_active=hi > 0.0,
        k_norm=k_norm,
        care_residual=float(np.max(np.abs(care_residual(L1, L2, Q, R, S)))),
        eigenvalues=np.linalg.eigvals(J),
    )
