"""Stage-1 region design: every LMI at every vertex, the envelope it covers, the level's exactness, the ISS gain."""

import math

import numpy as np
import pytest

from fcbridge.control.jacobian import closed_loop_jacobian, join_gains
from fcbridge.control.region.certificate import (
    inclusion_margins,
    lyapunov_value,
    sector_decay_rate,
    value_margins,
)
from fcbridge.control.region.design import RegionDesignSettings, design_region, level_for
from fcbridge.control.region.envelope import EnvelopeSpec, envelope_vertices, value_constraints, vertex_blocks
from fcbridge.plant import FixedWingKinematic
from fcbridge.units import GRAVITY_M_S2

K_SOUND = join_gains(3.774 * np.eye(2), 2.490 * np.eye(2))
ENV = EnvelopeSpec(math.radians(45), math.radians(50), 0.0, 3.0, 25.0, 25.0)
PLANT = FixedWingKinematic(airspeed_m_s=25.0)


def _xi(x, u):
    return np.concatenate([-PLANT.f(x, u), -x])  # references 0


@pytest.fixture(scope="module")
def design():
    s = RegionDesignSettings(rate_limits=np.array([math.radians(60), 2.0]), d_bar=np.array([0.01, 0.01]))
    xi0 = _xi(np.radians([60.0, 45.0]), np.array([math.radians(60), 1.0]))
    return design_region(K_SOUND, ENV, s, xi0)


def test_every_sector_lmi_holds_at_every_vertex_rebuilt_from_the_plant_equations(design):
    assert design.status == "optimal" and design.check_ok
    reg = design.region
    g = 9.81
    for sg, sec2, nzs, cphi, v in design.vertices:
        k = g / v
        # J and L2 written out from A, B of the paper's equations, not from the module under test
        A = np.array([[0.0, 0.0], [0.0, k * sg]])
        B = np.array([[k * sec2, 0.0], [-k * nzs, k * cphi]])
        L2 = np.vstack([-B, np.zeros((2, 2))])
        J = np.block([[A - B @ K_SOUND[:, :2], -B @ K_SOUND[:, 2:]], [np.eye(2), np.zeros((2, 2))]])
        C = -reg.P @ L2 + reg.G.T @ np.diag(reg.T)
        S = np.block([[J.T @ reg.P + reg.P @ J + reg.beta * reg.P, C], [C.T, -2 * np.diag(reg.T)]])
        assert np.linalg.eigvalsh(0.5 * (S + S.T))[-1] <= 1e-9
    assert np.all(inclusion_margins(K_SOUND, reg) >= -1e-12)
    assert np.all(value_margins(reg) >= -1e-12)


def test_the_vertices_cover_the_envelope_so_the_rate_holds_at_random_states_inside_it(design):
    reg = design.region
    rng = np.random.default_rng(7)
    for _ in range(300):
        x = np.array([rng.uniform(-3, 3), rng.uniform(-1, 1) * ENV.flight_path_max_rad])
        u = np.array([rng.uniform(-1, 1) * ENV.roll_max_rad, rng.uniform(ENV.load_factor_min, ENV.load_factor_max)])
        L1, L2 = vertex_blocks(
            np.array([math.sin(x[1]), 1 / math.cos(u[0]) ** 2, u[1] * math.sin(u[0]), math.cos(u[0]), 25.0])
        )
        assert np.allclose(L2[:2], -PLANT.B(x, u)) and np.allclose(L1[:2, :2], PLANT.A(x, u))
        assert sector_decay_rate(closed_loop_jacobian(L1, L2, K_SOUND), L2, reg.P, reg.T, reg.G) >= reg.beta - 1e-7


def test_the_rate_fails_just_outside_the_envelope_for_some_state(design):
    # the check is not vacuous: far outside the envelope (here φ = 80°) the sector rate drops below β
    reg = design.region
    worst = math.inf
    for nz in (0.0, 3.0):
        for phi in (math.radians(80), -math.radians(80)):
            x, u = np.array([0.0, 0.8]), np.array([phi, nz])
            L1 = np.zeros((4, 4))
            L1[:2, :2] = PLANT.A(x, u)
            L1[2:, :2] = np.eye(2)
            L2 = np.vstack([-PLANT.B(x, u), np.zeros((2, 2))])
            worst = min(worst, sector_decay_rate(L1 + L2 @ K_SOUND, L2, reg.P, reg.T, reg.G))
    assert worst < reg.beta


def test_the_level_is_exact_one_inclusion_or_value_row_is_tight(design):
    reg = design.region
    margins = np.concatenate([inclusion_margins(K_SOUND, reg), value_margins(reg)])
    assert np.min(np.abs(margins)) < 1e-9
    # the same P, G with a level 1 % larger violates a row: the level is the largest one
    from dataclasses import replace

    bigger = replace(reg, level=1.01 * reg.level)
    assert np.min(np.concatenate([inclusion_margins(K_SOUND, bigger), value_margins(bigger)])) < 0
    assert level_for(
        K_SOUND, reg.P, reg.G, reg.rate_limits, reg.d_bar, reg.value_rows, reg.value_bounds
    ) == pytest.approx(reg.level, rel=1e-12)


