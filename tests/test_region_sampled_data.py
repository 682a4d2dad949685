"""Tests for fcbridge.control.region.sampled_data against the staircase loop simulated from the plant equations."""

import math

import numpy as np
import pytest

from fcbridge.config import load_config
from fcbridge.control.region.certificate import sector_decay_rate
from fcbridge.control.region.sampled_data import (
    SampledConstants,
    _cholesky_solve,
    _transition_kinematic,
    _transition_series,
    sampled_matrices,
    sampled_sector_rate,
    transition_matrix,
)
from fcbridge.gains import design_region_from_config, resolve_gains

G0, V0, DT = 9.81, 25.0, 0.01


def _f(x, u):
    """The plant equations: χ̇ = g tan φ / V, γ̇ = g (n_z cos φ − cos γ) / V."""
    return np.array([G0 * math.tan(u[0]) / V0, G0 * (u[1] * math.cos(u[0]) - math.cos(x[1])) / V0])


def _blocks(x, u):
    """(L1, L2) from A = ∂f/∂x and B = ∂f/∂u, written out here, not taken from fcbridge."""
    k = G0 / V0
    A = np.array([[0.0, 0.0], [0.0, k * math.sin(x[1])]])
    B = k * np.array([[1 / math.cos(u[0]) ** 2, 0.0], [-u[1] * math.sin(u[0]), math.cos(u[0])]])
    L1 = np.block([[A, np.zeros((2, 2))], [np.eye(2), np.zeros((2, 2))]])
    return L1, np.vstack([-B, np.zeros((2, 2))])


@pytest.fixture(scope="module")
def design():
    g = resolve_gains(load_config(None))
    return g.K, g.region


def _random_state(rng):
    return rng.uniform([-0.5, -0.8], [0.5, 0.8]), np.array([rng.uniform(-1.0, 1.0), rng.uniform(0.2, 2.5)])


def test_the_sampled_model_is_one_step_and_one_hold_of_the_frozen_loop(design):
    # ξ⁺ = ξ + dt L2 sat(Kξ), then ξ̇ = L1 ξ over dt (RK4, 200 substeps), against A_d ξ + B_d ψ
    K, region = design
    rng = np.random.default_rng(3)
    r = region.rate_limits
    for _ in range(20):
        L1, L2 = _blocks(*_random_state(rng))
        xi = rng.normal(size=4) * rng.uniform(0.01, 1.0)
        v = K @ xi
        z = xi + DT * L2 @ np.clip(v, -r, r)
        h = DT / 200
        for _ in range(200):
            k1 = L1 @ z
            k2 = L1 @ (z + h / 2 * k1)
            k3 = L1 @ (z + h / 2 * k2)
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + L1 @ (z + h * k3))
        Ad, Bd = sampled_matrices(transition_matrix(L1, DT), L2, K, DT)
        psi = v - np.clip(v, -r, r)
        assert np.allclose(Ad @ xi + Bd @ psi, z, rtol=1e-10, atol=1e-13)


def test_the_sampled_rate_tends_to_the_continuous_sector_rate_as_dt_shrinks(design):
    K, region = design
    rng = np.random.default_rng(4)
    for _ in range(10):
        L1, L2 = _blocks(*_random_state(rng))
        cont = sector_decay_rate(L1 + L2 @ K, L2, region.P, region.T, region.G)
        fine = sampled_sector_rate(L1, L2, K, region.P, region.T, region.G, 1e-5)
        assert fine == pytest.approx(cont, rel=2e-3, abs=2e-4)
        # at 100 Hz it moves, but stays of the continuous rate's size
        assert sampled_sector_rate(L1, L2, K, region.P, region.T, region.G, DT) == pytest.approx(cont, rel=0.5)


def test_every_state_inside_the_envelope_has_at_least_the_designs_sampled_rate(design):
    # the corner argument (multi-affine in the envelope's coordinates): min over the corners bounds the interior
    K, region = design
    rng = np.random.default_rng(5)
    phi_max, gamma_max = math.radians(60), math.radians(40)
    for _ in range(200):
        x = np.array([0.0, rng.uniform(-gamma_max, gamma_max)])
        u = np.array([rng.uniform(-phi_max, phi_max), rng.uniform(0.0, 3.0)])
        L1, L2 = _blocks(x, u)
        assert sampled_sector_rate(L1, L2, K, region.P, region.T, region.G, DT) >= region.sampled_rate - 1e-9


