"""The sampled-data sector condition: the certificate of the loop as flown, a staircase command updated every dt.

At tick k the controller measures x_k while the command u_k (sent at tick k − 1) is held, forms
ξ_k = (−f(x_k, u_k), e_k) and sends u_{k+1} = u_k + dt · sat_r(K ξ_k) (velocity form, d = 0), held until tick
k + 1. With A, B frozen at (x_k, u_k) (the frozen-Jacobian model of the continuous certificate):

    the step:  −f jumps by −B Δu, so        ξ_k⁺ = ξ_k + dt L2 sat_r(K ξ_k),         L2 = [[−B], [0]]
    the hold:  u constant, d(−f)/dt = A(−f), ė = −f,  so ξ_{k+1} = Φ ξ_k⁺,  Φ = e^{L1 dt},  L1 = [[A, 0], [I, 0]]

With sat_r(v) = v − ψ(v) (ψ the deadzone of the rate limits):

    ξ_{k+1} = A_d ξ_k + B_d ψ_k,     A_d = Φ (I + dt L2 K),     B_d = −dt Φ L2

(A_d = I + dt J + O(dt²), J = L1 + L2 K: the continuous loop as dt → 0). With ψᵀT(ψ − Gξ) ≤ 0 on E (the
generalized sector condition, as in the continuous certificate, for any diagonal T ≻ 0, here dt T with the
design's T so that the condition tends to the continuous one), the S-procedure gives V(ξ_{k+1}) ≤ ρ V(ξ_k) when

    S_d(ρ) = [[A_dᵀPA_d − ρP,  A_dᵀPB_d + dt GᵀT],
              [·,              B_dᵀPB_d − 2 dt T]] ⪯ 0                                (discrete sector LMI)

and the sampled rate is β_d = −ln(ρ)/dt (V_{k+1} ≤ e^{−β_d dt} V_k). By the Schur complement
(N = 2 dt T − B_dᵀPB_d ≻ 0) the least ρ is λ_max(L⁻¹(A_dᵀPA_d + C N⁻¹ Cᵀ)L⁻ᵀ), C = A_dᵀPB_d + dt GᵀT, P = LLᵀ.

Vertices. For the kinematic plant A = [[0, 0], [0, a]], a = (g/V) sin γ, so
Φ = [[diag(1, e^{a dt}), 0], [diag(dt, (e^{a dt} − 1)/a), I]] is affine in p = (e^{a dt} − 1, (e^{a dt} − 1)/a − dt),
both increasing in a, and L2 is multi-affine in (g/V, sec²φ, n_z sin φ, cos φ). So (A_d, B_d) is multi-affine in
(p, g/V, sec²φ, n_z sin φ, cos φ), and S_d(ρ) ⪯ 0 in its Schur form [[ρP, −dt GᵀT, A_dᵀP], [·, 2 dt T, B_dᵀP], [·, ·, P]] ⪰ 0
is affine in (A_d, B_d): a multi-affine function on a box is a convex combination of its corner values, so the
LMI at the corners of the p-box (a = ±(g/V_min) sin γ_max) times the L2 corners holds on the whole envelope.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from fcbridge.control.certificate import max_eigvalsh
from fcbridge.control.region.certificate import SaturationRegion

__all__ = [
    "transition_matrix",
    "sampled_matrices",
    "sampled_sector_rate",
    "sampled_corners",
    "sampled_vertex_rate",
    "sampled_check",
]

# Φ = e^{L1 dt} by its Taylor series after scaling to ‖L1 dt / 2^s‖₁ ≤ this, then s squarings
_SERIES_NORM = 0.5
_SERIES_TERMS = 14
_EYE: dict[int, np.ndarray] = {}
# the entries of the kinematic L1 : (4, 4) (row by row) that are zero: all but (1, 1), (2, 0), (3, 1)
_KIN_ZEROS = tuple(i for i in range(16) if i not in (5, 8, 13))

try:
    # the LAPACK kernels np.linalg.cholesky and np.linalg.solve call, without their argument checks and errstate
    # (numpy's private module, as in control.certificate.max_eigvalsh; absent: the public functions)
    from numpy.linalg import _umath_linalg

    _CHOLESKY_LO = _umath_linalg.cholesky_lo
    _SOLVE = _umath_linalg.solve
except (ImportError, AttributeError):  # pragma: no cover - depends on the numpy release
    _CHOLESKY_LO = _SOLVE = None


def transition_matrix(L1: np.ndarray, dt_s: float) -> np.ndarray:
    """Φ = e^{L1 dt} : (N, N): Taylor series Σ (L1 dt / 2^s)^j / j! (j < 14, ‖·‖₁ ≤ 0.5, stopped once ‖·‖₁^j / j!
    < 1e-17) squared s times."""
    M = np.asarray(L1, dtype=float)
    if M.shape == (4, 4):
        fast = _transition_kinematic(M.ravel().tolist(), float(dt_s))
        if fast is not None:
            return fast
    return _transition_series(M, dt_s)


def _transition_series(L1: np.ndarray, dt_s: float) -> np.ndarray:
    """transition_matrix for any L1 : (N, N), in arrays."""
    M = np.asarray(L1, dtype=float) * dt_s
    norm = float(np.abs(M).sum(axis=0).max()) if M.size else 0.0
    s = max(0, math.ceil(math.log2(norm / _SERIES_NORM))) if norm > _SERIES_NORM else 0
    if s:
        M = M / (2.0**s)
    out = _identity(M.shape[0]).copy()
    term = out
    bound, j = 1.0, 0  # ‖M‖₁^j / j! bounds the j-th term: stop once it is below the last bit of ‖Φ‖ ≥ 1
    while j < _SERIES_TERMS - 1 and bound > 1e-17:
        j += 1
        bound *= norm / (2.0**s) / j
        term = term @ M
        term /= j  # (term @ M) / j, in place
        out += term
    for _ in range(s):
        out = out @ out
    return out


def _transition_kinematic(v: list[float], dt_s: float) -> np.ndarray | None:
    """_transition_series for the kinematic plant's L1 = [[0, 0, 0, 0], [0, a, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0]]
    (v: its 16 entries, row by row), in scalars; None for any other L1 (or a non-finite a or dt).

    With M = L1 dt / 2^s, the j-th term T_j = T_{j−1} M / j has non-zeros only at (1, 1), (3, 1) (and (2, 0) for
    j = 1): T_j[1, 1] = T_{j−1}[1, 1] m₁₁ / j, T_j[3, 1] = T_{j−1}[3, 1] m₁₁ / j. Every entry of each matmul is one
    non-zero product plus exact zeros, so BLAS rounds it as these scalars do (with or without FMA), and the sums
    Φ += T_j are elementwise in the same order: the same bits as the array series (tests check it).
    """
    a = v[5]
    if v[8] != 1.0 or v[13] != 1.0 or any(v[i] != 0.0 for i in _KIN_ZEROS) or not math.isfinite(a * dt_s):
        return None
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        return None
    m11, m20, m31 = a * dt_s, 1.0 * dt_s, 1.0 * dt_s
    norm = max(m20, abs(m11) + m31)  # ‖M‖₁: the column sums, each with one addition at most
    s = max(0, math.ceil(math.log2(norm / _SERIES_NORM))) if norm > _SERIES_NORM else 0
    if s:
        scale = 2.0**s
        m11, m20, m31 = m11 / scale, m20 / scale, m31 / scale
    # j = 1: T_1 = M / 1
    t11, t31 = m11 / 1, m31 / 1
    o11, o20, o31 = 1.0 + t11, 0.0 + m20 / 1, 0.0 + t31
    bound, j = norm / (2.0**s) / 1, 1
    while j < _SERIES_TERMS - 1 and bound > 1e-17:
        j += 1
        bound *= norm / (2.0**s) / j
        t11, t31 = (t11 * m11) / j, (t31 * m11) / j
        o11 += t11
        o31 += t31
    out = _identity(4).copy()
    out[1, 1], out[2, 0], out[3, 1] = o11, o20, o31
    for _ in range(s):
        out = out @ out
    return out


def _identity(N: int) -> np.ndarray:
    """I_N, read-only and shared (one per size: the hot path copies it instead of building it)."""
    eye = _EYE.get(N)
    if eye is None:
        eye = np.eye(N)
        eye.flags.writeable = False
        _EYE[N] = eye
    return eye


def sampled_matrices(Phi: np.ndarray, L2: np.ndarray, K: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(A_d, B_d) = (Φ(I + dt L2 K), −dt Φ L2) : ((N, N), (N, m)) of ξ_{k+1} = A_d ξ_k + B_d ψ_k."""
    PhiL2 = Phi @ L2
    return Phi @ (_identity(Phi.shape[0]) + dt_s * (L2 @ K)), -dt_s * PhiL2


