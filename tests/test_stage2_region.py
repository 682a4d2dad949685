"""Tests for the region problem of fcbridge.control.stage2: the region problem, its cvxpy backends, verifier and policy."""

import math

import numpy as np
import pytest

from fcbridge.config import load_config
from fcbridge.control.jacobian import closed_loop_blocks, closed_loop_jacobian
from fcbridge.control.region.certificate import (
    SaturationRegion,
    inclusion_margins,
    sector_decay_rate,
    sector_lmi,
)
from fcbridge.control.stage2.backends import make_solver
from fcbridge.control.stage2.backends.cvxpy_backend import CvxpyRegionStage2Solver, RebuiltRegionStage2Solver
from fcbridge.control.stage2.faults import FaultInjectingSolver
from fcbridge.control.stage2.policy import RegionCompensationPolicy
from fcbridge.control.stage2.problems.region import region_stage2_problem
from fcbridge.control.stage2.solution import RawStage2Solution
from fcbridge.control.stage2.verifier import check_region_gain, region_verified_rate
from fcbridge.gains import plant_from_config, resolve_gains
from support.regions import hand_region

CONFIG = load_config(None)
GAINS = resolve_gains(CONFIG)
PLANT = plant_from_config(CONFIG)
K = GAINS.K


REGION = hand_region(CONFIG, GAINS)
DELTA, RHO = CONFIG.compensation.delta, CONFIG.compensation.rho
PROBLEM = region_stage2_problem(REGION, K, DELTA, RHO)


def _state(x, u):
    L1, L2 = closed_loop_blocks(
        PLANT.A(np.asarray(x, float), np.asarray(u, float)), PLANT.B(np.asarray(x, float), np.asarray(u, float))
    )
    return closed_loop_jacobian(L1, L2, K), L2


def _random_states(rng, count):
    """J, L2 over the flight envelope of the config: |γ| ≤ 0.8, |φ| ≤ 60°, n_z ∈ [0.2, 3]."""
    for _ in range(count):
        yield _state([0.0, rng.uniform(-0.8, 0.8)], [rng.uniform(-1.05, 1.05), rng.uniform(0.2, 3.0)])


def _objective(sol):
    return sol.tau - RHO * float(np.sum(np.asarray(sol.delta_k) ** 2))


def test_hand_region_admits_k_itself():
    assert np.all(inclusion_margins(K, REGION) > 0)
    assert np.linalg.norm(K, 2) < REGION.k_max


def test_solver_data_describe_the_same_feasible_set_as_the_verifier():
    # a random x: the conic rows (linear, SOC, spectral LMI) hold iff the verifier's rows and norm hold
    rng = np.random.default_rng(2)
    A, b = PROBLEM.linear_rows()
    cones = PROBLEM.cone_rows()
    F0, F = PROBLEM.spectral_lmi()
    m, N, n = 2, 4, 2
    agree = 0
    for _ in range(400):
        dK = rng.uniform(-DELTA, DELTA, size=(m, N)) * rng.choice([0.05, 0.3, 1.0])
        w = np.abs((K + dK - REGION.G)[:, :n])  # the tightest w
        x = np.concatenate([dK.ravel(), [0.0], w.ravel()])
        lin_ok = np.all(A @ x <= b + 1e-12)
        soc_ok = all((z0 + Z @ x)[0] >= np.linalg.norm((z0 + Z @ x)[1:]) for Z, z0 in cones)
        spec_ok = np.linalg.eigvalsh(F0 + np.tensordot(x, F, 1))[0] >= 0
        chk = check_region_gain(PROBLEM, *_state([0, 0.1], [0.2, 1.0]), dK)
        exact = bool(np.all(chk.margins >= 1e-6)) and chk.spectral_norm <= REGION.k_max * (1 - 1e-6)
        loose = bool(np.all(chk.margins >= -1e-6)) and chk.spectral_norm <= REGION.k_max * (1 + 1e-6)
        conic = bool(lin_ok and soc_ok and spec_ok)
        assert (not exact or conic) and (not conic or loose)
        agree += conic
    assert 20 < agree < 380  # both verdicts occur


