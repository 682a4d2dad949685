"""Tests for the Clarabel-direct region stage-2 solver (fcbridge.control.stage2.backends.clarabel_region)."""

import math

import numpy as np
import pytest

from fcbridge.config import load_config
from fcbridge.control.jacobian import closed_loop_blocks, closed_loop_jacobian
from fcbridge.control.stage2.backends.clarabel_region import (
    ClarabelRegionStage2Solver,
    svec_maps,
)
from fcbridge.control.stage2.backends.cvxpy_backend import CvxpyRegionStage2Solver
from fcbridge.control.stage2.problems.region import region_stage2_problem
from fcbridge.control.stage2.verifier import check_region_gain
from fcbridge.gains import plant_from_config, resolve_gains
from support.regions import hand_region

CONFIG = load_config(None)
GAINS = resolve_gains(CONFIG)
PLANT = plant_from_config(CONFIG)
K = GAINS.K
DELTA, RHO = CONFIG.compensation.delta, CONFIG.compensation.rho


PROBLEM = region_stage2_problem(hand_region(CONFIG, GAINS), K, DELTA, RHO)


def _state(x, u):
    x, u = np.asarray(x, float), np.asarray(u, float)
    L1, L2 = closed_loop_blocks(PLANT.A(x, u), PLANT.B(x, u))
    return closed_loop_jacobian(L1, L2, K), L2


def _random_states(rng, count):
    for _ in range(count):
        yield _state([0.0, rng.uniform(-0.8, 0.8)], [rng.uniform(-1.05, 1.05), rng.uniform(0.2, 3.0)])


def test_svec_is_an_isometry_of_symmetric_matrices():
    rng = np.random.default_rng(0)
    r, c, s = svec_maps(5)
    for _ in range(5):
        A, B = rng.normal(size=(5, 5)), rng.normal(size=(5, 5))
        X, Y = A + A.T, B + B.T
        assert math.isclose(float((s * X[r, c]) @ (s * Y[r, c])), float(np.trace(X @ Y)), rel_tol=1e-12)


def test_matches_cvxpy_and_passes_the_verifier():
    rng = np.random.default_rng(8)
    direct, ref = ClarabelRegionStage2Solver(PROBLEM), CvxpyRegionStage2Solver(PROBLEM)
    for J, L2 in _random_states(rng, 40):
        a, b = direct.solve(J, L2), ref.solve(J, L2)
        assert a.status in ("solved", "almost_solved") and b.status == "solved"
        assert math.isclose(a.tau, b.tau, rel_tol=1e-6, abs_tol=1e-6)
        assert check_region_gain(PROBLEM, J, L2, a.delta_k).ok


def test_updates_in_place_match_a_freshly_built_solver():
    rng = np.random.default_rng(9)
    reused = ClarabelRegionStage2Solver(PROBLEM)
    for J, L2 in _random_states(rng, 8):
        a = reused.solve(J, L2)
        b = ClarabelRegionStage2Solver(PROBLEM).solve(J, L2)
        assert math.isclose(a.tau, b.tau, rel_tol=1e-7, abs_tol=1e-7)
        np.testing.assert_allclose(a.delta_k, b.delta_k, atol=1e-4)


@pytest.mark.parametrize("J_bad", ["nan", "shape"])
def test_bad_data_gives_invalid_input_and_the_next_call_still_solves(J_bad):
    solver = ClarabelRegionStage2Solver(PROBLEM)
    J, L2 = _state([0.0, 0.2], [0.3, 1.1])
    Jb = np.full_like(J, np.nan) if J_bad == "nan" else J[:3]
    sol = solver.solve(Jb, L2)
    assert sol.status == "invalid_input" and math.isnan(sol.tau) and not np.any(sol.delta_k)
    assert solver.solve(J, L2).status == "solved"


def test_forbidden_setting_is_refused():
    with pytest.raises(ValueError, match="in-place"):
        ClarabelRegionStage2Solver(PROBLEM, settings={"presolve_enable": True})
