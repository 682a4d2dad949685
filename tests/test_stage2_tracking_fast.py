"""Tests for the compiled tracking backend (stage2.backends.native_tracking): agreement with the cvxpy reference in
objective value over the states of a flown trajectory, every answer through the region verifier, the phase-I start
where K alone is slower than τ_floor, and the Clarabel fallbacks (library missing, solve not finished)."""

import warnings

import numpy as np
import pytest

from fcbridge.config import load_config
from fcbridge.control.jacobian import closed_loop_blocks, closed_loop_jacobian
from fcbridge.control.stage2.backends import make_solver
from fcbridge.control.stage2.backends.native import FastSolverFallbackWarning, FastSolverUnavailable
from fcbridge.control.stage2.backends.native_region import FastRegionSettings
from fcbridge.control.stage2.backends.native_tracking import FastTrackingSolver, make_fast_tracking_solver
from fcbridge.control.stage2.backends.tracking_clarabel import ClarabelTrackingSolver
from fcbridge.control.stage2.backends.tracking_cvxpy import CvxpyTrackingSolver
from fcbridge.control.stage2.problems.region import region_stage2_problem
from fcbridge.control.stage2.problems.tracking import TrackingSettings, tracking_problem
from fcbridge.control.stage2.tracking_policy import TrackingCompensationPolicy
from fcbridge.control.stage2.verifier import RegionVerifier
from fcbridge.controller import build_controller
from fcbridge.gains import lqr_design, plant_from_config, resolve_gains
from sim.closed_loop import run_closed_loop

CONFIG = load_config(None, ["scenario.duration_s=4.0"])
GAINS = resolve_gains(CONFIG)
PLANT = plant_from_config(CONFIG)
LQR = lqr_design(CONFIG, PLANT)
BASE = region_stage2_problem(GAINS.region, GAINS.K, CONFIG.compensation.delta, CONFIG.compensation.rho)
TAU_MIN = CONFIG.certificate.tau_min_fraction * GAINS.region.beta
NK, NV = BASE.n_inputs * BASE.n_state, BASE.n_vars


def _problem(objective, **kw):
    return tracking_problem(BASE, TrackingSettings(objective, **kw), LQR.S, LQR.Q, TAU_MIN)


def _x(dk):
    return np.r_[np.ravel(dk), np.zeros(NV - NK)]


@pytest.fixture(scope="module")
def trajectory():
    """(J, L2, ξ̂) at 100 ticks of a 4 s closed-loop flight of the default scenario."""
    rec = run_closed_loop(CONFIG, build_controller(CONFIG, GAINS, PLANT))
    out = []
    for k in np.linspace(0, rec.xi.shape[0] - 1, 100).round().astype(int):
        L1, L2 = closed_loop_blocks(PLANT.A(rec.x[k], rec.u[k]), PLANT.B(rec.x[k], rec.u[k]))
        out.append((closed_loop_jacobian(L1, L2, GAINS.K), L2, np.asarray(rec.xi[k], dtype=float)))
    return out


@pytest.mark.parametrize("objective", ["cost_to_go", "horizon"])
def test_native_matches_cvxpy_over_a_trajectory_and_every_answer_passes_the_verifier(objective, trajectory):
    pr = _problem(objective)
    fast, ref = FastTrackingSolver(pr), CvxpyTrackingSolver(pr)
    verifier = RegionVerifier(BASE)
    compared = 0
    for J, L2, xi in trajectory:
        obj = pr.objective(J, L2, xi)
        a, b = fast.solve_native(J, L2, obj), ref.solve(J, L2, obj)
        assert a.status == "solved", a.status  # the compiled solver alone, no fallback
        assert verifier.rate(J, L2, a.delta_k) >= TAU_MIN
        assert np.abs(a.delta_k).max() <= pr.box
        if b.status != "solved":
            continue
        compared += 1
        fa, fb = obj.value(_x(a.delta_k)), obj.value(_x(b.delta_k))
        assert abs(fa - fb) <= 1e-6 * max(abs(fb), 1e-12 / obj.scale), (fa, fb)
    assert compared >= 95
    assert fast.native_failures == 0


def _slow_state(pr):
    """A state where ΔK = 0 certifies a rate below τ_floor (the phase-I start), with a nonzero error."""
    verifier = RegionVerifier(BASE)
    rng = np.random.default_rng(11)
    for _ in range(400):
        x = np.array([0.0, rng.uniform(-0.6, 0.6)])
        u = np.array([rng.uniform(-0.9, 0.9), rng.uniform(0.4, 2.2)])
        L1, L2 = closed_loop_blocks(PLANT.A(x, u), PLANT.B(x, u))
        J = closed_loop_jacobian(L1, L2, GAINS.K)
        if verifier.rate(J, L2, np.zeros((2, 4))) < pr.tau_floor:
            return J, L2, rng.normal(size=4) * 0.1
    pytest.skip("no state of the envelope where K alone is slower than τ_floor")


def test_phase_one_start_where_k_alone_is_slower_than_the_floor():
    pr = _problem("cost_to_go", rho_floor=1e-3)
    pr = tracking_problem(BASE, pr.settings, LQR.S, LQR.Q, TAU_MIN * 3.0)
    J, L2, xi = _slow_state(pr)
    obj = pr.objective(J, L2, xi)
    fast, ref = FastTrackingSolver(pr), CvxpyTrackingSolver(pr)
    a, b = fast.solve_native(J, L2, obj), ref.solve(J, L2, obj)
    assert fast.last_info["newton"] > fast.last_info["outer"]
    if b.status not in ("solved", "almost_solved"):
        assert a.status == "infeasible_start"
        return
    assert a.status == "solved"
    assert RegionVerifier(BASE).rate(J, L2, a.delta_k) >= pr.tau_floor * (1 - 1e-9)
    fa, fb = obj.value(_x(a.delta_k)), obj.value(_x(b.delta_k))
    assert abs(fa - fb) <= 1e-6 * max(abs(fb), 1e-12 / obj.scale)


