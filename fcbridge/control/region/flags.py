"""The per-tick certificate flags: does the saturation-aware certificate hold for the gain K + ΔK actually applied?

At the estimate ξ̂ = (−f(x̂, u), ê) and the closed loop J = L1 + L2(K + ΔK) of this tick, with the stage-1
region (P, c, T, G, r, d̄, k_max)::

    τ = −λ_max(L⁻¹(JᵀP + PJ + C(2T)⁻¹Cᵀ)L⁻ᵀ),   C = −PL2 + GᵀT,   P = LLᵀ      (sector rate)
    r_i − √c ‖(K + ΔK − G)_i‖_{P⁻¹} − d̄ᵀ|((K + ΔK − G)D)_i| ≥ 0                 (inclusion rows)
    ‖K + ΔK‖₂ ≤ k_max,   ξ̂ᵀPξ̂ ≤ c                                              (norm, level)
    β_d = −ln λ_max(L⁻¹(A_dᵀPA_d + C_d N⁻¹ C_dᵀ)L⁻ᵀ)/dt ≥ τ_min                     (sampled data, sampled_data)
    λ_max(R_sᵀ(−Q(β'))⁻¹R_s)/β' ≤ μ_s  and  2 μ_s ‖d̄‖² ≤ c                         (two-channel ISS, region.iss)

computed with numpy from the region alone, never from a policy's word. certified_nominal (d = 0) needs the first
four; certified (|d|, |d̂| ≤ d̄) needs the ISS test too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fcbridge.control.certificate import certified_decay_rate_factored, inverse_cholesky_factor
from fcbridge.control.region.certificate import SaturationRegion, lyapunov_value
from fcbridge.control.region.iss import iss_mu_split
from fcbridge.control.region.sampled_data import SampledConstants, sampled_sector_rate

__all__ = ["CertificateFlags", "RegionFactors", "certificate_flags", "flags_from_verified_rate"]


@dataclass(frozen=True, slots=True)
class CertificateFlags:
    """The saturation-aware certificate at one tick, for the gain K + ΔK actually applied.

    xi : (2n,) ξ̂ = (−f(x̂, u), ê) from the estimate; v_lyap = ξ̂ᵀPξ̂; sector_tau: the largest τ with the
    sector LMI S(J(x̂, u), τ) ⪯ 0 for K + ΔK (−inf without a region); lmi_ok: sector_tau ≥ τ_min, every
    inclusion margin ≥ 0 and ‖K + ΔK‖₂ ≤ k_max; in_region: ξ̂ᵀPξ̂ ≤ c; sampled_rate, sampled_ok: the rate of the
    sampled-data sector LMI at this state for K + ΔK and period dt, ≥ τ_min; iss_ok: the estimate's disturbance
    d_hat = ẋ̂ − f(x̂, u) : (n,) lies within |d̂_i| ≤ d̄_i, the two-channel ISS test at this state holds and the
    region's level 2μ_s‖d̄‖² ≤ c.
    certified_nominal = lmi_ok, sampled_ok and in_region (V decays with d = 0);
    certified = certified_nominal and iss_ok (E is invariant under |d|, |d̂| ≤ d̄).
    """

    xi: np.ndarray
    v_lyap: float
    sector_tau: float
    lmi_ok: bool
    in_region: bool
    sampled_rate: float = float("-inf")
    sampled_ok: bool = False
    iss_ok: bool = False
    d_hat: np.ndarray | None = None

    @property
    def certified_nominal(self) -> bool:
        return self.lmi_ok and self.sampled_ok and self.in_region

    @property
    def certified(self) -> bool:
        return self.certified_nominal and self.iss_ok


class RegionFactors:
    """What the per-tick check needs from a region, factored once per gain set: L⁻¹ (P = LLᵀ), P⁻¹, GᵀT, and the
    sampled-data constants of (T, G) at the last period asked for (sampled)."""

    __slots__ = ("region", "Li", "P_inv", "GT", "_sampled", "_gain_key", "_gain")

    def __init__(self, region: SaturationRegion) -> None:
        self.region = region
        self.Li = inverse_cholesky_factor(region.P)
        self.P_inv = np.linalg.inv(region.P)
        self.GT = region.G.T * region.T  # Gᵀ diag(T)
        self._sampled: SampledConstants | None = None
        self._gain_key: tuple | None = None
        self._gain = False

    def sampled(self, dt_s: float) -> SampledConstants:
        """SampledConstants of the region's (T, G) at dt_s (kept while dt_s stays the same)."""
        c = self._sampled
        if c is None or c.dt_s != dt_s:
            c = self._sampled = SampledConstants(np.asarray(self.region.T, dtype=float), self.region.G, dt_s)
        return c

    def gain_ok(self, K_applied: np.ndarray) -> bool:
        """‖K + ΔK‖₂ ≤ k_max(1 + 1e-9) and every inclusion margin ≥ 0 for K_applied : (m, 2n), kept for the last
        gain asked about (a tick without online ΔK flies one gain throughout)."""
        key = (K_applied.shape, K_applied.tobytes())
        if key != self._gain_key:
            self._gain = _gain_ok(self.region, self.P_inv, K_applied)
            self._gain_key = key
        return self._gain


