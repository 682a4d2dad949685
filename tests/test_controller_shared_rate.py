"""Tests for the results the control tick shares instead of recomputing: the verifier's sector rate reused by the
certificate flags (and dropped when K changes), the per-problem constants of RegionVerifier, the fast backend's
call without a second input check."""

import dataclasses
import math

import numpy as np
import pytest

from fcbridge.config import Config
from fcbridge.control.jacobian import closed_loop_blocks, closed_loop_jacobian
from fcbridge.control.region.certificate import inclusion_margins
from fcbridge.control.region.flags import RegionFactors, certificate_flags
from fcbridge.control.stage2.backends.native import REGION_LIBRARY, load_native
from fcbridge.control.stage2.backends.native_region import FastRegionStage2Solver
from fcbridge.control.stage2.problems.region import region_stage2_problem
from fcbridge.control.stage2.verifier import RegionVerifier, check_region_gain, region_verified_rate
from fcbridge.controller import build_controller
from fcbridge.gains import plant_from_config, resolve_gains


@pytest.fixture(scope="module")
def setup():
    cfg = Config()
    plant = plant_from_config(cfg)
    return cfg, plant, resolve_gains(cfg)


def _random_states(rng, count):
    for _ in range(count):
        # from tiny errors at trim to far outside E, as in the controller's own flag test
        scale = 10.0 ** rng.uniform(-4, 0)
        x = scale * rng.uniform([-1, -0.5], [1, 0.5])
        u = np.array([scale * rng.uniform(-0.5, 0.5), 1.0 + scale * rng.uniform(-0.3, 0.3)])
        yield x, u, rng.uniform(-0.1, 0.1, 2) * scale


def _flags_from_scratch(controller, plant, K_applied, x, u, e):
    L1, L2 = closed_loop_blocks(plant.A(x, u), plant.B(x, u))
    xi = np.concatenate([-plant.f(x, u), e])
    region = controller.region
    return certificate_flags(
        region, K_applied, closed_loop_jacobian(L1, L2, K_applied), L2, xi, controller.certificate_tau_min
    )


def test_shared_flags_equal_the_flags_computed_from_scratch(setup):
    cfg, plant, gains = setup
    c = build_controller(cfg, gains, plant, "online")
    rng = np.random.default_rng(21)
    seen = {True: 0, False: 0}
    for x, u, xdot in _random_states(rng, 300):
        c.reset(u)
        tk = c.tick(x, xdot, 0.01)
        ref = _flags_from_scratch(c, plant, gains.K + tk.delta_k, x, u, tk.e)
        assert tk.flags.lmi_ok == ref.lmi_ok and tk.flags.in_region == ref.in_region
        assert tk.flags.v_lyap == ref.v_lyap
        # the same sector rate, J formed as (L1 + L2K) + L2ΔK instead of L1 + L2(K + ΔK)
        assert tk.flags.sector_tau == pytest.approx(ref.sector_tau, rel=1e-9, abs=1e-12)
        seen[tk.flags.certified_nominal] += 1
    assert seen[True] > 30 and seen[False] > 30


def test_a_new_k_stops_the_sharing_until_the_policy_is_rebuilt(setup):
    cfg, plant, gains = setup
    c = build_controller(cfg, gains, plant, "online")
    # 1.5 K breaks ‖K‖₂ ≤ k_max: the old policy still verifies ΔK for the old K, the flags must not believe it
    bigger = dataclasses.replace(gains, K=1.5 * gains.K)
    assert np.linalg.norm(bigger.K, 2) > bigger.region.k_max
    x, u = np.array([1e-3, -1e-3]), np.array([0.0, 1.0])
    c.reset(u)
    before = c.tick(x, np.zeros(2), 0.01)
    assert before.verified and before.flags.lmi_ok
    c.set_gains(bigger)
    c.reset(u)
    after = c.tick(x, np.zeros(2), 0.01)
    assert after.verified  # the policy judged the old K + ΔK
    ref = _flags_from_scratch(c, plant, bigger.K + after.delta_k, x, u, after.e)
    assert not ref.lmi_ok
    assert after.flags.lmi_ok == ref.lmi_ok and after.flags.sector_tau == ref.sector_tau
    # and back to the K the policy was built for: shared again, the same verdict as from scratch
    c.set_gains(gains)
    c.reset(u)
    again = c.tick(x, np.zeros(2), 0.01)
    assert again.flags.lmi_ok and again.flags.sector_tau == again.tau


