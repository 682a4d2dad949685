"""Tests for the compiled stage-2 solver and its Clarabel fallback (fcbridge.control.stage2.backends.native, native_frozen_time)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from fcbridge.config import config_from_dict
from fcbridge.control.jacobian import closed_loop_blocks, closed_loop_jacobian
from fcbridge.control.stage1 import sound as stage1
from fcbridge.control.stage2.backends import make_solver
from fcbridge.control.stage2.backends.clarabel_backend import ClarabelStage2Solver
from fcbridge.control.stage2.backends.native import (
    FROZEN_TIME_LIBRARY,
    FastSolverFallbackWarning,
    FastSolverUnavailable,
    load_native,
)
from fcbridge.control.stage2.backends.native_frozen_time import (
    MAX_N,
    FastSettings,
    FastStage2Solver,
    make_fast_stage2_solver,
)
from fcbridge.control.stage2.policy import CompensationPolicy
from fcbridge.control.stage2.problems.frozen_time import frozen_time_problem
from fcbridge.control.stage2.solution import RawStage2Solution
from fcbridge.control.stage2.verifier import verified_rate
from fcbridge.plant import FixedWingKinematic

PLANT = FixedWingKinematic()
L1_0, L2_0 = closed_loop_blocks(*(f(*PLANT.trim()) for f in (PLANT.A, PLANT.B)))
SOUND = stage1.design_sound(L1_0, L2_0)  # k_max = 5: the daemon's default K and P
DELTA, RHO, TAU_MIN = 2.0, 1e-4, 1e-3  # the config defaults of [compensation]


@pytest.fixture(scope="module")
def native():
    """The compiled library; its absence is a failure here (pip install -e . must build it)."""
    try:
        return load_native(FROZEN_TIME_LIBRARY)
    except FastSolverUnavailable as exc:
        pytest.fail(f"compiled stage-2 solver not built ({exc}); `pip install -e .` with gcc builds it")


def _flight_states(rng: np.random.Generator, count: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(J_K(x, u), L2(x, u)) at random states of the flight envelope (χ does not enter A, B)."""
    out = []
    for _ in range(count):
        x = np.array([rng.uniform(-3.0, 3.0), rng.uniform(-1.0, 1.0)])
        u = np.array([rng.uniform(-1.05, 1.05), rng.uniform(0.3, 2.5)])
        L1, L2 = closed_loop_blocks(PLANT.A(x, u), PLANT.B(x, u))
        out.append((closed_loop_jacobian(L1, L2, SOUND.K), L2))
    return out


def _data(J: np.ndarray, L2: np.ndarray, P: np.ndarray = SOUND.P) -> tuple[np.ndarray, np.ndarray]:
    H = J.T @ P + P @ J
    return 0.5 * (H + H.T), P @ L2


def _objective(sol: RawStage2Solution, rho: float) -> float:
    return sol.tau - rho * float(np.sum(sol.delta_k**2))


def _random_spd(rng: np.random.Generator, n: int) -> np.ndarray:
    M = rng.standard_normal((n, n))
    return M @ M.T + 0.5 * np.eye(n)


@pytest.mark.parametrize("rho", [RHO, 1e-3])
def test_agrees_with_clarabel_on_600_flight_states(native, rho: float) -> None:
    fast = FastStage2Solver(SOUND.P, 2, DELTA, rho, native=native)
    ref = ClarabelStage2Solver(SOUND.P, 2, DELTA, rho)
    worst_tau = worst_obj = 0.0
    almost = 0
    for J, L2 in _flight_states(np.random.default_rng(20240611), 600):
        H, G = _data(J, L2)
        a, b = fast.solve_native(H, G), ref.solve(H, G)
        # "almost_solved": rounding stopped it just above the 1e-9 gap tolerance
        assert a.status in {"solved", "almost_solved"} and b.status in {"solved", "almost_solved"}
        almost += a.status == "almost_solved"
        worst_tau = max(worst_tau, abs(a.tau - b.tau) / max(1.0, abs(b.tau)))
        worst_obj = max(worst_obj, abs(_objective(a, rho) - _objective(b, rho)))
    assert worst_tau <= 1e-5
    assert worst_obj <= 1e-6
    assert almost <= 6  # ≤ 1 %


def test_every_policy_answer_is_verified_from_the_solver(native) -> None:
    solver = make_fast_stage2_solver(SOUND.P, 2, DELTA, RHO, loader=lambda: native)
    assert isinstance(solver, FastStage2Solver)
    policy = CompensationPolicy(solver, frozen_time_problem(SOUND.P, 2, DELTA, 0.0), TAU_MIN)
    for J, L2 in _flight_states(np.random.default_rng(7), 500):
        res = policy.step(J, L2)
        H, G = _data(J, L2)
        assert res.verified and res.source == "solver"
        assert res.tau >= TAU_MIN
        assert res.tau == pytest.approx(verified_rate(H, G, SOUND.P, res.delta_k, DELTA), abs=1e-12)
        # strictly inside: the certified rate is at least the rate the solver claims
        assert res.tau >= res.tau_solver - 1e-9


