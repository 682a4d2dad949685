"""The tracking objectives' per-input weights of the ΔK penalty (compensation.tracking_input_weights): the numpy and
compiled objectives are Σ_i w_i ‖ΔK_i‖² exactly, a heavy weight keeps that input's row of ΔK near zero, and the
config refuses weights that are not two finite numbers in range."""

import math

import numpy as np
import pytest

from fcbridge.config import ConfigError, load_config
from fcbridge.control.jacobian import closed_loop_blocks, closed_loop_jacobian
from fcbridge.control.stage2.backends.native_tracking import FastTrackingSolver
from fcbridge.control.stage2.problems.region import region_stage2_problem
from fcbridge.control.stage2.problems.tracking import (
    TrackingSettings,
    cost_to_go_objective,
    horizon_objective,
    horizon_sensitivities,
    tracking_problem,
)
from fcbridge.gains import lqr_design, plant_from_config, resolve_gains

CONFIG = load_config(None)
GAINS = resolve_gains(CONFIG)
PLANT = plant_from_config(CONFIG)
LQR = lqr_design(CONFIG, PLANT)
BASE = region_stage2_problem(GAINS.region, GAINS.K, CONFIG.compensation.delta, CONFIG.compensation.rho)
TAU_MIN = CONFIG.certificate.tau_min_fraction * GAINS.region.beta
NK, NV = BASE.n_inputs * BASE.n_state, BASE.n_vars


def _state(rng):
    x = np.array([0.0, rng.uniform(-0.6, 0.6)])
    u = np.array([rng.uniform(-0.9, 0.9), rng.uniform(0.4, 2.2)])
    L1, L2 = closed_loop_blocks(PLANT.A(x, u), PLANT.B(x, u))
    return closed_loop_jacobian(L1, L2, GAINS.K), L2, rng.normal(size=4) * rng.choice([0.05, 0.2, 0.5])


def _x(dk):
    return np.r_[np.ravel(dk), np.zeros(NV - NK)]


@pytest.mark.parametrize("weights", [(1.0, 1.0), (30.0, 1.0), (0.5, 7.0)])
def test_both_objectives_weigh_each_row_of_dk_by_its_input_weight(weights):
    rng = np.random.default_rng(31)
    s = TrackingSettings("horizon", horizon_s=1.5, horizon_steps=15, rho_error=0.3, input_weights=weights)
    c = TrackingSettings("cost_to_go", step_s=0.1, rho_error=0.3, input_weights=weights)
    for _ in range(5):
        J, L2, xi = _state(rng)
        dk = rng.uniform(-0.5, 0.5, size=(2, 4))
        penalty = (0.3 * xi @ xi + s.rho_floor) * sum(w * np.sum(row**2) for w, row in zip(weights, dk))
        Phi, Gam = horizon_sensitivities(J, L2, xi, 0.1, 15)
        pred = Phi + Gam @ dk.ravel()
        f = 0.1 * np.einsum("ka,ab,kb->", pred, LQR.Q, pred) + penalty
        assert horizon_objective(J, L2, xi, LQR.Q, s, NV).value(_x(dk)) == pytest.approx(f, rel=1e-10)
        nxt = xi + 0.1 * (J + L2 @ dk) @ xi
        g = nxt @ LQR.S @ nxt + penalty
        assert cost_to_go_objective(J, L2, xi, LQR.S, c, NV).value(_x(dk)) == pytest.approx(g, rel=1e-10)


def test_the_compiled_horizon_objective_carries_the_weights():
    rng = np.random.default_rng(32)
    pr = tracking_problem(
        BASE, TrackingSettings("horizon", rho_error=0.2, input_weights=(40.0, 2.0)), LQR.S, LQR.Q, TAU_MIN
    )
    fast = FastTrackingSolver(pr)
    for _ in range(8):
        J, L2, xi = _state(rng)
        a, b = pr.objective(J, L2, xi), fast.objective(J, L2, xi)
        assert np.allclose(b.Q, a.Q, rtol=1e-11, atol=1e-11 * np.abs(a.Q).max())
        assert np.allclose(b.q, a.q, rtol=1e-11, atol=1e-11 * np.abs(a.q).max())


def test_a_heavy_input_weight_keeps_that_row_of_dk_near_zero():
    rng = np.random.default_rng(33)
    plain = FastTrackingSolver(
        tracking_problem(BASE, TrackingSettings("horizon", rho_error=0.1), LQR.S, LQR.Q, TAU_MIN)
    )
    heavy_pr = tracking_problem(
        BASE, TrackingSettings("horizon", rho_error=0.1, input_weights=(1e4, 1.0)), LQR.S, LQR.Q, TAU_MIN
    )
    heavy = FastTrackingSolver(heavy_pr)
    compared = 0
    for _ in range(30):
        J, L2, xi = _state(rng)
        a = plain.solve_native(J, L2, plain.objective(J, L2, xi))
        b = heavy.solve_native(J, L2, heavy.objective(J, L2, xi))
        if a.status != "solved" or b.status != "solved" or np.abs(a.delta_k[0]).max() < 1e-3:
            continue
        compared += 1
        assert np.abs(b.delta_k[0]).max() < 0.05 * np.abs(a.delta_k[0]).max()
    assert compared >= 5


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("[1.0]", "two weights"),
        ("[1.0, 2.0, 3.0]", "two weights"),
        ("[0.0, 1.0]", "two weights"),
        ("[-1.0, 1.0]", "two weights"),
        ("[1.0, nan]", "finite"),
        ("[1.0, inf]", "finite"),
        ('["a", 1.0]', "must be a number"),
        ("[true, 1.0]", "must be a number"),
        ("2.0", "must be an array"),
    ],
)
def test_bad_input_weights_are_a_config_error_naming_the_key(text, fragment):
    with pytest.raises(ConfigError, match="tracking_input_weights") as err:
        load_config(None, [f"compensation.tracking_input_weights={text}"])
    assert fragment in str(err.value)


def test_input_weights_read_from_toml_as_a_tuple_of_floats():
    cfg = load_config(None, ["compensation.tracking_input_weights=[100, 1.5]"])
    assert cfg.compensation.tracking_input_weights == (100, 1.5)
    assert all(math.isfinite(w) for w in cfg.compensation.tracking_input_weights)
