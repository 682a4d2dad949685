"""Tests for the compiled region stage-2 solver (fcbridge.control.stage2.backends.native_region) against cvxpy and numpy."""

import math
import warnings

import numpy as np
import pytest

from fcbridge.config import load_config
from fcbridge.control.jacobian import closed_loop_blocks, closed_loop_jacobian
from fcbridge.control.region.certificate import sector_lmi
from fcbridge.control.stage2.backends.clarabel_region import ClarabelRegionStage2Solver
from fcbridge.control.stage2.backends.cvxpy_backend import CvxpyRegionStage2Solver
from fcbridge.control.stage2.backends.native import (
    REGION_LIBRARY,
    FastSolverFallbackWarning,
    FastSolverUnavailable,
    load_native,
)
from fcbridge.control.stage2.backends.native_region import (
    FastRegionSettings,
    FastRegionStage2Solver,
    make_fast_region_solver,
)
from fcbridge.control.stage2.policy import RegionCompensationPolicy
from fcbridge.control.stage2.problems.region import region_stage2_problem
from fcbridge.control.stage2.verifier import check_region_gain
from fcbridge.gains import plant_from_config, resolve_gains
from support.regions import hand_region

try:
    load_native(REGION_LIBRARY)
    HAVE_NATIVE = True
except FastSolverUnavailable:
    HAVE_NATIVE = False

native = pytest.mark.skipif(not HAVE_NATIVE, reason="compiled region solver not built (no C compiler at install)")

CONFIG = load_config(None)
GAINS = resolve_gains(CONFIG)
PLANT = plant_from_config(CONFIG)
K = GAINS.K
DELTA, RHO = CONFIG.compensation.delta, CONFIG.compensation.rho


REGION = hand_region(CONFIG, GAINS)
PROBLEM = region_stage2_problem(REGION, K, DELTA, RHO)


def _state(x, u):
    x, u = np.asarray(x, float), np.asarray(u, float)
    L1, L2 = closed_loop_blocks(PLANT.A(x, u), PLANT.B(x, u))
    return closed_loop_jacobian(L1, L2, K), L2


def _random_states(rng, count):
    """The flight envelope of the config: |γ| ≤ 0.8 rad, |φ| ≤ 60°, n_z ∈ [0.2, 3]."""
    for _ in range(count):
        yield _state([0.0, rng.uniform(-0.8, 0.8)], [rng.uniform(-1.05, 1.05), rng.uniform(0.2, 3.0)])


def _objective(sol):
    return sol.tau - RHO * float(np.sum(np.asarray(sol.delta_k) ** 2))


@native
def test_matches_the_cvxpy_reference_and_passes_the_verifier_on_envelope_states():
    rng = np.random.default_rng(11)
    fast, ref = FastRegionStage2Solver(PROBLEM), CvxpyRegionStage2Solver(PROBLEM)
    worst = 0.0
    for J, L2 in _random_states(rng, 300):
        a, b = fast.solve_native(J, L2), ref.solve(J, L2)
        # Clarabel (the reference) may stop at its reduced tolerances on a state; the τ comparison still holds
        assert a.status in ("solved", "almost_solved") and b.status in ("solved", "almost_solved")
        rel = abs(a.tau - b.tau) / max(1.0, abs(b.tau))
        assert rel <= 1e-5 or _objective(a) >= _objective(b) - 1e-12
        worst = max(worst, rel)
        chk = check_region_gain(PROBLEM, J, L2, a.delta_k)
        # strictly inside: every row, the norm and the box hold, and the exact rate is at least the claim
        assert chk.ok and np.all(chk.margins > 0) and chk.spectral_norm < REGION.k_max
        assert chk.tau >= a.tau - 1e-9 * max(1.0, abs(a.tau))
    assert worst <= 1e-5
    assert fast.native_failures == 0