def test_fast_is_the_registry_default_and_falls_back_to_clarabel_without_the_library():
    pr = _problem("horizon")
    assert isinstance(make_solver(pr, "fast"), FastTrackingSolver)

    def missing():
        raise FastSolverUnavailable("test: no library")

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        solver = make_fast_tracking_solver(pr, loader=missing)
    assert isinstance(solver, ClarabelTrackingSolver)
    assert any(issubclass(w.category, FastSolverFallbackWarning) for w in caught)


def test_a_solve_the_native_code_cannot_finish_is_resolved_by_clarabel_and_counted(trajectory):
    pr = _problem("cost_to_go")
    starved = FastTrackingSolver(pr, settings=FastRegionSettings(max_newton=2, gap_tol=1e-9, loose_tol=1e-7))
    J, L2, xi = trajectory[10]
    obj = pr.objective(J, L2, xi)
    assert starved.solve_native(J, L2, obj).status == "max_iterations"
    with pytest.warns(FastSolverFallbackWarning):
        sol = starved.solve(J, L2, obj)
    ref = ClarabelTrackingSolver(pr).solve(J, L2, obj)
    assert sol.status == ref.status == "solved" and starved.native_failures == 1
    assert np.allclose(sol.delta_k, ref.delta_k)


def test_invalid_input_is_refused_without_calling_the_library(trajectory):
    pr = _problem("horizon")
    fast = FastTrackingSolver(pr)
    J, L2, xi = trajectory[0]
    obj = pr.objective(J, L2, xi)
    bad = J.copy()
    bad[0, 0] = np.nan
    assert fast.solve(bad, L2, obj).status == "invalid_input"
    assert fast.solve(J, L2, None).status == "invalid_input"
    assert fast.native_failures == 0


def test_the_compiled_horizon_objective_is_the_numpy_one_and_the_policy_uses_it(trajectory):
    pr = _problem("horizon", horizon_s=1.0, horizon_steps=7, rho_error=0.3)
    fast = FastTrackingSolver(pr)
    for J, L2, xi in trajectory[::10]:
        a, b = pr.objective(J, L2, xi), fast.objective(J, L2, xi)
        assert np.allclose(b.Q, a.Q, rtol=1e-11, atol=1e-11 * np.abs(a.Q).max())
        assert np.allclose(b.q, a.q, rtol=1e-11, atol=1e-11 * np.abs(a.q).max())
        assert b.constant == pytest.approx(a.constant, rel=1e-11) and b.scale == pytest.approx(a.scale, rel=1e-11)
    J, L2, xi = trajectory[50]
    fast._h_J[:] = np.inf  # data the C builder refuses: non-finite, and sizes beyond its limits
    assert fast._lib.horizon(*fast._h_ptrs) != 0
    sizes = np.array([9, 2, 5, NV], dtype=np.intc)
    assert fast._lib.horizon(sizes.ctypes.data, *fast._h_ptrs[1:]) != 0
    pol = TrackingCompensationPolicy(fast, pr, TAU_MIN)
    res = pol.step(J, L2, xi)
    assert res.verified and pol.last_objective is not None and pol.last_objective is fast._built
    assert np.allclose(pol.last_objective.Q, pr.objective(J, L2, xi).Q, rtol=1e-11, atol=1e-14)


def test_the_tau_margin_raises_the_floor_every_answer_clears(trajectory):
    plain, raised = _problem("horizon"), _problem("horizon", tau_margin=0.5)
    assert raised.tau_floor == pytest.approx(1.5 * plain.tau_floor, rel=1e-12)
    fast, verifier = FastTrackingSolver(raised), RegionVerifier(BASE)
    for J, L2, xi in trajectory[::5]:
        a = fast.solve_native(J, L2, fast.objective(J, L2, xi))
        assert a.status == "solved" and verifier.rate(J, L2, a.delta_k) >= raised.tau_floor * (1 - 1e-9)
    with pytest.raises(ValueError, match="tau_margin"):
        TrackingSettings("horizon", tau_margin=-0.1)


def test_the_shared_sector_terms_give_the_answer_of_a_plain_solve(trajectory):
    pr = _problem("horizon")
    fast, verifier = FastTrackingSolver(pr), RegionVerifier(BASE)
    for J, L2, xi in trajectory[::20]:
        obj = fast.objective(J, L2, xi)
        a = fast.solve_with_terms(J, L2, obj, *verifier.sector_terms(L2))
        b = fast.solve(J, L2, obj)
        assert a.status == b.status == "solved" and np.array_equal(a.delta_k, b.delta_k)
    assert fast.solve_with_terms(J, L2, None, *verifier.sector_terms(L2)).status == "invalid_input"


def test_the_data_hold_the_objective_passed_whichever_was_built_last(trajectory):
    pr = _problem("horizon")
    fast, fresh = FastTrackingSolver(pr), FastTrackingSolver(pr)
    (J, L2, xi), (J2, L22, xi2) = trajectory[40], trajectory[60]
    built = fast.objective(J, L2, xi)  # written into the solver's data in place
    other = pr.objective(J2, L22, xi2)  # the numpy builder's: copied in
    a = fast.solve_native(J, L2, built)
    b = fast.solve_native(J2, L22, other)
    c = fast.solve_native(J, L2, built)  # copied back in: the data held `other`
    assert a.status == b.status == c.status == "solved"
    assert np.array_equal(a.delta_k, c.delta_k)
    assert np.array_equal(b.delta_k, fresh.solve_native(J2, L22, other).delta_k)
