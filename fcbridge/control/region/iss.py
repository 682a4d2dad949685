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
        return _mu_of(-Q, self.R, beta)


def _grid_mu(vertices: list[_Vertex], P: np.ndarray, betas: np.ndarray) -> list[float]:
    """max over the vertices of _Vertex.mu(P, β') for each β' of `betas` : (g,), every (vertex, β') at once.

    The same operations as _Vertex.mu on stacks: numpy's linalg and matmul loop over a stack calling the same
    LAPACK/BLAS routine on each matrix, and elementwise arithmetic does not care about the stacking, so every
    μ has the bits of the one-at-a-time evaluation (tests/test_iss.py compares them). A stack whose Cholesky
    fails anywhere (Q not negative definite at some β') is redone one matrix at a time, where that one is inf."""
    N = P.shape[0]
    V, g = len(vertices), betas.shape[0]
    M = N + vertices[0].Td2.shape[0]
    Q = np.empty((V, g, M, M))
    Q[..., :N, :N] = np.stack([v.JP for v in vertices])[:, None] + betas[None, :, None, None] * P
    Q[..., :N, N:] = np.stack([v.C for v in vertices])[:, None]
    Q[..., N:, :N] = np.stack([v.C.T for v in vertices])[:, None]
    Q[..., N:, N:] = np.stack([v.Td2 for v in vertices])[:, None]
    Q = 0.5 * (Q + np.swapaxes(Q, -1, -2))  # symmetric(), per matrix
    R = np.stack([v.R for v in vertices])[:, None]
    try:
        Lc = np.linalg.cholesky(-Q)
    except np.linalg.LinAlgError:
        mus = [[_mu_of(-Q[i, j], vertices[i].R, betas[j]) for j in range(g)] for i in range(V)]
    else:
        Z = np.linalg.solve(Lc, np.broadcast_to(R, (V, g) + R.shape[2:]))
        top = np.linalg.eigvalsh(np.swapaxes(Z, -1, -2) @ Z)[..., -1]
        mus = (top / betas[None, :]).tolist()
    # Python's max over the vertices in their order, as the one-at-a-time loop took it
    return [max(mus[i][j] for i in range(V)) for j in range(g)]


def _mu_of(negQ: np.ndarray, R: np.ndarray, beta: float) -> float:
    """_Vertex.mu from −Q : (M, M) and R (inf when −Q is not positive definite, or β' ≤ 0: no decay, no bound)."""
    if not beta > 0:
        return math.inf
    try:
        Lc = np.linalg.cholesky(negQ)
    except np.linalg.LinAlgError:
        return math.inf
    Z = np.linalg.solve(Lc, R)
    return float(np.linalg.eigvalsh(Z.T @ Z)[-1] / beta)


def _least(vertices: list[_Vertex], P: np.ndarray, beta: float) -> tuple[float, float]:
    """(μ, β'): the least grid value of max_v μ_v(β'), the first β' of the grid on ties (inf, β if none:
    also for β ≤ 0, where the grid has no β' > 0)."""
    best = (math.inf, beta)
    if not beta > 0:
        return best
    betas = _ISS_GRID * beta
    for b, mu in zip(betas, _grid_mu(vertices, P, betas)):
        if mu < best[0]:
            best = (mu, b)
    return best


def iss_gain(
    blocks: list[tuple[np.ndarray, np.ndarray]], K: np.ndarray, P: np.ndarray, T: np.ndarray, G: np.ndarray, beta: float
) -> tuple[float, float]:
    """(μ, β'): the least ISS gain over the β' grid, with limsup V ≤ μ‖d̄‖² at every vertex."""
    n = K.shape[1] // 2
    return _least([_Vertex(closed_loop_jacobian(L1, L2, K), L2, P, T, G, n) for L1, L2 in blocks], P, beta)


def iss_gain_split(
    blocks: list[tuple[np.ndarray, np.ndarray]], K: np.ndarray, P: np.ndarray, T: np.ndarray, G: np.ndarray, beta: float
) -> tuple[float, float]:
    """(μ_s, β'): the least two-channel ISS gain over the β' grid, limsup V ≤ μ_s(‖d̄‖² + ‖d̄‖²) at every vertex."""
    n = K.shape[1] // 2
    vertices = [_Vertex(closed_loop_jacobian(L1, L2, K), L2, P, T, G, n, (L1, K)) for L1, L2 in blocks]
    return _least(vertices, P, beta)


def iss_mu_split(
    L1: np.ndarray, L2: np.ndarray, K: np.ndarray, P: np.ndarray, T: np.ndarray, G: np.ndarray, beta: float
) -> float:
    """λ_max(R_sᵀ(−Q)⁻¹R_s)/β' at one (L1, L2) for the gain K: the two-channel ISS gain this state needs."""
    return _Vertex(closed_loop_jacobian(L1, L2, K), L2, P, T, G, K.shape[1] // 2, (L1, K)).mu(P, beta)