def test_solution_is_strictly_inside_lmi_and_box(native) -> None:
    delta = 0.8
    solver = FastStage2Solver(SOUND.P, 2, delta, 1e-3, native=native)
    for J, L2 in _flight_states(np.random.default_rng(3), 200):
        H, G = _data(J, L2)
        sol = solver.solve_native(H, G)
        assert sol.status in {"solved", "almost_solved"}
        assert np.all(np.abs(sol.delta_k) < delta)
        GdK = G @ sol.delta_k
        assert np.linalg.eigvalsh(H + GdK + GdK.T + sol.tau * SOUND.P).max() < 0.0
        assert 0 < sol.iterations <= FastSettings().max_iter
        assert sol.solve_time_s > 0.0


@pytest.mark.parametrize(("N", "m"), [(4, 2), (6, 3), (3, 1), (5, 2)])
def test_general_sizes_match_clarabel(native, N: int, m: int) -> None:
    rng = np.random.default_rng(1000 * N + m)
    P = _random_spd(rng, N)
    fast = FastStage2Solver(P, m, 1.0, 1e-2, tau_max=50.0, native=native)
    ref = ClarabelStage2Solver(P, m, 1.0, 1e-2, tau_max=50.0)
    for _ in range(20):
        S = rng.standard_normal((N, N))
        H, G = S + S.T, rng.standard_normal((N, m))
        a, b = fast.solve_native(H, G), ref.solve(H, G)
        assert a.status in {"solved", "almost_solved"} and b.status == "solved"
        assert a.delta_k.shape == (m, N)
        assert _objective(a, 1e-2) == pytest.approx(_objective(b, 1e-2), rel=1e-6, abs=1e-6)


def test_tau_cap_binds_when_lmi_is_slack(native) -> None:
    _, G = _data(*_flight_states(np.random.default_rng(5), 1)[0])
    sol = FastStage2Solver(SOUND.P, 2, DELTA, 1e-3, tau_max=100.0, native=native).solve_native(-1e4 * SOUND.P, G)
    assert sol.status == "solved"
    assert sol.tau == pytest.approx(100.0, rel=1e-6)
    assert np.max(np.abs(sol.delta_k)) < 1e-5


def test_no_regulariser_and_no_input_effect_still_solved(native) -> None:
    # G = 0, ρ = 0: ΔK has no effect and is not unique; τ* = −λ_max(P^-½ H P^-½)
    H, _ = _data(*_flight_states(np.random.default_rng(8), 1)[0])
    sol = FastStage2Solver(SOUND.P, 2, DELTA, 0.0, native=native).solve(H, np.zeros((4, 2)))
    assert sol.status in {"solved", "almost_solved"}
    Li = np.linalg.inv(np.linalg.cholesky(SOUND.P))
    assert sol.tau == pytest.approx(-np.linalg.eigvalsh(Li @ H @ Li.T).max(), rel=1e-6, abs=1e-6)


def test_no_regulariser_with_active_box_agrees_with_clarabel(native) -> None:
    # ρ = 0 leaves the optimal face degenerate; the solver may end "almost_solved", never wrong
    fast = FastStage2Solver(SOUND.P, 2, DELTA, 0.0, native=native)
    ref = ClarabelStage2Solver(SOUND.P, 2, DELTA, 0.0)
    for J, L2 in _flight_states(np.random.default_rng(9), 100):
        H, G = _data(J, L2)
        a = fast.solve(H, G)
        assert a.status in {"solved", "almost_solved"}
        assert a.tau == pytest.approx(ref.solve(H, G).tau, rel=1e-5, abs=1e-5)
        assert verified_rate(H, G, SOUND.P, a.delta_k, DELTA) >= a.tau - 1e-9


@pytest.mark.parametrize(("scale_H", "scale_G"), [(1e12, 1.0), (1e-12, 1e-12), (0.0, 0.0), (1.0, 1e9)])
def test_badly_scaled_data_does_not_raise(native, scale_H: float, scale_G: float) -> None:
    H, G = _data(*_flight_states(np.random.default_rng(13), 1)[0])
    solver = FastStage2Solver(SOUND.P, 2, DELTA, 1e-3, native=native)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FastSolverFallbackWarning)  # extreme scales may need Clarabel
        sol = solver.solve(scale_H * H, scale_G * G)
    assert isinstance(sol.status, str) and sol.status != "invalid_input"
    if sol.status in {"solved", "almost_solved"}:
        assert math.isfinite(sol.tau) and np.all(np.isfinite(sol.delta_k))
    assert solver.solve_native(H, G).status == "solved"


