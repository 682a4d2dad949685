"""The per-tick certificate flags: does the saturation-aware certificate hold for the gain K + ΔK actually applied?

At the estimate ξ̂ = (−f(x̂, u), ê) and the closed loop J = L1 + L2(K + ΔK) of this tick, with the stage-1
region (P, c, T, G, r, d̄, k_max)::

    τ = −λ_max(L⁻¹(JᵀP + PJ + C(2T)⁻¹Cᵀ)L⁻ᵀ),   C = −PL2 + GᵀT,   P = LLᵀ      (sector rate)
    r_i − √c ‖(K + ΔK − G)_i‖_{P⁻¹} − d̄ᵀ|((K + ΔK − G)D)_i| ≥ 0                 (inclusion rows)
    ‖K + ΔK‖₂ ≤ k_max,   ξ̂ᵀPξ̂ ≤ c                                              (norm, level)

computed with numpy from the region alone, never from a policy's word.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fcbridge.control.certificate import certified_decay_rate_factored, inverse_cholesky_factor
from fcbridge.control.region.certificate import SaturationRegion, lyapunov_value

__all__ = ["CertificateFlags", "RegionFactors", "certificate_flags", "flags_from_verified_rate"]


@dataclass(frozen=True, slots=True)
class CertificateFlags:
    """The saturation-aware certificate at one tick, for the gain K + ΔK actually applied.

    xi : (2n,) ξ̂ = (−f(x̂, u), ê) from the estimate; v_lyap = ξ̂ᵀPξ̂; sector_tau: the largest τ with the
    sector LMI S(J(x̂, u), τ) ⪯ 0 for K + ΔK (−inf without a region); lmi_ok: sector_tau ≥ τ_min, every
    inclusion margin ≥ 0 and ‖K + ΔK‖₂ ≤ k_max; in_region: ξ̂ᵀPξ̂ ≤ c; certified = lmi_ok and in_region.
    """

    xi: np.ndarray
    v_lyap: float
    sector_tau: float
    lmi_ok: bool
    in_region: bool

    @property
    def certified(self) -> bool:
        return self.lmi_ok and self.in_region


class RegionFactors:
    """What the per-tick check needs from a region, factored once per gain set: L⁻¹ (P = LLᵀ), P⁻¹, GᵀT."""

    __slots__ = ("region", "Li", "P_inv", "GT")

    def __init__(self, region: SaturationRegion) -> None:
        self.region = region
        self.Li = inverse_cholesky_factor(region.P)
        self.P_inv = np.linalg.inv(region.P)
        self.GT = region.G.T * region.T  # Gᵀ diag(T)


def certificate_flags(
    region: SaturationRegion | None,
    K_applied: np.ndarray,
    J: np.ndarray,
    L2: np.ndarray,
    xi: np.ndarray,
    tau_min: float,
    factors: RegionFactors | None = None,
) -> CertificateFlags:
    """The per-tick flags of CertificateFlags, computed with numpy from the region alone (no policy trusted).

    J = L1 + L2 (K + ΔK) : (2n, 2n) at the current (x̂, u); L2 : (2n, m); K_applied = K + ΔK : (m, 2n).
    The sector rate is region.sector_decay_rate's Schur form, τ = −λ_max(L⁻¹(JᵀP + PJ + C(2T)⁻¹Cᵀ)L⁻ᵀ), with the
    factors of P computed once (`factors`) instead of every tick.
    """
    if region is None:
        return CertificateFlags(xi, math.inf, float("-inf"), False, False)
    if factors is None or factors.region is not region:
        factors = RegionFactors(region)
    P = region.P
    if factors.Li is None or not np.all(np.isfinite(J)):
        tau = float("-inf")
    else:
        C = -P @ L2 + factors.GT
        M = J.T @ P + P @ J + (C / (2.0 * region.T)) @ C.T
        tau = certified_decay_rate_factored(0.5 * (M + M.T), factors.Li)
    # ‖K + ΔK‖₂ = λ_max((K + ΔK)(K + ΔK)ᵀ)^½ (an m×m eigenproblem, m = 2)
    k_ok = float(np.sqrt(max(np.linalg.eigvalsh(K_applied @ K_applied.T)[-1], 0.0))) <= region.k_max * (1 + 1e-9)
    KG = K_applied - region.G
    n = region.d_bar.shape[0]
    margins = (
        region.rate_limits
        - math.sqrt(region.level) * np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", KG, factors.P_inv, KG), 0.0))
        - np.abs(KG[:, :n]) @ region.d_bar
    )
    lmi_ok = bool(tau >= tau_min and k_ok and np.all(margins >= 0.0))
    v = lyapunov_value(xi, P)
    return CertificateFlags(xi, v, float(tau), lmi_ok, bool(v <= region.level))


def flags_from_verified_rate(region: SaturationRegion, xi: np.ndarray, tau: float, tau_min: float) -> CertificateFlags:
    """CertificateFlags from a finite rate of RegionVerifier.rate for the gain applied, at this J and L2.

    That rate is finite only when the inclusion rows, ‖K + ΔK‖₂ ≤ k_max(1 + 1e-12) and the box held, and it
    is the same sector rate certificate_flags computes (J formed as (L1 + L2K) + L2ΔK instead of
    L1 + L2(K + ΔK): equal up to rounding), so only τ ≥ τ_min and the level remain to be checked.
    """
    v = lyapunov_value(xi, region.P)
    return CertificateFlags(xi, v, tau, tau >= tau_min, v <= region.level)
