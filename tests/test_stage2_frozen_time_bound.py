"""The frozen-time problem's norm bound ‖K + ΔK‖₂ ≤ k_max, where stage 1 found no region (disturbance L = 1.0)."""

import numpy as np
import pytest

from fcbridge.config import apply_overrides, config_from_dict
from fcbridge.control.jacobian import closed_loop_blocks, closed_loop_jacobian
from fcbridge.control.stage2.backends import make_solver
from fcbridge.control.stage2.backends.native_frozen_time import FastBoundedStage2Solver
from fcbridge.control.stage2.policy import CompensationPolicy
from fcbridge.control.stage2.problems.frozen_time import frozen_time_problem
from fcbridge.control.stage2.solution import SOLUTION_STATUSES
from fcbridge.control.stage2.verifier import verified_rate
from fcbridge.controller import build_controller
from fcbridge.gains import plant_from_config, resolve_gains


@pytest.fixture(scope="module")
def no_region():
    cfg = config_from_dict(apply_overrides({}, ["scenario.disturbance_level=1.0"]))
    gains = resolve_gains(cfg)
    assert gains.region is None  # the design reports no region at this disturbance level
    return cfg, gains, plant_from_config(cfg)


def _states(plant, K, n=12, seed=1):
    """(J, L2) at seeded states around trim, inputs spread wide enough that ΔK wants a larger gain."""
    rng = np.random.default_rng(seed)
    x0, u0 = plant.trim()
    for _ in range(n):
        x = x0 + 0.3 * rng.normal(size=x0.shape)
        u = u0 + np.array([0.6, 0.8]) * rng.normal(size=u0.shape)
        L1, L2 = closed_loop_blocks(plant.A(x, u), plant.B(x, u))
        yield closed_loop_jacobian(L1, L2, K), L2


def _norm(K, dk):
    return float(np.linalg.norm(K + dk, 2))


@pytest.mark.parametrize("backend", ["fast", "clarabel", "cvxpy"])
def test_every_backend_keeps_the_norm_where_the_unbounded_problem_breaks_it(no_region, backend):
    cfg, gains, plant = no_region
    c, k_max = cfg.compensation, cfg.design.k_max
    free = frozen_time_problem(gains.P, plant.n_inputs, c.delta, c.rho)
    bounded = frozen_time_problem(gains.P, plant.n_inputs, c.delta, c.rho, K=gains.K, k_max=k_max)
    assert bounded.k_max == k_max  # the sound K is inside the budget, so the bound is the budget itself
    reference, solver = make_solver(free, "clarabel"), make_solver(bounded, backend)
    if backend == "fast":
        assert isinstance(solver, FastBoundedStage2Solver)
    broken = 0
    for J, L2 in _states(plant, gains.K):
        H, G = free.tick_data(J, L2)
        broken += _norm(gains.K, reference.solve(H, G).delta_k) > k_max
        sol = solver.solve_native(H, G) if backend == "fast" else solver.solve(H, G)
        assert sol.status in SOLUTION_STATUSES
        assert _norm(gains.K, sol.delta_k) <= k_max
        assert np.all(np.abs(sol.delta_k) <= c.delta * (1 + 1e-9))
    assert broken >= 3  # without the bound, ΔK takes the gain out of the budget at these states


def test_without_a_region_the_controller_flies_only_gains_inside_the_budget(no_region):
    cfg, gains, plant = no_region
    policy = build_controller(cfg, gains, plant, "online").policy
    assert isinstance(policy, CompensationPolicy) and policy.problem.k_max == cfg.design.k_max
    sources = []
    for J, L2 in _states(plant, gains.K, seed=2):
        r = policy.step(J, L2)
        sources.append(r.source)
        assert _norm(gains.K, r.delta_k) <= cfg.design.k_max * (1 + 1e-12)
    assert sources.count("solver") >= len(sources) // 2


def test_the_verifier_rejects_a_gain_over_the_bound_that_it_would_otherwise_certify(no_region):
    cfg, gains, plant = no_region
    c = cfg.compensation
    pr = frozen_time_problem(gains.P, plant.n_inputs, c.delta, c.rho)
    J, L2 = next(_states(plant, gains.K))
    H, G = pr.tick_data(J, L2)
    dk = make_solver(pr, "clarabel").solve(H, G).delta_k
    k = _norm(gains.K, dk)
    tau = verified_rate(H, G, gains.P, dk, c.delta)
    assert np.isfinite(tau)
    assert verified_rate(H, G, gains.P, dk, c.delta, K=gains.K, k_max=k * (1 + 1e-9)) == tau
    assert verified_rate(H, G, gains.P, dk, c.delta, K=gains.K, k_max=k * (1 - 1e-9)) == float("-inf")