def _fly_staircase(K, region, x, u, steps, rng):
    """The nonlinear loop as flown: u_{k+1} = clip(u_k + dt sat_r(K ξ_k)) held over [t_k, t_k + dt] (RK4, 10
    substeps of the plant equations), d = 0; returns V(ξ_k) for k = 0..steps."""
    r, V = region.rate_limits, []
    lo, hi = np.array([-math.radians(60), 0.0]), np.array([math.radians(60), 3.0])
    for _ in range(steps + 1):
        xi = np.concatenate([-_f(x, u), -x])
        V.append(float(xi @ region.P @ xi))
        u = np.clip(u + DT * np.clip(K @ xi, -r, r), lo, hi)
        h = DT / 10
        for _ in range(10):
            k1 = _f(x, u)
            k2 = _f(x + h / 2 * k1, u)
            k3 = _f(x + h / 2 * k2, u)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + _f(x + h * k3, u))
    return np.array(V)


def test_v_decays_at_the_sampled_rate_along_the_nonlinear_staircase_loop_from_the_edge_of_e(design):
    K, region = design
    tau_min = 0.5 * region.beta
    rng = np.random.default_rng(6)
    for _ in range(12):
        # a start on 0.99 ∂E: ξ = (−f(x, u), −x) with x, u solved from a direction d (u: f = −ξ_rate)
        d = rng.normal(size=4)
        d *= math.sqrt(0.99 * region.level / (d @ region.P @ d))
        x = -d[2:]
        phi = math.atan(-d[0] * V0 / G0)
        nz = (-d[1] * V0 / G0 + math.cos(x[1])) / math.cos(phi)
        V = _fly_staircase(K, region, x, np.array([phi, nz]), 300, rng)
        assert np.all(V <= region.level)
        assert np.all(V[1:] <= math.exp(-tau_min * DT) * V[:-1] * (1 + 1e-9))


def test_the_design_refuses_a_period_whose_sampled_rate_falls_below_tau_min():
    at_100hz = design_region_from_config(load_config(None), resolve_gains(load_config(None)).K)
    tau_min = 0.5 * at_100hz.region.beta
    assert at_100hz.check_ok and tau_min < at_100hz.region.sampled_rate < at_100hz.region.beta
    cfg = load_config(None, ["scenario.dt_s=0.05"])
    coarse = design_region_from_config(cfg, resolve_gains(load_config(None)).K)
    assert coarse.status == "sampled_rate_below_tau_min" and not coarse.check_ok
    assert coarse.region.sampled_rate < tau_min
    assert any(n.startswith("refused: the sampled-data sector rate at dt = 0.05") for n in coarse.notes)


def test_the_kinematic_transition_matrix_has_the_bits_of_the_array_series():
    rng = np.random.default_rng(7)
    for i in range(3000):
        # a from tiny to large enough that the series is scaled and squared, both signs, and exactly zero
        a = 0.0 if i % 97 == 0 else float(rng.normal() * 10 ** rng.uniform(-8, 2.5))
        dt = float(10 ** rng.uniform(-4, 0))
        L1 = np.zeros((4, 4))
        L1[1, 1], L1[2, 0], L1[3, 1] = a, 1.0, 1.0
        assert _transition_kinematic(L1.ravel().tolist(), dt) is not None
        assert transition_matrix(L1, dt).tobytes() == _transition_series(L1, dt).tobytes()
    dense = np.array([[0.1, 0.2, 0, 0], [0.3, -0.4, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0]])
    assert _transition_kinematic(dense.ravel().tolist(), DT) is None
    # the array series is e^{L1 dt}: Φ(2dt) = Φ(dt)² for the dense L1 too
    np.testing.assert_allclose(
        transition_matrix(dense, 2 * DT), transition_matrix(dense, DT) @ transition_matrix(dense, DT)
    )


def test_the_fast_cholesky_solve_decides_and_solves_as_numpy_does_up_to_the_boundary():
    rng = np.random.default_rng(8)
    for _ in range(4000):
        a, d = rng.uniform(-0.2, 2.0, size=2)
        # off-diagonals up to and just past √(ad): positive definite, semidefinite to rounding, indefinite
        b = math.sqrt(abs(a * d)) * float(rng.choice([rng.uniform(0, 1.01), 1.0, 1.0 - 1e-15]))
        S, B = np.array([[a, b], [b, d]]), rng.normal(size=(2, 4))
        try:
            ref = np.linalg.solve(np.linalg.cholesky(S), B)
        except np.linalg.LinAlgError:
            ref = None
        got = _cholesky_solve(S, B)
        assert (got is None) == (ref is None), S
        if ref is not None:
            assert got.tobytes() == ref.tobytes()


def test_the_sampled_rate_is_the_same_with_the_constants_kept_or_rebuilt(design):
    K, region = design
    rng = np.random.default_rng(9)
    consts = SampledConstants(np.asarray(region.T, dtype=float), region.G, DT)
    for _ in range(50):
        L1, L2 = _blocks(*_random_state(rng))
        args = (L1, L2, K, region.P, region.T, region.G)
        assert sampled_sector_rate(*args, DT, consts=consts) == sampled_sector_rate(*args, DT)
        # constants of another period are not used for this one
        assert sampled_sector_rate(*args, 2 * DT, consts=consts) == sampled_sector_rate(*args, 2 * DT)