class SampledConstants:
    """What the sampled rate needs of (T, G) at one period dt, computed once: diag(2 dt T), dt GᵀT, T > 0."""

    __slots__ = ("dt_s", "N2T", "GT", "T_ok")

    def __init__(self, T: np.ndarray, G: np.ndarray, dt_s: float) -> None:
        self.dt_s = dt_s
        self.N2T = np.diag(2.0 * dt_s * T)
        self.GT = G.T * (dt_s * T)
        self.T_ok = bool(np.all(T > 0))


def _cholesky_2x2_safe(S: np.ndarray) -> bool:
    """Whether LAPACK's Cholesky of the symmetric S : (2, 2) surely succeeds: s₁₁ > 0 and the pivot
    s₂₂ − s₂₁²/s₁₁ above 1e-9 s₂₂ (far beyond its rounding, so the kernel's own test agrees)."""
    a, b, d = float(S[0, 0]), float(S[1, 0]), float(S[1, 1])
    if not (a > 0.0 and math.isfinite(a) and math.isfinite(b) and math.isfinite(d)):
        return False
    t = d - b * (b / a)
    return math.isfinite(t) and t > 1e-9 * abs(d)


def _cholesky_solve(S: np.ndarray, B: np.ndarray) -> np.ndarray | None:
    """L⁻¹B with S = LLᵀ (np.linalg.cholesky, then np.linalg.solve), or None where the factorisation raises.

    S : (2, 2) that surely factors (_cholesky_2x2_safe) with a finite B : (2, p) goes to the LAPACK kernels those
    two functions call, without their ≈ 5 µs of checks and errstate each (the same bits: the kernels cannot fail
    on such data); any other S or B to numpy itself, errors and all."""
    if _CHOLESKY_LO is not None and S.shape == (2, 2) and _cholesky_2x2_safe(S) and np.isfinite(B).all():
        return _SOLVE(_CHOLESKY_LO(S, signature="d->d"), B, signature="dd->d")
    try:
        L = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return None
    return np.linalg.solve(L, B)


