"""The recheck's own mathematics: the plant equations, the certificate's LMIs and rates, in numpy and scipy.

Written from the equations, not from fcbridge.control (so a slip there is not repeated here):

    χ̇ = g tan φ / V,   γ̇ = g (n_z cos φ − cos γ) / V                              (plant, x = (χ, γ), u = (φ, n_z))
    A = ∂f/∂x = [[0, 0], [0, g sin γ / V]],   B = ∂f/∂u = (g/V) [[sec²φ, 0], [−n_z sin φ, cos φ]]
    L1 = [[A, 0], [I, 0]],   L2 = [[−B], [0]],   J = L1 + L2 K,   D = [I; 0]
    S(β) = [[JᵀP + PJ + βP, −PL2 + GᵀT], [·, −2T]] ⪯ 0                               (sector LMI)
    τ = largest β with S(β) ⪯ 0 = −λ_max(JᵀP + PJ + C(2T)⁻¹Cᵀ, P)  (generalized eigenvalue), C = −PL2 + GᵀT
    Φ = e^{L1 dt} (closed form: A = diag(0, a)),  A_d = Φ(I + dt L2 K),  B_d = −dt Φ L2     (the staircase loop)
    S_d(ρ) = [[A_dᵀPA_d − ρP, A_dᵀPB_d + dt GᵀT], [·, B_dᵀPB_d − 2 dt T]] ⪯ 0,  β_d = −ln ρ_min / dt
    [[Q(β'), R_s], [·, −β'μ_s I]] ⪯ 0,  R_s = [[−PL1D, −PL2KD], [0, −TGD]]            (two-channel ISS)
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import scipy.linalg

__all__ = [
    "plant_rates",
    "plant_blocks",
    "corner_blocks",
    "envelope_corners",
    "continuous_rate",
    "sector_matrix",
    "sampled_rate",
    "iss_matrix",
    "p_norm_rows",
]


def plant_rates(x: np.ndarray, u: np.ndarray, V: float, g: float) -> np.ndarray:
    """f(x, u) = (g tan φ / V, g (n_z cos φ − cos γ) / V) : (2,)."""
    gamma, (phi, nz) = float(x[1]), (float(u[0]), float(u[1]))
    return np.array([g * math.tan(phi) / V, g * (nz * math.cos(phi) - math.cos(gamma)) / V])


def _blocks(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    L1 = np.zeros((4, 4))
    L1[:2, :2] = A
    L1[2:, :2] = np.eye(2)
    L2 = np.zeros((4, 2))
    L2[:2, :] = -B
    return L1, L2


def plant_blocks(x: np.ndarray, u: np.ndarray, V: float, g: float) -> tuple[np.ndarray, np.ndarray]:
    """(L1, L2) at (x, u) from A = ∂f/∂x, B = ∂f/∂u of the plant equations."""
    gamma, phi, nz = float(x[1]), float(u[0]), float(u[1])
    k = g / V
    A = np.array([[0.0, 0.0], [0.0, k * math.sin(gamma)]])
    B = k * np.array([[1.0 / math.cos(phi) ** 2, 0.0], [-nz * math.sin(phi), math.cos(phi)]])
    return _blocks(A, B)


def envelope_corners(env: dict) -> np.ndarray:
    """The corners (sin γ, sec²φ, n_z sin φ, cos φ, V) : (v, 5) of the box those coordinates span over
    |φ| ≤ φ_max, |γ| ≤ γ_max, n_z ∈ [n_min, n_max], V ∈ [V_min, V_max] (each coordinate's own range)."""
    phi, gam = env["roll_max_rad"], env["flight_path_max_rad"]
    nz = max(abs(env["load_factor_min"]), abs(env["load_factor_max"]))
    ranges = (
        (-math.sin(gam), math.sin(gam)),
        (1.0, 1.0 / math.cos(phi) ** 2),
        (-nz * math.sin(phi), nz * math.sin(phi)),
        (math.cos(phi), 1.0),
        tuple(sorted({env["airspeed_min_m_s"], env["airspeed_max_m_s"]})),
    )
    return np.array(list(itertools.product(*ranges)), dtype=float)


def corner_blocks(corner: np.ndarray, g: float) -> tuple[np.ndarray, np.ndarray]:
    """(L1, L2) at one corner: A and B written in the corner's coordinates."""
    sg, sec2, nzs, cphi, V = (float(v) for v in corner)
    k = g / V
    return _blocks(np.array([[0.0, 0.0], [0.0, k * sg]]), k * np.array([[sec2, 0.0], [-nzs, cphi]]))


def sector_matrix(L1, L2, K, P, T, G, beta: float) -> np.ndarray:
    """S(β) : (6, 6) for the gain K."""
    J = L1 + L2 @ K
    C = -P @ L2 + G.T @ np.diag(T)
    S = np.block([[J.T @ P + P @ J + beta * P, C], [C.T, -2.0 * np.diag(T)]])
    return 0.5 * (S + S.T)


def continuous_rate(L1, L2, K, P, T, G) -> float:
    """τ = −λ_max(JᵀP + PJ + C(2T)⁻¹Cᵀ, P), the generalized symmetric eigenproblem (scipy)."""
    J = L1 + L2 @ K
    C = -P @ L2 + G.T @ np.diag(T)
    M = J.T @ P + P @ J + C @ np.diag(1.0 / (2.0 * T)) @ C.T
    return -float(scipy.linalg.eigh(0.5 * (M + M.T), P, eigvals_only=True)[-1])


def _sampled_from_phi(Phi, L2, K, P, T, G, dt: float) -> float:
    Ad = Phi @ (np.eye(4) + dt * L2 @ K)
    Bd = -dt * Phi @ L2
    Td = dt * np.diag(T)
    N = 2.0 * Td - Bd.T @ P @ Bd
    if np.linalg.eigvalsh(0.5 * (N + N.T))[0] <= 0:
        return -math.inf
    C = Ad.T @ P @ Bd + G.T @ Td
    M = Ad.T @ P @ Ad + C @ np.linalg.solve(N, C.T)
    rho = float(scipy.linalg.eigh(0.5 * (M + M.T), P, eigvals_only=True)[-1])
    return math.inf if rho <= 0 else -math.log(rho) / dt


def transition(a: float, dt: float) -> np.ndarray:
    """Φ = e^{L1 dt} in closed form for A = diag(0, a): [[e^{A dt}, 0], [∫₀^dt e^{As} ds, I]] with
    e^{A dt} = diag(1, e^{a dt}) and ∫₀^dt e^{As} ds = diag(dt, (e^{a dt} − 1)/a) (→ dt as a → 0)."""
    ea = math.exp(a * dt)
    Phi = np.eye(4)
    Phi[1, 1] = ea
    Phi[2, 0] = dt
    Phi[3, 1] = math.expm1(a * dt) / a if a != 0 else dt
    return Phi


def sampled_rate(L1, L2, K, P, T, G, dt: float) -> float:
    """β_d of the staircase loop at (L1, L2) for K (Φ in closed form from L1's one entry a = L1[1, 1])."""
    return _sampled_from_phi(transition(float(L1[1, 1]), dt), L2, K, P, T, G, dt)


def sampled_corner_rate(corners: np.ndarray, K, P, T, G, dt: float, g: float) -> float:
    """min β_d over the envelope: Φ at the corners of the box of its two a-dependent entries (a = ±a_max;
    both entries increase with a) times every corner's L2."""
    a_max = max(abs(g / c[4] * c[0]) for c in corners)
    ends = [transition(a, dt) for a in (-a_max, a_max)]
    worst = math.inf
    for i, j in itertools.product((0, 1), (0, 1)):
        Phi = ends[0].copy()
        Phi[1, 1], Phi[3, 1] = ends[i][1, 1], ends[j][3, 1]
        for c in corners:
            worst = min(worst, _sampled_from_phi(Phi, corner_blocks(c, g)[1], K, P, T, G, dt))
    return worst


def iss_matrix(L1, L2, K, P, T, G, beta: float, mu: float) -> np.ndarray:
    """[[Q(β'), R_s], [·, −β'μ_s I]] : (10, 10), the two-channel ISS LMI."""
    D = np.vstack([np.eye(2), np.zeros((2, 2))])
    Q = sector_matrix(L1, L2, K, P, T, G, beta)
    Rs = np.block([[-P @ L1 @ D, -P @ L2 @ K @ D], [np.zeros((2, 2)), -np.diag(T) @ G @ D]])
    M = np.block([[Q, Rs], [Rs.T, -beta * mu * np.eye(4)]])
    return 0.5 * (M + M.T)


def p_norm_rows(rows: np.ndarray, P: np.ndarray) -> np.ndarray:
    """‖a‖_{P⁻¹} = (a P⁻¹ aᵀ)^½ per row (scipy's Cholesky solve)."""
    cf = scipy.linalg.cho_factor(P)
    return np.sqrt(np.maximum(np.einsum("ij,ji->i", rows, scipy.linalg.cho_solve(cf, rows.T)), 0.0))
