"""The ISS gain of a stage-1 region: how far a bounded disturbance can push the state out along V = ξᵀPξ.

ISS (docs/design.md §8): with P, T, G fixed, for β' ∈ (0, β]

    [[Q(β'), R], [Rᵀ, −β'μ I]] ⪯ 0,  Q = [[JᵀP + PJ + β'P, −PL2 + GᵀT], [·, −2T]],  R = [[−PJD], [−TGD]]

at every vertex gives V̇ ≤ −β'(V − μ|d|²), so limsup V ≤ μ‖d̄‖². By the Schur complement the least μ is
max_v λ_max(Rᵀ(−Q)⁻¹R)/β', minimised over a grid of β'.

Two channels (the loop as flown): the plant is driven by d, the controller by its estimate d̂ (ė = −(f + d̂),
|d̂_i| ≤ d̄_i by the controller's clamp), so ξ̇ = L1(ξ − D d) + L2 sat_r(K(ξ − D d̂)) = Jξ − L1 D d − L2 K D d̂ − L2ψ,
with the sector condition for w = G(ξ − D d̂). The same test with w = (d, d̂) : (2n,) and

    R_s = [[−P L1 D, −P L2 K D], [0, −T G D]]

gives V̇ ≤ −β'(V − μ_s(|d|² + |d̂|²)), limsup V ≤ 2 μ_s ‖d̄‖² (R_s reduces to R for d̂ = d).
"""

from __future__ import annotations

import math

import numpy as np

from fcbridge.control.certificate import symmetric
from fcbridge.control.jacobian import closed_loop_jacobian

__all__ = ["iss_gain", "iss_gain_split", "iss_mu_split"]

# grid of β'/β tried for the ISS gain μ (a scalar search: μ(β') is cheap to evaluate)
_ISS_GRID = np.linspace(0.05, 1.0, 39)


class _Vertex:
    """What the ISS test needs of one vertex and does not depend on β': JᵀP + PJ, C = −P L2 + GᵀT, 2T, R."""

    __slots__ = ("JP", "C", "Td2", "R")

    def __init__(
        self,
        J: np.ndarray,
        L2: np.ndarray,
        P: np.ndarray,
        T: np.ndarray,
        G: np.ndarray,
        n: int,
        split: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        # the operations of sector_lmi, in its order, so that Q(β') below has the same bits
        Td = np.diag(np.asarray(T, dtype=float))
        self.C = -P @ L2 + G.T @ Td
        self.JP = J.T @ P + P @ J
        self.Td2 = -2.0 * Td
        N = P.shape[0]
        D = np.vstack([np.eye(n), np.zeros((N - n, n))])
        if split is None:
            self.R = np.vstack([-P @ J @ D, -(T[:, None] * G) @ D])
        else:  # R_s of the module docstring: d through L1, d̂ through L2 K
            L1, K = split
            top = np.hstack([-P @ L1 @ D, -P @ L2 @ K @ D])
            bottom = np.hstack([np.zeros((T.shape[0], n)), -(T[:, None] * G) @ D])
            self.R = np.vstack([top, bottom])

    def mu(self, P: np.ndarray, beta: float) -> float:
        """λ_max(Rᵀ(−Q)⁻¹R)/β' (inf when Q is not negative definite), Q = sector_lmi(J, L2, P, T, G, β')."""
        Q = symmetric(np.block([[self.JP + beta * P, self.C], [self.C.T, self.Td2]]))
        try:
            Lc = np.linalg.cholesky(-Q)
        except np.linalg.LinAlgError:
            return math.inf
        Z = np.linalg.solve(Lc, self.R)
        return float(np.linalg.eigvalsh(Z.T @ Z)[-1] / beta)


def iss_gain(
    blocks: list[tuple[np.ndarray, np.ndarray]], K: np.ndarray, P: np.ndarray, T: np.ndarray, G: np.ndarray, beta: float
) -> tuple[float, float]:
    """(μ, β'): the least ISS gain over the β' grid, with limsup V ≤ μ‖d̄‖² at every vertex."""
    n = K.shape[1] // 2
    vertices = [_Vertex(closed_loop_jacobian(L1, L2, K), L2, P, T, G, n) for L1, L2 in blocks]
    best = (math.inf, beta)
    for frac in _ISS_GRID:
        b = frac * beta
        mu = max(v.mu(P, b) for v in vertices)
        if mu < best[0]:
            best = (mu, b)
    return best


def iss_gain_split(
    blocks: list[tuple[np.ndarray, np.ndarray]], K: np.ndarray, P: np.ndarray, T: np.ndarray, G: np.ndarray, beta: float
) -> tuple[float, float]:
    """(μ_s, β'): the least two-channel ISS gain over the β' grid, limsup V ≤ μ_s(‖d̄‖² + ‖d̄‖²) at every vertex."""
    n = K.shape[1] // 2
    vertices = [_Vertex(closed_loop_jacobian(L1, L2, K), L2, P, T, G, n, (L1, K)) for L1, L2 in blocks]
    best = (math.inf, beta)
    for frac in _ISS_GRID:
        b = frac * beta
        mu = max(v.mu(P, b) for v in vertices)
        if mu < best[0]:
            best = (mu, b)
    return best


def iss_mu_split(
    L1: np.ndarray, L2: np.ndarray, K: np.ndarray, P: np.ndarray, T: np.ndarray, G: np.ndarray, beta: float
) -> float:
    """λ_max(R_sᵀ(−Q)⁻¹R_s)/β' at one (L1, L2) for the gain K: the two-channel ISS gain this state needs."""
    return _Vertex(closed_loop_jacobian(L1, L2, K), L2, P, T, G, K.shape[1] // 2, (L1, K)).mu(P, beta)
