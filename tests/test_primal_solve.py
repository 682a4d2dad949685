"""solve_primal against Problem.solve: the same primal bits and status, on a fresh solver and on an updated one."""

import cvxpy as cp
import numpy as np
import pytest

from fcbridge.control.primal_solve import solve_primal


def _lyapunov_problem():
    """min t s.t. AX + XAᵀ + βX ⪯ −I, I ⪯ X ⪯ t I: feasible for β below twice the decay rate of A."""
    A = cp.Parameter((3, 3))
    beta = cp.Parameter(nonneg=True)
    X = cp.Variable((3, 3), symmetric=True)
    t = cp.Variable()
    lyap = A @ X + X @ A.T + beta * X
    cons = [0.5 * (lyap + lyap.T) << -np.eye(3), X >> np.eye(3), X << t * np.eye(3)]
    return cp.Problem(cp.Minimize(t), cons), A, beta, X, t


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_primal_answer_has_the_bits_of_problem_solve_over_a_warm_started_sequence(seed):
    rng = np.random.default_rng(seed)
    A0 = -np.eye(3) + 0.3 * rng.standard_normal((3, 3))
    ours, reference = _lyapunov_problem(), _lyapunov_problem()
    decay = -float(np.max(np.linalg.eigvals(A0).real))
    seen = set()
    for i, b in enumerate([0.0, 0.5 * decay, 1.9 * decay, 3.0 * decay, 0.1 * decay]):
        for _, A, beta, _, _ in (ours, reference):
            A.value, beta.value = A0, b
        sol = solve_primal(ours[0], "CLARABEL", warm_start=i > 0)
        reference[0].solve(solver="CLARABEL", warm_start=i > 0)
        assert sol.status == reference[0].status
        seen.add(sol.status)
        if reference[0].status == "optimal":
            for ours_var, ref_var in zip(ours[3:], reference[3:]):
                assert np.array_equal(sol.value(ours_var), ref_var.value)
        else:
            assert sol.value(ours[3]) is None
    assert {"optimal", "infeasible"} <= seen


def test_the_problem_itself_is_left_unsolved():
    prob, A, beta, X, _ = _lyapunov_problem()
    A.value, beta.value = -np.eye(3), 0.5
    assert solve_primal(prob, "CLARABEL", warm_start=False).value(X) is not None
    assert X.value is None and prob.status is None
