"""Tests for the persistent Clarabel stage-2 solver (fcbridge.control.stage2.backends.clarabel_backend)."""

from __future__ import annotations

import math

import cvxpy as cp
import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov

from fcbridge.control.stage2.backends.clarabel_backend import ClarabelStage2Solver
from fcbridge.control.stage2.solution import RawStage2Solution

# Fixed-wing example of docs/design.md §1 with the sound stage-1 gains of §3 (k_max = 5).
_KG = 9.81 / 25.0
_K = np.array([[3.774, 0.0, 2.490, 0.0], [0.0, 3.774, 0.0, 2.490]])


def _l1_l2(gamma: float, phi: float, nz: float) -> tuple[np.ndarray, np.ndarray]:
    """L1 : (4, 4), L2 : (4, 2) of the velocity-form error system (Kd = 0)."""
    A = np.array([[0.0, 0.0], [0.0, _KG * math.sin(gamma)]])
    B = np.array([[_KG / math.cos(phi) ** 2, 0.0], [-_KG * nz * math.sin(phi), _KG * math.cos(phi)]])
    L1 = np.block([[A, np.zeros((2, 2))], [np.eye(2), np.zeros((2, 2))]])
    L2 = np.vstack([-B, np.zeros((2, 2))])
    return L1, L2


def _trim_lyapunov_p() -> np.ndarray:
    """P solving J0ᵀP + PJ0 = −I at trim (γ = 0, φ = 0, n_z = 1)."""
    L1, L2 = _l1_l2(0.0, 0.0, 1.0)
    J0 = L1 + L2 @ _K
    P = solve_continuous_lyapunov(J0.T, -np.eye(4))
    return 0.5 * (P + P.T)


P_TRIM = _trim_lyapunov_p()


def _flight_state_data(rng: np.random.Generator, P: np.ndarray = P_TRIM) -> tuple[np.ndarray, np.ndarray]:
    """H = JᵀP + PJ, G = P L2 at a random state (χ is irrelevant: A, B do not depend on it)."""
    gamma, phi = rng.uniform(-1.0, 1.0, size=2)
    nz = rng.uniform(0.3, 2.5)
    L1, L2 = _l1_l2(gamma, phi, nz)
    J = L1 + L2 @ _K
    return J.T @ P + P @ J, P @ L2


def _random_spd(rng: np.random.Generator, n: int) -> np.ndarray:
    M = rng.standard_normal((n, n))
    return M @ M.T + 0.5 * np.eye(n)


def _cvxpy_reference(
    H: np.ndarray, G: np.ndarray, P: np.ndarray, delta: float, rho: float, tau_max: float
) -> tuple[float, float]:
    """Independent from-scratch formulation; returns (τ*, optimal objective)."""
    N, m = G.shape
    dK = cp.Variable((m, N))
    tau = cp.Variable()
    S = H + G @ dK + dK.T @ G.T + tau * P
    prob = cp.Problem(
        cp.Maximize(tau - rho * cp.sum_squares(dK)),
        [0.5 * (S + S.T) << 0, cp.abs(dK) <= delta, tau <= tau_max],
    )
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL
    return float(tau.value), float(prob.value)


def _objective(sol: RawStage2Solution, rho: float) -> float:
    return sol.tau - rho * float(np.sum(sol.delta_k**2))


def _lmi_lambda_max(sol: RawStage2Solution, H: np.ndarray, G: np.ndarray, P: np.ndarray) -> tuple[float, float]:
    """(λ_max(H + GΔK + ΔKᵀGᵀ + τP), scale of the terms) by numpy."""
    GdK = G @ sol.delta_k
    M = H + GdK + GdK.T + sol.tau * P
    scale = max(1.0, np.linalg.norm(H, 2) + 2.0 * np.linalg.norm(GdK, 2) + abs(sol.tau) * np.linalg.norm(P, 2))
    return float(np.linalg.eigvalsh(M).max()), scale