def test_schur_form_of_the_sector_lmi_matches_the_full_6x6_lmi():
    rng = np.random.default_rng(4)
    for J, L2 in _random_states(rng, 30):
        dK = rng.uniform(-DELTA, DELTA, size=(2, 4))
        tau = rng.uniform(-2, 2)
        Hs, PL2 = PROBLEM.sector_data(J, L2)
        reduced = Hs + PL2 @ dK + (PL2 @ dK).T + tau * REGION.P
        full = sector_lmi(J + L2 @ dK, L2, REGION.P, REGION.T, REGION.G, tau)
        # S ⪯ 0 ⇔ reduced ⪯ 0 (Schur complement of −2T): the signs of the top eigenvalues agree
        assert (np.linalg.eigvalsh(full)[-1] <= 0) == (np.linalg.eigvalsh(reduced)[-1] <= 0)
        # and the rate at which the reduced form stops holding is the region's sector rate
        Li = np.linalg.inv(np.linalg.cholesky(REGION.P))
        base = Hs + PL2 @ dK + (PL2 @ dK).T
        rate = -np.linalg.eigvalsh(Li @ base @ Li.T)[-1]
        assert math.isclose(
            rate, sector_decay_rate(J + L2 @ dK, L2, REGION.P, REGION.T, REGION.G), rel_tol=1e-9, abs_tol=1e-9
        )


def test_dpp_and_rebuilt_answers_pass_the_verifier_and_beat_every_sampled_feasible_point():
    rng = np.random.default_rng(7)
    dpp, rebuilt = CvxpyRegionStage2Solver(PROBLEM), RebuiltRegionStage2Solver(PROBLEM)
    for J, L2 in _random_states(rng, 6):
        a, b = dpp.solve(J, L2), rebuilt.solve(J, L2)
        assert a.status == b.status == "solved"
        assert math.isclose(a.tau, b.tau, rel_tol=1e-6, abs_tol=1e-6)
        chk = check_region_gain(PROBLEM, J, L2, a.delta_k)
        assert chk.ok and chk.tau >= a.tau - 1e-6
        # ground truth from outside the solver: random feasible ΔK, each with its exact best τ
        best = _objective(a)
        for _ in range(300):
            dK = a.delta_k + rng.normal(scale=rng.choice([1e-3, 1e-2, 1e-1]), size=(2, 4))
            tau = region_verified_rate(PROBLEM, J, L2, dK)
            if math.isfinite(tau):
                assert min(tau, PROBLEM.tau_max) - RHO * float(np.sum(dK**2)) <= best + 1e-6


def test_known_optimum_when_the_input_does_not_reach_the_lmi():
    # L2 = 0: ΔK cannot move the LMI, so the optimum is ΔK = 0 and τ* = the sector rate of K
    J, _ = _state([0.0, 0.3], [0.4, 1.3])
    L2 = np.zeros((4, 2))
    sol = CvxpyRegionStage2Solver(region_stage2_problem(REGION, K, DELTA, 1.0)).solve(J, L2)
    assert sol.status == "solved"
    assert np.max(np.abs(sol.delta_k)) <= 1e-6
    assert math.isclose(sol.tau, sector_decay_rate(J, L2, REGION.P, REGION.T, REGION.G), rel_tol=1e-6)