def _rate(
    Ad: np.ndarray,
    Bd: np.ndarray,
    P: np.ndarray,
    T: np.ndarray,
    G: np.ndarray,
    Li: np.ndarray,
    dt_s: float,
    consts: SampledConstants | None = None,
):
    """β_d = −ln ρ / dt, ρ = λ_max(L⁻¹(A_dᵀPA_d + C N⁻¹ Cᵀ)L⁻ᵀ) (module docstring); −inf if N is not ≻ 0.

    consts: SampledConstants of (T, G, dt_s) if at hand (the same values, computed once)."""
    if consts is None or consts.dt_s != dt_s:
        consts = SampledConstants(T, G, dt_s)
    PB = P @ Bd
    Nm = consts.N2T - Bd.T @ PB
    C = Ad.T @ PB + consts.GT
    Z = _cholesky_solve(0.5 * (Nm + Nm.T), C.T)  # C N⁻¹ Cᵀ = Zᵀ Z, Z = Lc⁻¹Cᵀ with N = Lc Lcᵀ
    if Z is None:
        return float("-inf")
    M = Ad.T @ P @ Ad + Z.T @ Z
    S = Li @ M @ Li.T
    S = 0.5 * (S + S.T)
    rho = max_eigvalsh(S) if np.isfinite(S).all() else float(np.linalg.eigvalsh(S)[-1])
    if not math.isfinite(rho):
        return float("-inf")
    return math.inf if rho <= 0.0 else -math.log(rho) / dt_s


