"""The numpy verdicts on a stage-2 answer K + ΔK at one state, which every answer must pass to be flown.

Frozen-time problem (``verified_rate``): τ_cert = −λ_max(P^{-½}(H + GΔK + ΔKᵀGᵀ)P^{-½}) with the box |ΔK_ij| ≤ δ
(and ‖K + ΔK‖₂ ≤ k_max when the problem has the bound).

Region problem: with the problem's region (P, c, T, G, r, d̄, k_max) and box δ, ΔK passes when

    r_i − √c ‖(K + ΔK − G)_i‖_{P⁻¹} − d̄ᵀ|((K + ΔK − G)D)_i| ≥ 0,   ‖K + ΔK‖₂ ≤ k_max,   |ΔK_ij| ≤ δ

(rounding tolerances only), and its rate is the sector rate τ = −λ_max(R(JtᵀP + PJt + C(2T)⁻¹Cᵀ)Rᵀ),
Jt = J + L2ΔK, C = −PL2 + GᵀT, P⁻¹ = RᵀR.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from operator import mul

import numpy as np

from fcbridge.control.certificate import certified_decay_rate, certified_decay_rate_factored
from fcbridge.control.region.certificate import inclusion_margins, sector_decay_rate
from fcbridge.control.stage2.problems.region import RegionStage2Problem

__all__ = ["RegionGainCheck", "RegionVerifier", "check_region_gain", "region_verified_rate", "verified_rate"]


def verified_rate(
    H: np.ndarray,
    G: np.ndarray,
    P: np.ndarray,
    delta_k: np.ndarray,
    delta: float,
    P_factor: np.ndarray | None = None,
    *,
    K: np.ndarray | None = None,
    k_max: float | None = None,
) -> float:
    """Independent numpy certificate of a candidate ΔK: τ_cert with H + GΔK + ΔKᵀGᵀ + τ_cert P ⪯ 0.

    Returns −inf if ΔK is non-finite, has the wrong shape, leaves the box |ΔK_ij| ≤ δ, or, given the base
    gain K and k_max, has ‖K + ΔK‖₂ > k_max (rounding tolerance k_max·1e-12 only).
    P_factor: L⁻¹ of P = LLᵀ if already known (P is fixed for a policy's life).
    """
    if delta_k.shape != (G.shape[1], H.shape[0]) or not np.all(np.isfinite(delta_k)):
        return float("-inf")
    if np.any(np.abs(delta_k) > delta * (1.0 + 1e-9) + 1e-12):
        return float("-inf")
    if K is not None and k_max is not None and not float(np.linalg.norm(K + delta_k, 2)) <= k_max * (1.0 + 1e-12):
        return float("-inf")
    GdK = G @ delta_k
    if P_factor is not None:
        return certified_decay_rate_factored(H + GdK + GdK.T, P_factor)
    return certified_decay_rate(H + GdK + GdK.T, P)


@dataclass(frozen=True, slots=True)
class RegionGainCheck:
    """The numpy verdict on K + ΔK at one state.

    tau: sector rate of K + ΔK (−inf if not computable); margins : (m,) inclusion margins (≥ 0 needed);
    spectral_norm: ‖K + ΔK‖₂; in_box: |ΔK_ij| ≤ δ; ok: all of the last three hold.
    """

    tau: float
    margins: np.ndarray
    spectral_norm: float
    in_box: bool
    ok: bool


def check_region_gain(
    problem: RegionStage2Problem, J: np.ndarray, L2: np.ndarray, delta_k: np.ndarray
) -> RegionGainCheck:
    """Verify ΔK with fcbridge.control.region.certificate: sector rate of J + L2ΔK, inclusion rows of K + ΔK, ‖K + ΔK‖₂, box.

    The tolerances are rounding only: box δ(1 + 1e-9) + 1e-12, spectral norm k_max(1 + 1e-12);
    the inclusion margins must be ≥ 0 exactly.
    """
    reg = problem.region
    m, N = problem.n_inputs, problem.n_state
    bad = RegionGainCheck(float("-inf"), np.full(m, -np.inf), math.inf, False, False)
    dk = np.asarray(delta_k, dtype=float)
    if dk.shape != (m, N) or not np.all(np.isfinite(dk)):
        return bad
    in_box = bool(np.all(np.abs(dk) <= problem.delta * (1.0 + 1e-9) + 1e-12))
    Kt = problem.K + dk
    margins = inclusion_margins(Kt, reg)
    norm = float(np.linalg.norm(Kt, 2))
    tau = sector_decay_rate(J + L2 @ dk, L2, reg.P, reg.T, reg.G)
    ok = in_box and bool(np.all(margins >= 0.0)) and norm <= reg.k_max * (1.0 + 1e-12)
    return RegionGainCheck(tau, margins, norm, in_box, ok)


def region_verified_rate(problem: RegionStage2Problem, J: np.ndarray, L2: np.ndarray, delta_k: np.ndarray) -> float:
    """The certified sector rate of K + ΔK at this state, or −inf if ΔK fails the rows, the norm or the box.

    The verdict of ``check_region_gain`` (tests hold them equal), computed with the factor R of P⁻¹
    kept by the problem instead of refactoring P three times per call: the policy runs it every tick
    (through a RegionVerifier that keeps the per-problem constants).
    """
    return RegionVerifier(problem).rate(J, L2, delta_k)


class RegionVerifier:
    """``region_verified_rate`` for one problem, with its constants computed once: GᵀT, 2T, √c, the bounds.

    The problem is frozen, so the constants can never go stale. The rate's arithmetic is that of
    ``sector_decay_rate``, operation for operation (the same bits); the rows, the norm and the box are the same
    inequalities evaluated on Python floats (a handful of numbers: cheaper than numpy calls), so a verdict
    could differ from ``check_region_gain``'s only on a margin within rounding of zero.
    """

    __slots__ = ("problem", "_GT", "_two_T", "_sqrt_c", "_box", "_k_bound", "_RT", "_n", "_shape", "_r", "_d_bar")

    def __init__(self, problem: RegionStage2Problem) -> None:
        reg = problem.region
        self.problem = problem
        self._GT = reg.G.T * reg.T  # Gᵀ diag(T)
        self._two_T = 2.0 * reg.T
        self._sqrt_c = math.sqrt(reg.level)
        self._box = problem.delta * (1.0 + 1e-9) + 1e-12
        self._k_bound = reg.k_max * (1.0 + 1e-12)
        self._RT = problem.P_inv_root.T
        self._n = problem.n_dist
        self._shape = (problem.n_inputs, problem.n_state)
        # the rows' scalars as Python floats: the pass/fail tests on a few numbers cost less in scalar arithmetic
        self._r = [float(v) for v in reg.rate_limits]
        self._d_bar = [float(v) for v in reg.d_bar]

    def sector_terms(self, L2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(PL2, Q) with PL2 = P L2 : (N, m), Q = C(2T)⁻¹Cᵀ : (N, N), C = −PL2 + GᵀT: what a tick's solve and
        verifications share (Hs = JᵀP + PJ + Q), computed once per tick with the operations of sector_data."""
        PL2 = self.problem.region.P @ L2
        C = -PL2 + self._GT
        return PL2, (C / self._two_T) @ C.T

    def rate(self, J: np.ndarray, L2: np.ndarray, delta_k: np.ndarray, Q: np.ndarray | None = None) -> float:
        """J : (N, N), L2 : (N, m) at the current state, ΔK : (m, N); see region_verified_rate.

        Q : (N, N) the sector term of ``sector_terms(L2)`` if the caller has it (the same bits as computing it).
        """
        pr = self.problem
        reg = pr.region
        m, n = self._shape[0], self._n
        dk = np.asarray(delta_k, dtype=float)
        if dk.shape != self._shape:
            return float("-inf")
        box = self._box
        # one test for the box and finiteness: a NaN fails every comparison
        if not all(abs(v) <= box for v in dk.ravel().tolist()):
            return float("-inf")
        Kt = pr.K + dk
        KG = Kt - reg.G
        # inclusion_margins: r − √c ‖(K − G)_i‖_{P⁻¹} − d̄ᵀ|((K − G)D)_i|, ‖a‖_{P⁻¹} = ‖R aᵀ‖
        kr, kg = (KG @ self._RT).tolist(), KG.tolist()
        d_bar, sqrt_c = self._d_bar, self._sqrt_c
        for i in range(m):
            tight = sum(map(mul, map(abs, kg[i][:n]), d_bar))
            if self._r[i] - sqrt_c * math.sqrt(sum(map(mul, kr[i], kr[i]))) - tight < 0.0:
                return float("-inf")
        # ‖K + ΔK‖₂² = λ_max(Kt Ktᵀ), in closed form for m = 2
        if m == 2:
            a, b = Kt.tolist()
            k00, k01, k11 = sum(map(mul, a, a)), sum(map(mul, a, b)), sum(map(mul, b, b))
            half_tr, half_diff = 0.5 * (k00 + k11), 0.5 * (k00 - k11)
            norm2 = half_tr + math.sqrt(half_diff * half_diff + k01 * k01)
        else:
            norm2 = float(np.linalg.eigvalsh(Kt @ Kt.T)[-1])
        if not math.sqrt(max(norm2, 0.0)) <= self._k_bound:
            return float("-inf")
        # sector_decay_rate: −λ_max(R (JtᵀP + PJt + C(2T)⁻¹Cᵀ) Rᵀ), C = −P L2 + GᵀT
        P = reg.P
        Jt = J + L2 @ dk
        if Q is None:
            Q = self.sector_terms(L2)[1]
        M = Jt.T @ P + P @ Jt + Q
        return certified_decay_rate_factored(0.5 * (M + M.T), pr.P_inv_root)