def _bad_inputs() -> list[tuple[str, object, object]]:
    H, G = _data(*_flight_states(np.random.default_rng(11), 1)[0])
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
def test_bad_data_gives_invalid_input_not_exception(native, name: str, H: object, G: object) -> None:
    solver = FastStage2Solver(SOUND.P, 2, DELTA, 1e-3, native=native)
    sol = solver.solve(H, G)  # type: ignore[arg-type]
    assert sol.status == "invalid_input"
    assert math.isnan(sol.tau) and np.all(sol.delta_k == 0.0) and sol.delta_k.shape == (2, 4)
    assert solver.native_failures == 0  # bad data is not re-solved by Clarabel
    assert solver.solve(*_data(*_flight_states(np.random.default_rng(12), 1)[0])).status == "solved"


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"P": -np.eye(4)}, "positive definite"),
        ({"P": np.full((4, 4), np.nan)}, "finite"),
        ({"P": np.ones((4, 3))}, "square"),
        ({"delta": 0.0}, "delta"),
        ({"rho": -1e-3}, "rho"),
        ({"n_inputs": 0}, "n_inputs"),
        ({"tau_max": math.inf}, "tau_max"),
    ],
)
def test_constructor_rejects_bad_parameters(native, kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {"P": SOUND.P, "n_inputs": 2, "delta": DELTA, "rho": RHO}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        FastStage2Solver(**args, native=native)  # type: ignore[arg-type]


def test_native_failure_is_resolved_by_clarabel_and_counted(native) -> None:
    solver = FastStage2Solver(SOUND.P, 2, DELTA, RHO, settings=FastSettings(max_iter=1), native=native)
    H, G = _data(*_flight_states(np.random.default_rng(15), 1)[0])
    assert solver.solve_native(H, G).status == "max_iterations"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        first, second = solver.solve(H, G), solver.solve(H, G)
    assert first.status == second.status == "solved"
    assert first.tau == pytest.approx(ClarabelStage2Solver(SOUND.P, 2, DELTA, RHO).solve(H, G).tau)
    assert solver.native_failures == 2
    assert sum(issubclass(w.category, FastSolverFallbackWarning) for w in caught) == 1


def test_missing_library_falls_back_to_clarabel_and_says_so_once() -> None:
    reason = "test: no compiled solver on this machine (fallback-once check)"

    def missing():
        raise FastSolverUnavailable(reason)

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")  # the once-ness is the module's, not the filter's
        solvers = [make_fast_stage2_solver(SOUND.P, 2, DELTA, RHO, loader=missing) for _ in range(3)]
    assert all(isinstance(s, ClarabelStage2Solver) for s in solvers)
    said = [w for w in caught if issubclass(w.category, FastSolverFallbackWarning)]
    assert len(said) == 1 and reason in str(said[0].message)
    H, G = _data(*_flight_states(np.random.default_rng(16), 1)[0])
    assert solvers[0].solve(H, G).status == "solved"


def test_library_path_that_does_not_exist_is_unavailable(tmp_path) -> None:
    with pytest.raises(FastSolverUnavailable, match="not found"):
        load_native(FROZEN_TIME_LIBRARY, tmp_path / "nothing.so")
    with pytest.raises(FastSolverUnavailable, match="cannot load"):
        (tmp_path / "garbage.so").write_bytes(b"not a shared library")
        load_native(FROZEN_TIME_LIBRARY, tmp_path / "garbage.so")


def test_oversized_problem_is_refused_and_factory_uses_clarabel(native) -> None:
    N = MAX_N + 2
    with pytest.raises(FastSolverUnavailable, match="N ≤"):
        FastStage2Solver(np.eye(N), 1, 1.0, 0.0, native=native)
    with pytest.warns(FastSolverFallbackWarning, match="N ≤"):
        solver = make_fast_stage2_solver(np.eye(N), 1, 1.0, 0.0, loader=lambda: native)
    assert isinstance(solver, ClarabelStage2Solver)


def test_config_selects_fast_backend(native) -> None:
    cfg = config_from_dict({"compensation": {"backend": "fast"}})
    solver = make_solver(
        frozen_time_problem(SOUND.P, 2, cfg.compensation.delta, cfg.compensation.rho), cfg.compensation.backend
    )
    assert isinstance(solver, FastStage2Solver)
    assert solver.library_path == native.path