def test_region_verifier_is_the_function_bit_for_bit_and_agrees_with_the_slow_check(setup):
    cfg, plant, gains = setup
    problem = region_stage2_problem(gains.region, gains.K, cfg.compensation.delta, cfg.compensation.rho)
    verifier = RegionVerifier(problem)
    rng = np.random.default_rng(8)
    finite = 0
    for x, u, _ in _random_states(rng, 200):
        L1, L2 = closed_loop_blocks(plant.A(x, u), plant.B(x, u))
        J = closed_loop_jacobian(L1, L2, gains.K)
        dk = rng.uniform(-1.2, 1.2, (2, 4)) * rng.choice([0.0, 0.1, 1.0])
        tau = verifier.rate(J, L2, dk)
        again = verifier.rate(J, L2, dk)  # the kept constants are not changed by a call
        assert tau == again == region_verified_rate(problem, J, L2, dk)
        slow = check_region_gain(problem, J, L2, dk)
        if slow.ok:
            finite += 1
            assert tau == pytest.approx(slow.tau, rel=1e-9, abs=1e-12)
        else:
            assert tau == -math.inf
    assert finite > 20


def test_solve_with_shared_terms_equals_solve_bit_for_bit(setup):
    cfg, plant, gains = setup
    try:
        native = load_native(REGION_LIBRARY)
    except Exception as exc:  # noqa: BLE001 - the extension is optional
        pytest.skip(f"compiled region solver unavailable: {exc}")
    problem = region_stage2_problem(gains.region, gains.K, cfg.compensation.delta, cfg.compensation.rho)
    solver = FastRegionStage2Solver(problem, native=native)
    verifier = RegionVerifier(problem)
    rng = np.random.default_rng(3)
    for x, u, _ in _random_states(rng, 30):
        L1, L2 = closed_loop_blocks(plant.A(x, u), plant.B(x, u))
        J = closed_loop_jacobian(L1, L2, gains.K)
        PL2, Q = verifier.sector_terms(L2)
        np.testing.assert_array_equal(solver.data_buffer(J, L2), _filled(solver, J, PL2, Q))
        a, b = solver.solve(J, L2), solver.solve_with_terms(J, L2, PL2, Q)
        assert a.status == b.status and a.tau == b.tau
        np.testing.assert_array_equal(a.delta_k, b.delta_k)
        # the verifier with the shared Q is the verifier computing it
        assert verifier.rate(J, L2, b.delta_k, Q) == verifier.rate(J, L2, b.delta_k)


def _filled(solver, J, PL2, Q):
    solver._fill_terms(J, PL2, Q)
    return solver._data.copy()


def test_the_kept_gain_check_follows_every_new_gain(setup):
    _, _, gains = setup
    region = gains.region
    factors = RegionFactors(region)
    rng = np.random.default_rng(11)
    seen = set()
    # the same gain again, gains far past the rows or the norm, and back: the kept answer is never a stale one
    for scale in (0.0, 0.0, 3.0, 0.0, 1e-3, 5.0, 0.0, 2.0, 1e-3):
        Ka = gains.K + scale * rng.normal(size=gains.K.shape)
        want = bool(np.all(inclusion_margins(Ka, region) >= 0.0) and np.linalg.norm(Ka, 2) <= region.k_max * (1 + 1e-9))
        assert factors.gain_ok(Ka) == want == RegionFactors(region).gain_ok(Ka)
        seen.add(want)
    assert seen == {True, False}