@pytest.mark.parametrize(("delta", "rho"), [(2.0, 1e-3), (0.5, 0.1), (2.0, 0.0)])
def test_matches_cvxpy_on_random_flight_states(delta: float, rho: float) -> None:
    rng = np.random.default_rng(20240611)
    solver = ClarabelStage2Solver(P_TRIM, 2, delta, rho)
    for _ in range(20):
        H, G = _flight_state_data(rng)
        sol = solver.solve(H, G)
        assert sol.status == "solved"
        tau_ref, obj_ref = _cvxpy_reference(H, G, P_TRIM, delta, rho, 1e3)
        assert sol.tau == pytest.approx(tau_ref, rel=1e-5, abs=1e-5)
        assert _objective(sol, rho) == pytest.approx(obj_ref, rel=1e-5, abs=1e-5)


@pytest.mark.parametrize(("N", "m"), [(4, 2), (6, 3), (3, 1)])
def test_matches_cvxpy_on_random_spd_problems(N: int, m: int) -> None:
    rng = np.random.default_rng(1000 * N + m)
    P = _random_spd(rng, N)
    delta, rho = 1.0, 1e-2
    solver = ClarabelStage2Solver(P, m, delta, rho, tau_max=50.0)
    for _ in range(6):
        S = rng.standard_normal((N, N))
        H = S + S.T
        G = rng.standard_normal((N, m))
        sol = solver.solve(H, G)
        assert sol.status == "solved"
        assert sol.delta_k.shape == (m, N)
        tau_ref, obj_ref = _cvxpy_reference(H, G, P, delta, rho, 50.0)
        assert sol.tau == pytest.approx(tau_ref, rel=1e-5, abs=1e-5)
        assert _objective(sol, rho) == pytest.approx(obj_ref, rel=1e-5, abs=1e-5)


def test_solution_satisfies_box_and_lmi() -> None:
    rng = np.random.default_rng(7)
    delta = 0.8
    solver = ClarabelStage2Solver(P_TRIM, 2, delta, 1e-3)
    for _ in range(100):
        H, G = _flight_state_data(rng)
        sol = solver.solve(H, G)
        assert sol.status == "solved"
        assert np.all(np.abs(sol.delta_k) <= delta * (1.0 + 1e-7))
        lam, scale = _lmi_lambda_max(sol, H, G, P_TRIM)
        assert lam <= 1e-7 * scale
        assert sol.iterations > 0
        assert sol.solve_time_s > 0.0


def test_returned_gain_is_read_only() -> None:
    solver = ClarabelStage2Solver(P_TRIM, 2, 2.0, 1e-3)
    sol = solver.solve(*_flight_state_data(np.random.default_rng(3)))
    with pytest.raises(ValueError):
        sol.delta_k[0, 0] = 1.0


def _bad_inputs() -> list[tuple[str, object, object]]:
    H, G = _flight_state_data(np.random.default_rng(11))
    H_nan = H.copy()
    H_nan[1, 2] = H_nan[2, 1] = np.nan
    G_inf = G.copy()
    G_inf[0, 1] = np.inf
    H_asym = H.copy()
    H_asym[0, 3] += 1.0
    return [
        ("nan_in_H", H_nan, G),
        ("inf_in_G", H, G_inf),
        ("H_wrong_shape", H[:3, :3], G),
        ("G_transposed", H, G.T),
        ("G_flat", H, G.ravel()),
        ("H_not_symmetric", H_asym, G),
        ("H_not_numeric", [["a"] * 4] * 4, G),
        ("G_none", H, None),
    ]


