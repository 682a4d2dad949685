"""The region certificate rederived in the test from the plant equations, the envelope in the configuration and the
formulas of the README's "What is certified": nothing below reads the module's vertices, L1, L2 or R."""

import itertools
import math

import numpy as np
import pytest
import scipy.linalg

from fcbridge.config import load_config
from fcbridge.gains import resolve_gains

G0 = 9.81


def _corners(cfg):
    """(sin γ, sec²φ, n_z sin φ, cos φ) × V over |φ| ≤ φ_max, |γ| ≤ γ_max, n_z ∈ [n_min, n_max] from the config's
    numbers (the default envelope: [limits] and the scenario's γ range + 15°)."""
    phi = math.radians(cfg.limits.roll_max_deg)
    gam = math.radians(max(abs(cfg.scenario.flight_path0_deg), abs(cfg.scenario.flight_path_ref_deg)) + 15.0)
    nz = max(abs(cfg.limits.load_factor_min), abs(cfg.limits.load_factor_max))
    V = cfg.scenario.airspeed_m_s
    return [
        (sg, s2, ns, cp, V)
        for sg, s2, ns, cp in itertools.product(
            (-math.sin(gam), math.sin(gam)),
            (1.0, 1.0 / math.cos(phi) ** 2),
            (-nz * math.sin(phi), nz * math.sin(phi)),
            (math.cos(phi), 1.0),
        )
    ]


def _L(corner):
    """χ̇ = g tan φ / V, γ̇ = g (n_z cos φ − cos γ) / V: A = ∂f/∂x, B = ∂f/∂u in the corner's coordinates;
    ẽ = (ė, e): L1 = [[A, 0], [I, 0]], L2 = [[−B], [0]]."""
    sg, s2, ns, cp, V = corner
    k = G0 / V
    A = np.array([[0.0, 0.0], [0.0, k * sg]])
    B = k * np.array([[s2, 0.0], [-ns, cp]])
    L1 = np.block([[A, np.zeros((2, 2))], [np.eye(2), np.zeros((2, 2))]])
    return L1, np.vstack([-B, np.zeros((2, 2))])


@pytest.fixture(scope="module")
def design():
    cfg = load_config(None)
    g = resolve_gains(cfg)
    return cfg, g.K, g.region


def _sector(L1, L2, K, P, T, G, beta):
    J = L1 + L2 @ K
    C = -P @ L2 + G.T * T
    return np.block([[J.T @ P + P @ J + beta * P, C], [C.T, -2 * np.diag(T)]])


def test_the_sector_lmi_holds_at_every_corner_of_the_configured_envelope_and_fails_just_past_beta_star(design):
    cfg, K, R = design
    corners = _corners(cfg)
    assert len(corners) == 16
    worst = max(np.linalg.eigvalsh(_sector(*_L(c), K, R.P, R.T, R.G, R.beta))[-1] for c in corners)
    assert worst <= 1e-9
    # the LMI is not vacuous: at 3β (beyond β* = 2β) some corner fails
    assert max(np.linalg.eigvalsh(_sector(*_L(c), K, R.P, R.T, R.G, 3 * R.beta))[-1] for c in corners) > 0


def test_the_two_channel_iss_gain_is_the_least_that_holds_at_its_rate(design):
    # d on the plant through L1 D, the estimate d̂ through L2 K D: ξ̇ = Jξ − L1 D d − L2 K D d̂ − L2 ψ
    cfg, K, R = design
    D = np.vstack([np.eye(2), np.zeros((2, 2))])

    def worst(mu):
        out = -np.inf
        for c in _corners(cfg):
            L1, L2 = _L(c)
            Q = _sector(L1, L2, K, R.P, R.T, R.G, R.iss_beta)
            Rs = np.block([[-R.P @ L1 @ D, -R.P @ L2 @ K @ D], [np.zeros((2, 2)), -(R.T[:, None] * R.G) @ D]])
            M = np.block([[Q, Rs], [Rs.T, -R.iss_beta * mu * np.eye(4)]])
            out = max(out, np.linalg.eigvalsh(0.5 * (M + M.T))[-1])
        return out

    assert worst(R.mu_split * (1 + 1e-6)) <= 1e-9
    assert worst(R.mu_split * 0.99) > 0
    # the README's level with two channels, and what it says at the paper's L = 0.5
    assert R.iss_split_level == pytest.approx(2 * R.mu_split * float(R.d_bar @ R.d_bar))
    assert R.iss_split_level > R.level and not R.iss_split_inside


def test_the_sampled_rate_over_the_envelope_rederived_with_scipys_expm(design):
    # ξ_{k+1} = Φ(I + dt L2 K) ξ_k − dt Φ L2 ψ_k, Φ = e^{L1 dt}; Φ's two a-dependent entries boxed over a = ±a_max
    cfg, K, R = design
    dt = cfg.scenario.dt_s
    corners = _corners(cfg)
    a_max = max(abs(G0 / c[4] * c[0]) for c in corners)
    ends = [
        scipy.linalg.expm(_L((a * c[4] / G0, 1, 0, 1, c[4]))[0] * dt)
        for a, c in ((-a_max, corners[0]), (a_max, corners[0]))
    ]
    Li = np.linalg.inv(np.linalg.cholesky(R.P))
    rates = []
    for i, j in itertools.product((0, 1), (0, 1)):
        Phi = ends[0].copy()
        Phi[1, 1], Phi[3, 1] = ends[i][1, 1], ends[j][3, 1]
        for c in corners:
            L2 = _L(c)[1]
            Ad, Bd = Phi @ (np.eye(4) + dt * L2 @ K), -dt * Phi @ L2
            N = 2 * dt * np.diag(R.T) - Bd.T @ R.P @ Bd
            C = Ad.T @ R.P @ Bd + dt * R.G.T * R.T
            rho = np.linalg.eigvalsh(Li @ (Ad.T @ R.P @ Ad + C @ np.linalg.solve(N, C.T)) @ Li.T)[-1]
            rates.append(-math.log(rho) / dt)
    assert min(rates) == pytest.approx(R.sampled_rate, rel=1e-9)
    assert R.sampled_rate >= cfg.certificate.tau_min_fraction * R.beta