def test_the_roll_row_is_exactly_the_roll_limit():
    H, b = value_constraints(ENV)
    for phi in (ENV.roll_max_rad, -ENV.roll_max_rad):
        xi = _xi(np.zeros(2), np.array([phi, 1.0]))
        assert abs(H[0] @ xi) == pytest.approx(b[0], rel=1e-12)
    xi = _xi(np.zeros(2), np.array([1.001 * ENV.roll_max_rad, 1.0]))
    assert abs(H[0] @ xi) > b[0]


def test_the_load_factor_rows_keep_n_z_inside_its_limits_at_every_airspeed_up_to_the_fastest():
    H, b = value_constraints(ENV)
    rng = np.random.default_rng(2)
    inside = 0
    for _ in range(20000):
        phi = rng.uniform(-1.1, 1.1) * ENV.roll_max_rad
        gam = rng.uniform(-1.1, 1.1) * ENV.flight_path_max_rad
        nz = rng.uniform(-1.0, 5.0)
        V = rng.uniform(0.6, 1.0) * ENV.airspeed_max_m_s
        k = GRAVITY_M_S2 / V  # ξ = (−χ̇, −γ̇, e_χ, e_γ) from the plant equations at airspeed V
        xi = np.array([-k * math.tan(phi), -k * (nz * math.cos(phi) - math.cos(gam)), 0.0, -gam])
        if np.all(np.abs(H @ xi) <= b):
            inside += 1
            assert ENV.load_factor_min <= nz <= ENV.load_factor_max
            assert abs(phi) <= ENV.roll_max_rad and abs(gam) <= ENV.flight_path_max_rad
    assert inside > 1000


def test_the_load_factor_rows_follow_the_relation_not_a_box():
    """Level flight, wings level: n_z = 1.9 passes the rows, which a box |ξ₁| ≤ (g/V) min(n_max cos φ_max − 1,
    cos γ_max − n_min) (n_z ≤ 1.64 here) would not; rows are two-sided for a centred E, so −q ≤ cos γ caps
    q = n_z − 1 at 1 in level flight; n_z beyond n_max never passes."""
    H, b = value_constraints(ENV)
    box = min(ENV.load_factor_max * math.cos(ENV.roll_max_rad) - 1, math.cos(ENV.flight_path_max_rad))
    assert 1.0 + box < 1.9
    for nz in (1.0, 1.9):
        assert np.all(np.abs(H @ _xi(np.zeros(2), np.array([0.0, nz]))) <= b)
    assert not np.all(np.abs(H @ _xi(np.zeros(2), np.array([0.0, 1.01 * ENV.load_factor_max]))) <= b)


def test_the_start_is_reported_outside_the_region_with_its_scale(design):
    assert not design.start_inside
    assert 0 < design.start_scale < 1
    reg = design.region
    assert lyapunov_value(design.start_scale * design.xi0, reg.P) == pytest.approx(reg.level, rel=1e-6)


def test_iss_level_and_the_largest_disturbance_bound_are_consistent(design):
    reg = design.region
    assert math.isfinite(reg.mu) and reg.mu > 0
    s = design.d_bar_scale_max
    assert reg.iss_inside == (s >= 1.0)
    # at s the ISS level meets the (shrunk) level; 1 % beyond it does not
    for scale, expect in ((0.99 * s, True), (1.01 * s, False)):
        c = level_for(K_SOUND, reg.P, reg.G, reg.rate_limits, scale * reg.d_bar, reg.value_rows, reg.value_bounds)
        assert (reg.mu * scale**2 * float(reg.d_bar @ reg.d_bar) <= c) == expect


def test_the_iss_inequality_holds_at_every_vertex(design):
    reg = design.region
    n = 2
    D = np.vstack([np.eye(n), np.zeros((2, n))])
    b = design.iss_beta
    for v in design.vertices:
        L1, L2 = vertex_blocks(v)
        J = L1 + L2 @ K_SOUND
        TG = np.diag(reg.T) @ reg.G
        C = -reg.P @ L2 + reg.G.T @ np.diag(reg.T)
        M = np.block(
            [
                [J.T @ reg.P + reg.P @ J + b * reg.P, -reg.P @ J @ D, C],
                [(-reg.P @ J @ D).T, -b * reg.mu * np.eye(n), -(TG @ D).T],
                [C.T, -(TG @ D), -2 * np.diag(reg.T)],
            ]
        )
        assert np.linalg.eigvalsh(0.5 * (M + M.T))[-1] <= 1e-8 * max(1.0, reg.mu)


def test_the_box_has_sixteen_corners_for_one_airspeed_and_thirty_two_for_a_range():
    assert envelope_vertices(ENV).shape == (16, 5)
    env2 = EnvelopeSpec(ENV.roll_max_rad, ENV.flight_path_max_rad, 0.0, 3.0, 20.0, 30.0)
    assert envelope_vertices(env2).shape == (32, 5)


def test_a_gain_that_no_common_certificate_covers_is_reported_infeasible():
    s = RegionDesignSettings(rate_limits=np.array([1.0, 2.0]), d_bar=np.zeros(2))
    bad = join_gains(-1.0 * np.eye(2), 2.0 * np.eye(2))  # destabilising Kp
    res = design_region(bad, ENV, s, _xi(np.radians([10.0, 5.0]), np.array([0.0, 1.0])))
    assert res.region is None and not res.check_ok and res.status.startswith("infeasible")