def _gain_ok(region: SaturationRegion, P_inv: np.ndarray, K_applied: np.ndarray) -> bool:
    """RegionFactors.gain_ok: the norm bound and r_i − √c ‖(K + ΔK − G)_i‖_{P⁻¹} − d̄ᵀ|((K + ΔK − G)D)_i| ≥ 0."""
    # ‖K + ΔK‖₂ = λ_max((K + ΔK)(K + ΔK)ᵀ)^½ (an m×m eigenproblem, m = 2)
    k_ok = float(np.sqrt(max(np.linalg.eigvalsh(K_applied @ K_applied.T)[-1], 0.0))) <= region.k_max * (1 + 1e-9)
    KG = K_applied - region.G
    n = region.d_bar.shape[0]
    margins = (
        region.rate_limits
        - math.sqrt(region.level) * np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", KG, P_inv, KG), 0.0))
        - np.abs(KG[:, :n]) @ region.d_bar
    )
    return bool(k_ok and np.all(margins >= 0.0))


def certificate_flags(
    region: SaturationRegion | None,
    K_applied: np.ndarray,
    J: np.ndarray,
    L2: np.ndarray,
    xi: np.ndarray,
    tau_min: float,
    factors: RegionFactors | None = None,
    L1: np.ndarray | None = None,
    dt_s: float = 0.0,
    d_hat: np.ndarray | None = None,
) -> CertificateFlags:
    """The per-tick flags of CertificateFlags, computed with numpy from the region alone (no policy trusted).

    J = L1 + L2 (K + ΔK) : (2n, 2n) at the current (x̂, u); L2 : (2n, m); K_applied = K + ΔK : (m, 2n);
    L1 : (2n, 2n) and dt_s > 0 for the sampled-data and ISS tests (without them both fail); d_hat : (n,) the
    estimate's disturbance ẋ̂ − f(x̂, u), which the ISS test requires within d̄ (absent: the test fails).
    The sector rate is region.sector_decay_rate's Schur form, τ = −λ_max(L⁻¹(JᵀP + PJ + C(2T)⁻¹Cᵀ)L⁻ᵀ), with the
    factors of P computed once (`factors`) instead of every tick.
    """
    if region is None:  # nothing is certified; the estimate's d̂ is still the tick's to record
        return CertificateFlags(xi, math.inf, float("-inf"), False, False, d_hat=d_hat)
    if factors is None or factors.region is not region:
        factors = RegionFactors(region)
    P = region.P
    if factors.Li is None or not np.isfinite(J).all():
        tau = float("-inf")
    else:
        C = -P @ L2 + factors.GT
        M = J.T @ P + P @ J + (C / (2.0 * region.T)) @ C.T
        tau = certified_decay_rate_factored(0.5 * (M + M.T), factors.Li)
    lmi_ok = bool(tau >= tau_min and factors.gain_ok(K_applied))
    v = lyapunov_value(xi, P)
    return _with_sampled_and_iss(region, factors, xi, v, float(tau), lmi_ok, K_applied, L1, L2, dt_s, tau_min, d_hat)


def flags_from_verified_rate(
    region: SaturationRegion,
    xi: np.ndarray,
    tau: float,
    tau_min: float,
    K_applied: np.ndarray | None = None,
    L1: np.ndarray | None = None,
    L2: np.ndarray | None = None,
    dt_s: float = 0.0,
    factors: RegionFactors | None = None,
    d_hat: np.ndarray | None = None,
) -> CertificateFlags:
    """CertificateFlags from a finite rate of RegionVerifier.rate for the gain applied, at this J and L2.

    That rate is finite only when the inclusion rows, ‖K + ΔK‖₂ ≤ k_max(1 + 1e-12) and the box held, and it
    is the same sector rate certificate_flags computes (J formed as (L1 + L2K) + L2ΔK instead of
    L1 + L2(K + ΔK): equal up to rounding), so only τ ≥ τ_min, the level and the sampled-data and ISS tests
    (for K_applied at L1, L2, dt_s) remain to be checked.
    """
    v = lyapunov_value(xi, region.P)
    if factors is None or factors.region is not region:
        factors = RegionFactors(region)
    return _with_sampled_and_iss(region, factors, xi, v, tau, tau >= tau_min, K_applied, L1, L2, dt_s, tau_min, d_hat)


def _with_sampled_and_iss(
    region: SaturationRegion,
    factors: RegionFactors,
    xi: np.ndarray,
    v: float,
    tau: float,
    lmi_ok: bool,
    K_applied: np.ndarray | None,
    L1: np.ndarray | None,
    L2: np.ndarray | None,
    dt_s: float,
    tau_min: float,
    d_hat: np.ndarray | None,
) -> CertificateFlags:
    """The flags with the sampled-data rate at dt_s and the two-channel ISS test at (L1, L2) for K_applied
    (both skipped, and failed, without L1 or dt_s; the ISS test only where the region's level admits it and
    |d̂_i| ≤ d̄_i holds at this tick)."""
    in_region = bool(v <= region.level)
    if L1 is None or L2 is None or K_applied is None or not (dt_s > 0) or factors.Li is None:
        return CertificateFlags(xi, v, tau, lmi_ok, in_region, d_hat=d_hat)
    consts = factors.sampled(dt_s)
    rate = sampled_sector_rate(L1, L2, K_applied, region.P, region.T, region.G, dt_s, factors.Li, consts)
    iss_ok = False
    d_ok = d_hat is not None and d_hat.shape == region.d_bar.shape and bool((np.abs(d_hat) <= region.d_bar).all())
    if d_ok and region.iss_split_inside and region.iss_beta > 0:
        mu = iss_mu_split(L1, L2, K_applied, region.P, region.T, region.G, region.iss_beta)
        iss_ok = bool(mu <= region.mu_split * (1 + 1e-9))
    return CertificateFlags(xi, v, tau, lmi_ok, in_region, float(rate), bool(rate >= tau_min), iss_ok, d_hat)