@native
def test_data_buffer_is_the_schur_complement_of_the_full_sector_lmi_and_the_norm_block():
    rng = np.random.default_rng(3)
    fast = FastRegionStage2Solver(PROBLEM)
    m, N = 2, 4
    nk, nv = m * N, PROBLEM.n_vars
    p = PROBLEM.linear_rows()[0].shape[0]
    d = N + 1
    for J, L2 in _random_states(rng, 40):
        data = fast.data_buffer(J, L2)
        off = p * nv + p + m * d * nv + m * d
        F0s = data[off : off + N * N].reshape(N, N)
        Fs = data[off + N * N : off + N * N + nv * N * N].reshape(nv, N, N)
        off2 = off + N * N + nv * N * N
        F0n = data[off2 : off2 + (m + N) ** 2].reshape(m + N, m + N)
        Fn = data[off2 + (m + N) ** 2 :].reshape(nv, m + N, m + N)
        dK = rng.uniform(-DELTA, DELTA, size=(m, N))
        tau = rng.uniform(-3.0, 3.0)
        x = np.concatenate([dK.ravel(), [tau], rng.uniform(0, 1, size=nv - nk - 1)])
        S0 = F0s + np.tensordot(x, Fs, 1)
        # brute force: the whole (N+m)² sector LMI in numpy, then its Schur complement on −2T
        full = sector_lmi(J + L2 @ dK, L2, REGION.P, REGION.T, REGION.G, tau)
        M, C, T2 = full[:N, :N], full[:N, N:], full[N:, N:]
        schur = M - C @ np.linalg.solve(T2, C.T)
        np.testing.assert_allclose(np.linalg.eigvalsh(S0), np.linalg.eigvalsh(-schur), rtol=1e-10, atol=1e-9)
        assert (np.linalg.eigvalsh(full)[-1] <= 0) == (np.linalg.eigvalsh(S0)[0] >= 0)
        # the norm block [[k I, K + ΔK], [·, k I]]: eigenvalues k ± σ_i and k
        S1 = F0n + np.tensordot(x, Fn, 1)
        sv = np.linalg.svd(K + dK, compute_uv=False)
        k = PROBLEM.k_solve
        expect = np.sort(np.concatenate([k + sv, k - sv, np.full(N - m, k)]))
        np.testing.assert_allclose(np.linalg.eigvalsh(S1), expect, rtol=1e-12, atol=1e-12)


@native
def test_policy_with_the_compiled_backend_flies_only_verified_gains():
    rng = np.random.default_rng(21)
    pol = RegionCompensationPolicy(FastRegionStage2Solver(PROBLEM), PROBLEM)
    from_solver = 0
    for J, L2 in _random_states(rng, 60):
        r = pol.step(J, L2)
        if r.verified:
            chk = check_region_gain(PROBLEM, J, L2, r.delta_k)
            assert chk.ok and chk.tau >= 1e-3 and math.isclose(chk.tau, r.tau)
        else:
            assert r.source == "zero_uncertified" and not np.any(r.delta_k)
        from_solver += r.source == "solver"
    assert from_solver >= 50


@native
def test_non_finite_and_misshapen_input_is_refused_without_a_call():
    fast = FastRegionStage2Solver(PROBLEM)
    J, L2 = _state([0.0, 0.2], [0.3, 1.1])
    bad = J.copy()
    bad[1, 2] = np.nan
    assert fast.solve(bad, L2).status == "invalid_input"
    assert fast.solve(J, L2[:, :1]).status == "invalid_input"
    assert fast.solve(J, np.full_like(L2, np.inf)).status == "invalid_input"
    assert fast.native_failures == 0
    assert fast.solve(J, L2).status == "solved"


@native
def test_k_outside_the_rows_has_no_barrier_start_and_goes_to_clarabel():
    big = region_stage2_problem(hand_region(CONFIG, GAINS, level_factor=40.0), K, DELTA, RHO)
    fast = FastRegionStage2Solver(big)
    J, L2 = _state([0.0, 0.2], [0.3, 1.1])
    assert fast.solve_native(J, L2).status == "infeasible_start"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FastSolverFallbackWarning)
        sol = fast.solve(J, L2)
    ref = ClarabelRegionStage2Solver(big).solve(J, L2)
    assert sol.status == ref.status and fast.native_failures == 1
    if sol.status in ("solved", "almost_solved"):  # a ΔK that pulls K back inside, verified as any other
        assert math.isclose(sol.tau, ref.tau, rel_tol=1e-6)


@native
def test_bad_options_are_refused_by_the_compiled_code():
    fast = FastRegionStage2Solver(PROBLEM, settings=FastRegionSettings(mu=1.0))
    J, L2 = _state([0.0, 0.2], [0.3, 1.1])
    assert fast.solve_native(J, L2).status == "invalid_input"


@native
def test_iteration_budget_ends_without_a_solution_or_with_a_loose_one():
    fast = FastRegionStage2Solver(PROBLEM, settings=FastRegionSettings(max_newton=3))
    J, L2 = _state([0.0, 0.2], [0.3, 1.1])
    sol = fast.solve_native(J, L2)
    assert sol.status in ("max_iterations", "almost_solved")
    if sol.status == "max_iterations":
        assert math.isnan(sol.tau) and not np.any(sol.delta_k)


def test_missing_library_falls_back_to_clarabel_with_one_warning():
    def missing():
        raise FastSolverUnavailable("no library in this test")

    with pytest.warns(FastSolverFallbackWarning, match="no library in this test"):
        solver = make_fast_region_solver(PROBLEM, loader=missing)
    assert isinstance(solver, ClarabelRegionStage2Solver)
    J, L2 = _state([0.0, 0.2], [0.3, 1.1])
    assert check_region_gain(PROBLEM, J, L2, solver.solve(J, L2).delta_k).ok