def test_verifier_flips_just_past_the_spectral_norm_and_the_inclusion_rows():
    J, L2 = _state([0.0, 0.1], [0.2, 1.0])
    # scale a direction until ‖K + ΔK‖₂ = k_max exactly, then step either side
    d = np.full((2, 4), 0.25)
    lo, hi = 0.0, 10.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if np.linalg.norm(K + mid * d, 2) < REGION.k_max else (lo, mid)
    wide = SaturationRegion(
        **{**{f: getattr(REGION, f) for f in REGION.__slots__}, "level": 1e-9, "rate_limits": np.array([50.0, 50.0])}
    )
    pr = region_stage2_problem(wide, K, 10.0, RHO)
    assert check_region_gain(pr, J, L2, lo * (1 - 1e-6) * d).spectral_norm < wide.k_max
    assert check_region_gain(pr, J, L2, lo * (1 - 1e-6) * d).ok
    assert not check_region_gain(pr, J, L2, lo * (1 + 1e-6) * d).ok
    # inclusion: shrink r_0 to just above / below K's own margin use
    used = REGION.rate_limits[0] - inclusion_margins(K, REGION)[0]
    for factor, ok in ((1 + 1e-6, True), (1 - 1e-6, False)):
        reg = SaturationRegion(
            **{
                **{f: getattr(REGION, f) for f in REGION.__slots__},
                "rate_limits": np.array([used * factor, REGION.rate_limits[1]]),
            }
        )
        assert check_region_gain(region_stage2_problem(reg, K, DELTA, RHO), J, L2, np.zeros((2, 4))).ok == ok
    assert not check_region_gain(PROBLEM, J, L2, np.full((2, 4), DELTA * 1.01)).ok
    assert not check_region_gain(PROBLEM, J, L2, np.full((2, 4), np.nan)).ok


def test_per_tick_verifier_gives_the_verdict_of_the_region_functions():
    rng = np.random.default_rng(13)
    J, L2 = _state([0.0, 0.3], [0.5, 1.4])
    sol = CvxpyRegionStage2Solver(PROBLEM).solve(J, L2)
    seen = set()
    for _ in range(400):
        # around the optimum (rows and norm nearly active) and far from it
        dK = sol.delta_k + rng.normal(scale=rng.choice([1e-7, 1e-4, 1e-2, 0.5]), size=(2, 4))
        chk = check_region_gain(PROBLEM, J, L2, dK)
        fast = region_verified_rate(PROBLEM, J, L2, dK)
        if chk.ok:
            assert math.isclose(fast, chk.tau, rel_tol=1e-10, abs_tol=1e-12)
        else:
            assert fast == float("-inf")
        seen.add(chk.ok)
    assert seen == {True, False}


class _Scripted:
    def __init__(self, answers):
        self.answers = list(answers)

    def solve(self, J, L2):
        return self.answers.pop(0)


def _raw(status, dk, tau=1.0):
    return RawStage2Solution(status=status, delta_k=dk, tau=tau, solve_time_s=1e-4, iterations=3)


def test_policy_falls_back_to_last_verified_then_zero_and_counts():
    J, L2 = _state([0.0, 0.2], [0.4, 1.2])
    good = CvxpyRegionStage2Solver(PROBLEM).solve(J, L2)
    assert region_verified_rate(PROBLEM, J, L2, good.delta_k) > 1e-3
    # in the box but ‖K + ΔK‖₂ far above k_max: only the region verifier can reject it
    too_big = np.full((2, 4), DELTA)
    assert np.linalg.norm(K + too_big, 2) > REGION.k_max
    pol = RegionCompensationPolicy(
        _Scripted(
            [
                _raw("solved", good.delta_k),
                _raw("solved", too_big, 9.0),
                _raw("numerical_error", np.zeros((2, 4)), math.nan),
            ]
        ),
        PROBLEM,
    )
    r = pol.step(J, L2)
    assert r.source == "solver" and r.verified
    r = pol.step(J, L2)
    assert r.source == "last_verified" and r.verified and pol.rejected == 1
    np.testing.assert_allclose(r.delta_k, good.delta_k)
    pol.reset()
    r = pol.step(J, L2)
    tau0 = region_verified_rate(PROBLEM, J, L2, np.zeros((2, 4)))
    assert not np.any(r.delta_k) and r.verified == (tau0 >= 1e-3)
    assert r.source == ("zero" if tau0 >= 1e-3 else "zero_uncertified")
    assert pol.fallbacks == 2


