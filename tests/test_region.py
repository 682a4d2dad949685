"""The sector-LMI helpers of fcbridge.control.region.certificate against brute-force constructions."""

import math

import numpy as np

from fcbridge.control.region.certificate import (
    SaturationRegion,
    inclusion_margins,
    lyapunov_value,
    sector_decay_rate,
    sector_lmi,
    value_margins,
)


def _random_case(rng, N=4, m=2):
    A = rng.normal(size=(N, N))
    P = A @ A.T + N * np.eye(N)
    J = rng.normal(size=(N, N)) - 3.0 * np.eye(N)
    L2 = rng.normal(size=(N, m))
    T = rng.uniform(0.5, 2.0, size=m)
    G = 0.3 * rng.normal(size=(m, N))
    return J, L2, P, T, G


def test_sector_rate_is_where_the_full_lmi_stops_being_negative_semidefinite():
    rng = np.random.default_rng(3)
    for _ in range(50):
        J, L2, P, T, G = _random_case(rng)
        tau = sector_decay_rate(J, L2, P, T, G)
        assert math.isfinite(tau)
        # just below the Schur-complement rate the (N+m)² LMI holds, just above it fails
        assert np.linalg.eigvalsh(sector_lmi(J, L2, P, T, G, tau - 1e-6))[-1] <= 1e-9
        assert np.linalg.eigvalsh(sector_lmi(J, L2, P, T, G, tau + 1e-4))[-1] > 0


def test_sector_rate_refuses_a_non_positive_multiplier():
    J, L2, P, T, G = _random_case(np.random.default_rng(1))
    assert sector_decay_rate(J, L2, P, np.array([1.0, 0.0]), G) == float("-inf")


def test_inclusion_margin_is_the_support_function_of_the_ellipsoid():
    rng = np.random.default_rng(5)
    J, L2, P, T, G = _random_case(rng)
    K = rng.normal(size=(2, 4))
    c = 0.7
    region = SaturationRegion(
        P=P,
        level=c,
        beta=0.5,
        T=T,
        G=G,
        rate_limits=np.array([1.0, 2.0]),
        value_rows=np.array([[1.0, 0, 0, 0]]),
        value_bounds=np.array([0.9]),
        d_bar=np.zeros(2),
        mu=1.0,
        k_max=5.0,
    )
    # max over the boundary of E of |(K − G)_i ξ|, sampled: ξ = √c L⁻ᵀ w, ‖w‖ = 1
    L = np.linalg.cholesky(P)
    w = rng.normal(size=(4, 20000))
    xi = math.sqrt(c) * np.linalg.solve(L.T, w / np.linalg.norm(w, axis=0))
    assert np.allclose(np.einsum("ij,ji->i", xi.T @ P, xi), c)
    sampled = np.abs((K - G) @ xi).max(axis=1)
    margins = inclusion_margins(K, region)
    assert np.all(region.rate_limits - margins >= sampled - 1e-12)
    assert np.allclose(region.rate_limits - margins, sampled, rtol=2e-2)
    assert np.isclose(0.9 - value_margins(region)[0], np.abs(xi[0]).max(), rtol=2e-2)
    assert lyapunov_value(xi[:, 0], P) == np.float64(xi[:, 0] @ P @ xi[:, 0])


def test_disturbance_tightens_the_inclusion_rows_by_the_l1_norm_of_the_rate_columns():
    J, L2, P, T, G = _random_case(np.random.default_rng(7))
    K = np.array([[1.0, -2.0, 0.5, 0.0], [0.0, 3.0, 0.0, 1.0]])
    base = SaturationRegion(
        P=P,
        level=0.5,
        beta=0.5,
        T=T,
        G=G,
        rate_limits=np.array([5.0, 5.0]),
        value_rows=np.zeros((0, 4)),
        value_bounds=np.zeros(0),
        d_bar=np.zeros(2),
        mu=1.0,
        k_max=5.0,
    )
    dist = SaturationRegion(**{**{f: getattr(base, f) for f in base.__slots__}, "d_bar": np.array([0.25, 0.1])})
    expected = np.abs((K - G)[:, :2]) @ np.array([0.25, 0.1])
    assert np.allclose(inclusion_margins(K, base) - inclusion_margins(K, dist), expected)
    assert math.isclose(dist.iss_level, 1.0 * (0.25**2 + 0.1**2))
