"""Tests for fcbridge.control.stage2 (frozen-time problem, registry, policy, paper EVP2): verification, fallback policy and the paper EVP2 facts."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcbridge.control.certificate import certified_decay_rate, max_eigvalsh, symmetric
from fcbridge.control.jacobian import closed_loop_blocks, closed_loop_jacobian
from fcbridge.control.stage1 import sound as stage1
from fcbridge.control.stage2.backends import make_solver
from fcbridge.control.stage2.paper import paper_evp2
from fcbridge.control.stage2.policy import CompensationPolicy
from fcbridge.control.stage2.problems.frozen_time import frozen_time_problem
from fcbridge.control.stage2.solution import RawStage2Solution
from fcbridge.control.stage2.verifier import verified_rate
from fcbridge.plant import FixedWingKinematic

PLANT = FixedWingKinematic()
L1_0, L2_0 = closed_loop_blocks(*(f(*PLANT.trim()) for f in (PLANT.A, PLANT.B)))
SOUND = stage1.design_sound(L1_0, L2_0)
DELTA = 2.0


def _state_data(x, u):
    L1, L2 = closed_loop_blocks(PLANT.A(x, u), PLANT.B(x, u))
    return closed_loop_jacobian(L1, L2, SOUND.K), L2


POLICY = CompensationPolicy(
    make_solver(frozen_time_problem(SOUND.P, 2, DELTA, 1e-3), "clarabel"), frozen_time_problem(SOUND.P, 2, DELTA, 0.0)
)


@settings(max_examples=60, deadline=None)
@given(chi=st.floats(-3, 3), gamma=st.floats(-1.2, 1.2), phi=st.floats(-1.05, 1.05), nz=st.floats(0.0, 3.0))
def test_every_accepted_delta_k_satisfies_its_lmi(chi, gamma, phi, nz):
    J, L2 = _state_data(np.array([chi, gamma]), np.array([phi, nz]))
    res = POLICY.step(J, L2)
    if res.verified:
        P = SOUND.P
        Jd = J + L2 @ res.delta_k
        M = Jd.T @ P + P @ Jd + res.tau * P
        assert np.linalg.eigvalsh(symmetric(M))[-1] <= 1e-9 * max(1.0, np.abs(M).max())
        assert res.tau >= 1e-3
        assert np.all(np.abs(res.delta_k) <= DELTA * (1 + 1e-9))
    else:
        assert res.source == "zero_uncertified" and not np.any(res.delta_k)


def test_backends_agree_with_each_other_and_with_the_verifier_and_no_sampled_point_beats_them():
    rng = np.random.default_rng(5)
    solvers = {
        b: make_solver(frozen_time_problem(SOUND.P, 2, DELTA, 1e-3), b)
        for b in ("clarabel", "fast", "cvxpy", "rebuild")
    }
    for _ in range(5):
        J, L2 = _state_data(rng.uniform([-1, -0.8], [1, 0.8]), rng.uniform([-1, 0.5], [1, 2]))
        H = J.T @ SOUND.P + SOUND.P @ J
        G = SOUND.P @ L2
        sols = {b: solvers[b].solve(H, G) for b in solvers}
        taus = [s.tau for s in sols.values()]
        assert max(taus) - min(taus) <= 1e-5 * max(1.0, abs(taus[0]))
        best = max(s.tau - 1e-3 * float(np.sum(s.delta_k**2)) for s in sols.values())
        for b, sol in sols.items():
            # independent of every solver: numpy's rate of the returned ΔK is (to tolerance) the claimed τ
            assert verified_rate(H, G, SOUND.P, sol.delta_k, DELTA) >= sol.tau - 1e-6, b
        # ground truth from outside the solvers: random ΔK in the box with their exact best τ
        dK0 = sols["clarabel"].delta_k
        for _ in range(200):
            dK = np.clip(dK0 + rng.normal(scale=rng.choice([1e-3, 1e-2, 0.3]), size=(2, 4)), -DELTA, DELTA)
            tau = min(verified_rate(H, G, SOUND.P, dK, DELTA), 1e3)
            assert tau - 1e-3 * float(np.sum(dK**2)) <= best + 1e-6


@pytest.mark.parametrize("g, rho", [(0.5, 1.0), (3.0, 0.5), (-4.0, 1.0)])
def test_backends_reach_the_closed_form_optimum_of_a_scalar_problem(g, rho):
    # N = m = 1, P = 1: h + 2gΔK + τ ≤ 0, |ΔK| ≤ δ ⇒ τ = −h − 2gΔK and the objective −h − 2gΔK − ρΔK² is
    # maximised at ΔK* = clip(−g/ρ, −δ, δ): interior for g = 0.5, on the box for the other two
    h, delta = 0.7, 2.0
    dk_star = float(np.clip(-g / rho, -delta, delta))
    tau_star = -h - 2.0 * g * dk_star
    for b in ("clarabel", "fast", "cvxpy", "rebuild"):
        sol = make_solver(frozen_time_problem(np.eye(1), 1, delta, rho), b).solve(np.array([[h]]), np.array([[g]]))
        assert sol.status == "solved", b
        assert sol.delta_k[0, 0] == pytest.approx(dk_star, abs=1e-5), b
        assert sol.tau == pytest.approx(tau_star, abs=1e-5), b


def test_backends_report_the_rate_of_h_when_the_input_cannot_act():
    # G = 0: ΔK does not enter the LMI, so τ* = −λ_max(P^-½ H P^-½) exactly and ΔK* = 0 (ρ > 0)
    J, _ = _state_data(np.array([0.2, 0.4]), np.array([0.6, 1.4]))
    H = J.T @ SOUND.P + SOUND.P @ J
    expected = certified_decay_rate(H, SOUND.P)
    for b in ("clarabel", "fast", "cvxpy", "rebuild"):
        sol = make_solver(frozen_time_problem(SOUND.P, 2, DELTA, 1.0), b).solve(H, np.zeros((4, 2)))
        assert sol.tau == pytest.approx(expected, rel=1e-6, abs=1e-7), b
        assert np.max(np.abs(sol.delta_k)) <= 1e-5, b


class _Scripted:
    """A stage-2 backend returning scripted answers, to exercise the policy's fallbacks."""

    def __init__(self, answers):
        self.answers = list(answers)

    def solve(self, H, G):
        return self.answers.pop(0)


