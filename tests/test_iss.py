"""The ISS gains of a region: the stacked grid evaluation against the one-point-at-a-time definition."""

import math
import warnings

import numpy as np
import pytest

from fcbridge.control.jacobian import closed_loop_jacobian, join_gains
from fcbridge.control.region.design import RegionDesignSettings, design_region
from fcbridge.control.region.envelope import EnvelopeSpec, envelope_vertices, vertex_blocks
from fcbridge.control.region.iss import _ISS_GRID, _Vertex, iss_gain, iss_gain_split, iss_mu_split

K = join_gains(3.774 * np.eye(2), 2.490 * np.eye(2))
ENV = EnvelopeSpec(math.radians(45), math.radians(50), 0.0, 3.0, 22.0, 28.0)


@pytest.fixture(scope="module")
def region():
    s = RegionDesignSettings(rate_limits=np.array([math.radians(60), 2.0]), d_bar=np.array([0.01, 0.01]))
    d = design_region(K, ENV, s, np.array([0.1, -0.2, 0.3, 0.2]))
    assert d.region is not None
    return d.region


def _blocks():
    return [vertex_blocks(v, ENV.gravity_m_s2) for v in envelope_vertices(ENV)]


def _one_at_a_time(blocks, P, T, G, beta, split):
    """The definition: for each β' of the grid, max over the vertices of _Vertex.mu, the first least kept."""
    n = K.shape[1] // 2
    vs = [_Vertex(closed_loop_jacobian(L1, L2, K), L2, P, T, G, n, (L1, K) if split else None) for L1, L2 in blocks]
    best = (math.inf, beta)
    for frac in _ISS_GRID:
        b = frac * beta
        mu = max(v.mu(P, b) for v in vs)
        if mu < best[0]:
            best = (mu, b)
    return best


# 1: the design's rate; larger factors take β' past where Q(β') stays negative definite at some vertex
@pytest.mark.parametrize("factor", [0.2, 1.0, 3.0, 30.0])
@pytest.mark.parametrize("split", [False, True])
def test_the_stacked_grid_has_the_bits_of_the_one_point_at_a_time_search(region, factor, split):
    beta = region.beta * factor
    fn = iss_gain_split if split else iss_gain
    got = fn(_blocks(), K, region.P, region.T, region.G, beta)
    want = _one_at_a_time(_blocks(), region.P, region.T, region.G, beta, split)
    assert got[0] == want[0] and got[1] == want[1]


def test_a_rate_where_no_grid_point_holds_gives_an_infinite_gain(region):
    mu, b = iss_gain(_blocks(), K, region.P, region.T, region.G, 1e6)
    assert mu == math.inf and b == 1e6


def test_the_split_gain_at_its_rate_is_the_worst_vertex_of_iss_mu_split(region):
    mu, b = iss_gain_split(_blocks(), K, region.P, region.T, region.G, region.beta)
    per_vertex = [iss_mu_split(L1, L2, K, region.P, region.T, region.G, b) for L1, L2 in _blocks()]
    assert math.isfinite(mu) and mu == max(per_vertex)


@pytest.mark.parametrize("beta", [0.0, -0.1])
def test_a_rate_of_zero_or_below_gives_an_infinite_gain_without_a_division(region, beta):
    # a region designed at β* = 0 proves no decay, so no ISS bound; the gain says so without numpy warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert iss_gain(_blocks(), K, region.P, region.T, region.G, beta) == (math.inf, beta)
        assert iss_gain_split(_blocks(), K, region.P, region.T, region.G, beta) == (math.inf, beta)
        L1, L2 = _blocks()[0]
        assert iss_mu_split(L1, L2, K, region.P, region.T, region.G, beta) == math.inf
