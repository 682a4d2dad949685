"""The saturation-aware certificate: an invariant ellipsoid of the rate- and value-limited loop, and its numpy checks.

Certificate state ξ = (−f(x, u), e) : (N,) = (2n,), with ξ̇ = J(x, u)(ξ − D d) exactly, D = [I_n; 0].
With v = K(ξ − D d) the raw rate command and sat_r(v) = v − ψ(v) (ψ the deadzone of the rate limits r),
the generalized sector condition (Tarbouriech, Gomes da Silva et al.) holds for any diagonal T ≻ 0 whenever
|(K − G)_i (ξ − D d)| ≤ r_i for every input i:

    ψᵀ T (ψ − G ξ) ≤ 0.

Then V = ξᵀ P ξ decays at rate τ on E = {ξᵀPξ ≤ c} (V̇ ≤ −τ V) when

    S(J, τ) = [[Jᵀ P + P J + τ P,  −P L2 + Gᵀ T],
               [−L2ᵀ P + T G,      −2 T        ]] ⪯ 0                          (sector LMI, (N+m)²)
    √c ‖(K − G)_i‖_{P⁻¹} + d̄ᵀ |((K − G) D)_i| ≤ r_i    for each input i       (E inside the sector region)
    √c ‖h_j‖_{P⁻¹} ≤ b_j                                for each value row j  (E inside the value limits)

with ‖a‖_{P⁻¹} = (a P⁻¹ aᵀ)^½. By the Schur complement (T ≻ 0) the sector LMI holds for every
τ ≤ τ_S = −λ_max(L⁻¹ (JᵀP + PJ + C (2T)⁻¹ Cᵀ) L⁻ᵀ), C = −P L2 + Gᵀ T, P = L Lᵀ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fcbridge.control.certificate import certified_decay_rate, symmetric

# |ξ_i| below this keeps ξᵀPξ finite for any finite P with entries below 1e200 (ξ_i ξ_j P_ij < 1e300)
_NO_OVERFLOW = 1e50

__all__ = [
    "SaturationRegion",
    "sector_lmi",
    "sector_decay_rate",
    "inclusion_margins",
    "value_margins",
    "lyapunov_value",
]


@dataclass(frozen=True, slots=True)
class SaturationRegion:
    """What stage 1 proves for the saturated loop, and what stage 2 keeps fixed.

    P : (N, N) ≻ 0 Lyapunov matrix of V = ξᵀPξ; level: c > 0 of E = {ξᵀPξ ≤ c};
    beta: decay rate certified on E at the design vertices (V̇ ≤ −β V);
    T : (m,) diagonal of the sector multiplier (> 0); G : (m, N) auxiliary gain;
    rate_limits : (m,) r_i = max |u̇_i|; value_rows : (q, N) h_j, value_bounds : (q,) b_j (|h_j ξ| ≤ b_j);
    d_bar : (n,) per-channel disturbance bound |d_i| ≤ d̄_i; mu: ISS gain, limsup V ≤ μ ‖d̄‖²;
    k_max: the bound ‖K + ΔK‖₂ ≤ k_max stage 2 must respect;
    mu_split, iss_beta: the two-channel ISS gain (d on the plant, the estimate d̂ in the controller, both
    |·| ≤ d̄) at rate β', limsup V ≤ 2 μ_s ‖d̄‖² (region.iss); dt_s, sampled_rate: the period the sampled-data
    sector LMI was checked at over the envelope and its rate (sampled_data; dt_s = 0: not checked).
    """

    P: np.ndarray
    level: float
    beta: float
    T: np.ndarray
    G: np.ndarray
    rate_limits: np.ndarray
    value_rows: np.ndarray
    value_bounds: np.ndarray
    d_bar: np.ndarray
    mu: float
    k_max: float
    mu_split: float = math.inf
    iss_beta: float = 0.0
    dt_s: float = 0.0
    sampled_rate: float = -math.inf

    @property
    def iss_level(self) -> float:
        """μ ‖d̄‖²: the level V settles below under |d_i| ≤ d̄_i (inf when μ is unknown)."""
        return float(self.mu * float(self.d_bar @ self.d_bar)) if math.isfinite(self.mu) else math.inf

    @property
    def iss_inside(self) -> bool:
        """μ ‖d̄‖² ≤ c: under the bounded disturbance the loop never leaves E."""
        return self.iss_level <= self.level

    @property
    def iss_split_level(self) -> float:
        """2 μ_s ‖d̄‖²: the level V settles below with d and d̂ as separate channels (inf when μ_s is unknown)."""
        dd = float(self.d_bar @ self.d_bar)
        if dd == 0.0:
            return 0.0
        return 2.0 * self.mu_split * dd if math.isfinite(self.mu_split) else math.inf

    @property
    def iss_split_inside(self) -> bool:
        """2 μ_s ‖d̄‖² ≤ c: with |d|, |d̂| ≤ d̄ the loop never leaves E (what the `certified` flag requires)."""
        return self.iss_split_level <= self.level


def sector_lmi(J: np.ndarray, L2: np.ndarray, P: np.ndarray, T: np.ndarray, G: np.ndarray, tau: float) -> np.ndarray:
    """S(J, τ) = [[JᵀP + PJ + τP, −P L2 + GᵀT], [·, −2T]] : (N+m, N+m), T given as its diagonal (m,)."""
    Td = np.diag(np.asarray(T, dtype=float))
    C = -P @ L2 + G.T @ Td
    top = J.T @ P + P @ J + tau * P
    return symmetric(np.block([[top, C], [C.T, -2.0 * Td]]))


def sector_decay_rate(J: np.ndarray, L2: np.ndarray, P: np.ndarray, T: np.ndarray, G: np.ndarray) -> float:
    """The largest τ with S(J, τ) ⪯ 0: τ = −λ_max(L⁻¹(JᵀP + PJ + C(2T)⁻¹Cᵀ)L⁻ᵀ), C = −P L2 + GᵀT.

    Returns −inf when T is not positive or the data are not finite.
    """
    T = np.asarray(T, dtype=float)
    if not (np.all(np.isfinite(T)) and np.all(T > 0)):
        return float("-inf")
    C = -P @ L2 + G.T * T  # G.T @ diag(T)
    M = J.T @ P + P @ J + (C / (2.0 * T)) @ C.T
    return certified_decay_rate(symmetric(M), P)


def _p_inv_norms(rows: np.ndarray, P: np.ndarray) -> np.ndarray:
    """‖a_i‖_{P⁻¹} = (a_i P⁻¹ a_iᵀ)^½ for each row a_i of rows : (k, N)."""
    sol = np.linalg.solve(P, rows.T)
    return np.sqrt(np.maximum(np.einsum("ij,ji->i", rows, sol), 0.0))


def inclusion_margins(K: np.ndarray, region: SaturationRegion) -> np.ndarray:
    """r_i − √c ‖(K − G)_i‖_{P⁻¹} − d̄ᵀ|((K − G) D)_i| : (m,); all ≥ 0 ⇔ E lies in the sector region of K."""
    KG = np.asarray(K, dtype=float) - region.G
    n = region.d_bar.shape[0]
    tight = np.abs(KG[:, :n]) @ region.d_bar
    return region.rate_limits - math.sqrt(region.level) * _p_inv_norms(KG, region.P) - tight


def value_margins(region: SaturationRegion) -> np.ndarray:
    """b_j − √c ‖h_j‖_{P⁻¹} : (q,); all ≥ 0 ⇔ E lies inside the value constraints |h_j ξ| ≤ b_j."""
    if region.value_rows.shape[0] == 0:
        return np.zeros(0)
    return region.value_bounds - math.sqrt(region.level) * _p_inv_norms(region.value_rows, region.P)


def lyapunov_value(xi: np.ndarray, P: np.ndarray) -> float:
    """V(ξ) = ξᵀ P ξ (inf for a non-finite ξ)."""
    xi = np.asarray(xi, dtype=float)
    if not np.isfinite(xi).all():
        return math.inf
    if float(np.abs(xi).max(initial=0.0)) < _NO_OVERFLOW:
        # no product or sum of these ξ̂ with a finite P of moderate size can overflow: no errstate needed
        v = float(xi @ P @ xi)
    else:
        with np.errstate(over="ignore", invalid="ignore"):  # a huge ξ gives inf: outside every region
            v = float(xi @ P @ xi)
    return v if math.isfinite(v) else math.inf