@pytest.mark.parametrize(("name", "H", "G"), _bad_inputs(), ids=[c[0] for c in _bad_inputs()])
def test_bad_data_gives_invalid_input_not_exception(name: str, H: object, G: object) -> None:
    solver = ClarabelStage2Solver(P_TRIM, 2, 2.0, 1e-3)
    sol = solver.solve(H, G)  # type: ignore[arg-type]
    assert sol.status == "invalid_input"
    assert math.isnan(sol.tau)
    assert sol.delta_k.shape == (2, 4)
    assert np.all(sol.delta_k == 0.0)
    assert sol.iterations == 0
    # The solver stays usable after rejecting data.
    good = solver.solve(*_flight_state_data(np.random.default_rng(12)))
    assert good.status == "solved"


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"P": -np.eye(4)}, "positive definite"),
        ({"P": np.diag([1.0, 1.0, 1.0, 0.0])}, "positive definite"),
        ({"P": np.full((4, 4), np.nan)}, "finite"),
        ({"P": np.ones((4, 3))}, "square"),
        ({"P": np.triu(np.ones((4, 4))) + 3 * np.eye(4)}, "symmetric"),
        ({"delta": 0.0}, "delta"),
        ({"delta": -1.0}, "delta"),
        ({"delta": math.nan}, "delta"),
        ({"rho": -1e-3}, "rho"),
        ({"rho": math.inf}, "rho"),
        ({"n_inputs": 0}, "n_inputs"),
        ({"n_inputs": 2.0}, "n_inputs"),
        ({"tau_max": math.inf}, "tau_max"),
        ({"settings": {"presolve_enable": True}}, "presolve_enable"),
        ({"settings": {"chordal_decomposition_enable": True}}, "chordal"),
        ({"settings": {"no_such_setting": 1}}, "unknown"),
        ({"H_nominal": np.eye(4)}, "both"),
    ],
)
def test_constructor_rejects_bad_parameters(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {"P": P_TRIM, "n_inputs": 2, "delta": 2.0, "rho": 1e-3}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        ClarabelStage2Solver(**args)  # type: ignore[arg-type]


def test_resolve_after_updates_matches_freshly_built_solver() -> None:
    rng = np.random.default_rng(99)
    delta, rho = 2.0, 1e-3
    reused = ClarabelStage2Solver(P_TRIM, 2, delta, rho)
    states = [_flight_state_data(rng) for _ in range(25)]
    taus = []
    for H, G in states:
        sol = reused.solve(H, G)
        # Same build, one update: must be the same computation.
        fresh = ClarabelStage2Solver(P_TRIM, 2, delta, rho).solve(H, G)
        assert sol.status == fresh.status == "solved"
        np.testing.assert_allclose(sol.tau, fresh.tau, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(sol.delta_k, fresh.delta_k, rtol=1e-10, atol=1e-10)
        # Built directly on this data (its own equilibration, no stale values possible).
        direct = ClarabelStage2Solver(P_TRIM, 2, delta, rho, H_nominal=H, G_nominal=G).solve(H, G)
        assert direct.status == "solved"
        assert sol.tau == pytest.approx(direct.tau, rel=1e-6, abs=1e-6)
        assert _objective(sol, rho) == pytest.approx(_objective(direct, rho), rel=1e-6, abs=1e-6)
        taus.append(sol.tau)
    # The updates really changed the problem.
    assert np.ptp(taus) > 0.1
    # Going back to earlier data reproduces the earlier answer (no state carried over).
    again = reused.solve(*states[0])
    np.testing.assert_allclose(again.tau, taus[0], rtol=1e-12, atol=1e-12)


def test_tau_cap_binds_when_lmi_is_slack() -> None:
    # H = −1e4 P: without the cap τ would reach 1e4 with ΔK = 0.
    _, G = _flight_state_data(np.random.default_rng(5))
    solver = ClarabelStage2Solver(P_TRIM, 2, 2.0, 1e-3, tau_max=100.0)
    sol = solver.solve(-1e4 * P_TRIM, G)
    assert sol.status == "solved"
    assert sol.tau == pytest.approx(100.0, rel=1e-6)
    assert np.max(np.abs(sol.delta_k)) < 1e-5


def test_zero_input_matrix_with_no_regulariser_is_solved() -> None:
    # G = 0 and ρ = 0: ΔK has no effect and is not unique; τ* = −λ_max(P⁻¹H).
    rng = np.random.default_rng(8)
    H, _ = _flight_state_data(rng)
    solver = ClarabelStage2Solver(P_TRIM, 2, 2.0, 0.0)
    sol = solver.solve(H, np.zeros((4, 2)))
    assert sol.status in {"solved", "almost_solved"}
    Li = np.linalg.inv(np.linalg.cholesky(P_TRIM))
    expected = -np.linalg.eigvalsh(Li @ H @ Li.T).max()
    assert sol.tau == pytest.approx(expected, rel=1e-5, abs=1e-5)


_KNOWN_STATUSES = {
    "solved",
    "almost_solved",
    "infeasible",
    "almost_infeasible",
    "unbounded",
    "almost_unbounded",
    "max_iterations",
    "max_time",
    "numerical_error",
    "insufficient_progress",
    "solver_error",
}


@pytest.mark.parametrize(
    ("scale_H", "scale_G"),
    [(1e12, 1.0), (1e-12, 1e-12), (0.0, 0.0), (1.0, 1e9)],
)
def test_badly_scaled_data_gives_a_checked_answer_or_a_typed_failure(scale_H: float, scale_G: float) -> None:
    H, G = _flight_state_data(np.random.default_rng(13))
    H, G = scale_H * H, scale_G * G
    solver = ClarabelStage2Solver(P_TRIM, 2, 2.0, 1e-3)
    sol = solver.solve(H, G)
    assert sol.status in _KNOWN_STATUSES
    if sol.status in {"solved", "almost_solved"}:
        # an answer is an answer: inside the box, and the LMI holds at its τ to the solver's tolerance
        assert np.all(np.abs(sol.delta_k) <= 2.0 * (1 + 1e-7))
        lam, scale = _lmi_lambda_max(sol, H, G, P_TRIM)
        assert lam <= 1e-6 * scale
        if scale_G == 0.0:  # ΔK cannot act: τ* is the rate of H alone (0 here) or the cap
            Li = np.linalg.inv(np.linalg.cholesky(P_TRIM))
            assert sol.tau == pytest.approx(min(1e3, -np.linalg.eigvalsh(Li @ H @ Li.T).max()), abs=1e-6)
    else:
        assert math.isnan(sol.tau) and np.all(sol.delta_k == 0.0)
    # Still usable afterwards, and still right: the well-scaled problem matches the reference
    H1, G1 = _flight_state_data(np.random.default_rng(13))
    again = solver.solve(H1, G1)
    assert again.status == "solved"
    assert again.tau == pytest.approx(_cvxpy_reference(H1, G1, P_TRIM, 2.0, 1e-3, 1e3)[0], rel=1e-5, abs=1e-6)


def test_ill_conditioned_p_still_matches_the_reference_or_fails_typed() -> None:
    P = np.diag([1e-6, 1.0, 1.0, 1e4])
    H, G = _flight_state_data(np.random.default_rng(14), P)
    sol = ClarabelStage2Solver(P, 2, 2.0, 1e-3).solve(H, G)
    assert sol.status in _KNOWN_STATUSES
    if sol.status in {"solved", "almost_solved"}:
        lam, scale = _lmi_lambda_max(sol, H, G, P)
        assert lam <= 1e-6 * scale
        _, ref_obj = _cvxpy_reference(H, G, P, 2.0, 1e-3, 1e3)
        assert _objective(sol, 1e-3) == pytest.approx(ref_obj, rel=1e-4, abs=1e-4)
    else:
        assert math.isnan(sol.tau) and np.all(sol.delta_k == 0.0)


def test_iteration_limit_reported_without_solution() -> None:
    solver = ClarabelStage2Solver(P_TRIM, 2, 2.0, 1e-3, settings={"max_iter": 1})
    sol = solver.solve(*_flight_state_data(np.random.default_rng(15)))
    assert sol.status == "max_iterations"
    assert math.isnan(sol.tau)
    assert np.all(sol.delta_k == 0.0)