def _raw(status, dk, tau=1.0):
    return RawStage2Solution(status=status, delta_k=dk, tau=tau, solve_time_s=1e-4, iterations=5)


def test_unverified_solution_falls_back_to_last_verified_then_zero():
    J, L2 = _state_data(np.array([0.3, 0.2]), np.array([0.4, 1.2]))
    H = J.T @ SOUND.P + SOUND.P @ J
    lying_check = verified_rate(
        H, SOUND.P @ L2, SOUND.P, -np.diag([1.9, 1.9]) @ np.hstack([np.eye(2), np.eye(2)]), DELTA
    )
    assert lying_check < 0
    good = POLICY.step(J, L2)
    assert good.verified and good.source == "solver"
    lying = -np.diag([1.9, 1.9]) @ np.hstack([np.eye(2), np.eye(2)])  # in the box, destabilising: τ claim is a lie
    pol = CompensationPolicy(
        _Scripted(
            [
                _raw("solved", good.delta_k),
                _raw("solved", lying, tau=5.0),
                _raw("numerical_error", np.zeros((2, 4)), math.nan),
                _raw("solved", np.full((2, 4), np.nan)),
            ]
        ),
        frozen_time_problem(SOUND.P, 2, DELTA, 0.0),
    )
    assert pol.step(J, L2).source == "solver"
    r = pol.step(J, L2)
    assert r.source == "last_verified" and r.verified
    np.testing.assert_allclose(r.delta_k, good.delta_k)
    pol.reset()
    r = pol.step(J, L2)
    assert r.source in ("zero", "zero_uncertified") and not np.any(r.delta_k)
    assert r.verified == (certified_decay_rate(J.T @ SOUND.P + SOUND.P @ J, SOUND.P) >= 1e-3)
    r = pol.step(J, L2)
    assert np.all(np.isfinite(r.delta_k))