def test_policy_flags_zero_uncertified_when_k_alone_leaves_the_rows():
    tight = SaturationRegion(**{**{f: getattr(REGION, f) for f in REGION.__slots__}, "level": 10.0})
    pr = region_stage2_problem(tight, K, DELTA, RHO)
    J, L2 = _state([0.0, 0.2], [0.4, 1.2])
    pol = RegionCompensationPolicy(CvxpyRegionStage2Solver(pr), pr)
    r = pol.step(J, L2)
    assert r.source == "zero_uncertified" and not r.verified and not np.any(r.delta_k)


@pytest.mark.parametrize("kind, counter", [("exception", "exceptions"), ("wrong", "rejected"), ("nan", "rejected")])
def test_fault_injecting_solver_works_with_the_region_policy(kind, counter):
    J, L2 = _state([0.0, 0.2], [0.4, 1.2])
    inner = CvxpyRegionStage2Solver(PROBLEM)
    pol = RegionCompensationPolicy(
        FaultInjectingSolver(inner, 1.0, (kind,), np.random.default_rng(0), delta=DELTA), PROBLEM
    )
    r = pol.step(J, L2)
    assert r.source != "solver" and np.all(np.isfinite(r.delta_k))
    assert getattr(pol, counter) == 1 and pol.fallbacks == 1


def test_overrun_and_invalid_input_never_fly_an_unverified_gain():
    J, L2 = _state([0.0, 0.2], [0.4, 1.2])
    inner = CvxpyRegionStage2Solver(PROBLEM)
    pol = RegionCompensationPolicy(
        FaultInjectingSolver(inner, 1.0, ("timeout",), np.random.default_rng(0), delta=DELTA, timeout_s=0.01),
        PROBLEM,
        budget_s=0.002,
    )
    r = pol.step(J, L2)
    assert pol.overruns == 1 and r.source != "solver"
    bad = J.copy()
    bad[0, 0] = np.inf
    r = pol.step(bad, L2)
    assert r.status == "invalid_input" and not r.verified and not np.any(r.delta_k)
    assert inner.solve(bad, L2).status == "invalid_input"


@pytest.mark.loopback
def test_region_policy_flies_the_paper_scenario_inside_the_rows_and_the_norm_bound():
    from fcbridge.controller import Controller, limits_from_config
    from sim.closed_loop import run_closed_loop

    # k_max = 6 binds on this run (unconstrained, stage 2 takes ‖K + ΔK‖₂ past 7): the bound must hold anyway
    region = SaturationRegion(**{**{f: getattr(REGION, f) for f in REGION.__slots__}, "k_max": 6.0})
    pr = region_stage2_problem(region, K, DELTA, RHO)
    c = CONFIG.compensation
    pol = RegionCompensationPolicy(make_solver(pr, "fast"), pr, c.tau_min)
    ctrl = Controller(
        PLANT,
        GAINS,
        limits_from_config(CONFIG),
        CONFIG.scenario.reference,
        compensation="online",
        policy=pol,
        tau_min=c.tau_min,
    )
    rec = run_closed_loop(CONFIG, ctrl)
    dks = np.asarray(rec.delta_k)
    assert dks.shape[0] > 1000
    norms = [np.linalg.norm(K + dk, 2) for dk in dks]
    for dk in dks:  # every flown gain: inside the box and the inclusion rows
        assert np.all(np.abs(dk) <= DELTA * (1 + 1e-9))
        assert np.all(inclusion_margins(K + dk, region) >= 0)
    assert max(norms) <= 6.0 and max(norms) > 5.9
    assert pol.exceptions == 0 and pol.fallbacks < 0.01 * dks.shape[0]