def sampled_sector_rate(
    L1: np.ndarray,
    L2: np.ndarray,
    K: np.ndarray,
    P: np.ndarray,
    T: np.ndarray,
    G: np.ndarray,
    dt_s: float,
    Li: np.ndarray | None = None,
    consts: SampledConstants | None = None,
) -> float:
    """The sampled rate β_d of the discrete sector LMI for the gain K (m, N) at the frozen (L1, L2), period dt_s.

    Li = L⁻¹ (P = LLᵀ) if already factored; consts: SampledConstants(T, G, dt_s) if at hand. −inf when T ≤ 0,
    the data are not finite or P is not ≻ 0.
    """
    T = np.asarray(T, dtype=float)
    if consts is None or consts.dt_s != dt_s:
        consts = SampledConstants(T, G, dt_s) if dt_s > 0 else None
    if not (dt_s > 0 and consts.T_ok and np.isfinite(L1).all() and np.isfinite(L2).all()):
        return float("-inf")
    if Li is None:
        try:
            Li = np.linalg.inv(np.linalg.cholesky(P))
        except np.linalg.LinAlgError:
            return float("-inf")
    Ad, Bd = sampled_matrices(transition_matrix(L1, dt_s), L2, K, dt_s)
    return _rate(Ad, Bd, P, T, G, Li, dt_s, consts)


def sampled_corners(
    blocks: list[tuple[np.ndarray, np.ndarray]], a_max: float, dt_s: float
) -> list[tuple[np.ndarray, np.ndarray]]:
    """(Φ, L2) at the corners of the p-box times the distinct L2 of the envelope vertices (module docstring).

    blocks: (L1, L2) of the continuous vertices; a_max = max (g/V) sin γ over the envelope (A's one entry).
    """
    Phi0 = np.eye(4)
    Phi0[2:, :2] = dt_s * np.eye(2)

    def p(a: float) -> tuple[float, float]:
        ea = math.exp(a * dt_s)
        return ea - 1.0, ((ea - 1.0) / a if a != 0 else dt_s) - dt_s

    phis = []
    for p1 in {p(-a_max)[0], p(a_max)[0]}:
        for p2 in {p(-a_max)[1], p(a_max)[1]}:
            Phi = Phi0.copy()
            Phi[1, 1] += p1  # e^{a dt}
            Phi[3, 1] += p2  # (e^{a dt} − 1)/a
            phis.append(Phi)
    seen: dict[bytes, np.ndarray] = {}
    for _, L2 in blocks:
        seen.setdefault(np.ascontiguousarray(L2).tobytes(), L2)
    return [(Phi, L2) for Phi in phis for L2 in seen.values()]


def sampled_vertex_rate(
    blocks: list[tuple[np.ndarray, np.ndarray]],
    K: np.ndarray,
    P: np.ndarray,
    T: np.ndarray,
    G: np.ndarray,
    dt_s: float,
) -> float:
    """min over sampled_corners of β_d: the sampled rate certified on the whole envelope (−inf if P is not ≻ 0).

    blocks: (L1, L2) at the continuous vertices; a_max = max |L1[1, 1]| = (g/V_min) sin γ_max over them.
    """
    a_max = max(abs(float(L1[1, 1])) for L1, _ in blocks)
    try:
        Li = np.linalg.inv(np.linalg.cholesky(P))
    except np.linalg.LinAlgError:
        return float("-inf")
    T = np.asarray(T, dtype=float)
    corners = sampled_corners(blocks, a_max, dt_s)
    rates = [_rate(*sampled_matrices(Phi, L2, K, dt_s), P, T, G, Li, dt_s) for Phi, L2 in corners]
    return float(min(rates)) if rates else float("-inf")


def sampled_check(
    region: SaturationRegion,
    K: np.ndarray,
    blocks: list[tuple[np.ndarray, np.ndarray]],
    dt_s: float,
    tau_min_fraction: float,
) -> tuple[SaturationRegion, str | None]:
    """The region with its sampled-data rate at dt_s over the envelope (sampled_vertex_rate), and the reason it is
    refused when that rate is below τ_min = tau_min_fraction β (None: accepted; dt_s = 0: not checked)."""
    if dt_s <= 0:
        return region, None
    rate = sampled_vertex_rate(blocks, K, region.P, region.T, region.G, dt_s)
    region = dataclasses.replace(region, dt_s=dt_s, sampled_rate=rate)
    tau_min = tau_min_fraction * region.beta
    if rate < tau_min:
        return region, (
            f"refused: the sampled-data sector rate at dt = {dt_s:g} s is {rate:.4g}/s, below "
            f"τ_min = {tau_min:.4g}/s (the staircase command is too coarse for this certificate; lower dt)"
        )
    return region, None