def test_out_of_box_solution_is_rejected():
    J, L2 = _state_data(np.array([0.3, 0.2]), np.array([0.4, 1.2]))
    H, G = J.T @ SOUND.P + SOUND.P @ J, SOUND.P @ L2
    assert verified_rate(H, G, SOUND.P, np.full((2, 4), 2.5), DELTA) == float("-inf")


def test_non_finite_state_data_gives_typed_invalid_result():
    J, L2 = _state_data(np.array([0.3, 0.2]), np.array([0.4, 1.2]))
    J = J.copy()
    J[0, 0] = np.nan
    r = POLICY.step(J, L2)
    assert r.status == "invalid_input" and not r.verified and not np.any(r.delta_k)


def test_paper_evp2_lower_bound_and_unbounded_minimiser_are_reported():
    x, u = np.array([math.pi / 3, math.pi / 4]), np.array([math.pi / 3, 1.0])
    L1, L2 = closed_loop_blocks(PLANT.A(x, u), PLANT.B(x, u))
    K = np.hstack([1.0159 * np.eye(2), 2.0406 * np.eye(2)])
    res = paper_evp2(L1, L2, L1_0, L2_0, K, eps_p=1.0, eps_q=0.5)
    assert res.lam >= res.lower_bound - 1e-6
    assert res.lower_bound == -0.5
    assert res.argmin_unbounded
    assert any("unbounded" in n for n in res.notes)


def test_solver_exception_and_overrun_fall_back_and_are_counted():
    from fcbridge.control.stage2.faults import FaultInjectingSolver

    J, L2 = _state_data(np.array([0.3, 0.2]), np.array([0.4, 1.2]))
    inner = make_solver(frozen_time_problem(SOUND.P, 2, DELTA, 1e-3), "clarabel")
    rng = np.random.default_rng(0)
    for kind, counter in (("exception", "exceptions"), ("wrong", "rejected"), ("nan", "rejected")):
        pol = CompensationPolicy(
            FaultInjectingSolver(inner, 1.0, (kind,), rng, delta=DELTA), frozen_time_problem(SOUND.P, 2, DELTA, 0.0)
        )
        r = pol.step(J, L2)
        assert r.source != "solver" and np.all(np.isfinite(r.delta_k))
        assert getattr(pol, counter) == 1 and pol.fallbacks == 1
    pol = CompensationPolicy(
        FaultInjectingSolver(inner, 1.0, ("timeout",), rng, delta=DELTA, timeout_s=0.01),
        frozen_time_problem(SOUND.P, 2, DELTA, 0.0),
        budget_s=0.002,
    )
    r = pol.step(J, L2)
    assert pol.overruns == 1 and r.source != "solver"


def test_max_eigvalsh_is_numpys_eigvalsh_bit_for_bit():
    # the per-tick λ_max skips eigvalsh's wrapper: the same kernel, so the same bits, on any size
    rng = np.random.default_rng(7)
    for k in (1, 2, 4, 6):
        for _ in range(200):
            a = rng.normal(size=(k, k)) * 10.0 ** rng.integers(-6, 6)
            s = 0.5 * (a + a.T)
            got = max_eigvalsh(s)
            assert type(got) is float
            assert got == float(np.linalg.eigvalsh(s)[-1])


def test_max_eigvalsh_raises_like_eigvalsh_when_the_kernel_fails():
    with pytest.warns(RuntimeWarning), pytest.raises(np.linalg.LinAlgError):
        max_eigvalsh(np.full((4, 4), np.nan))
