"""Tests for fcbridge.control.stage2.problems.tracking, its backends and its policy: the objective math against
direct evaluation, finite differences and scipy.linalg.expm; Clarabel direct against the cvxpy reference; every
answer through the region verifier; the fallbacks under injected faults; the config and controller wiring; the
per-input weights of the ΔK penalty in the numpy and compiled objectives, and the config's checks of them."""

import math

import numpy as np
import pytest
import scipy.linalg

from fcbridge.config import ConfigError, load_config
from fcbridge.control.jacobian import closed_loop_blocks, closed_loop_jacobian
from fcbridge.control.stage2.backends.native_tracking import FastTrackingSolver
from fcbridge.control.stage2.backends.tracking_clarabel import ClarabelTrackingSolver
from fcbridge.control.stage2.backends.tracking_cvxpy import CvxpyTrackingSolver
from fcbridge.control.stage2.faults import FaultInjectingSolver
from fcbridge.control.stage2.problems.region import region_stage2_problem
from fcbridge.control.stage2.problems.tracking import (
    TrackingSettings,
    cost_to_go_objective,
    horizon_objective,
    horizon_sensitivities,
    tracking_problem,
)
from fcbridge.control.stage2.tracking_policy import TrackingCompensationPolicy
from fcbridge.control.stage2.verifier import RegionVerifier
from fcbridge.controller import build_controller
from fcbridge.gains import lqr_design, plant_from_config, resolve_gains

CONFIG = load_config(None)
GAINS = resolve_gains(CONFIG)
PLANT = plant_from_config(CONFIG)
LQR = lqr_design(CONFIG, PLANT)
BASE = region_stage2_problem(GAINS.region, GAINS.K, CONFIG.compensation.delta, CONFIG.compensation.rho)
TAU_MIN = CONFIG.certificate.tau_min_fraction * GAINS.region.beta
NK, NV = BASE.n_inputs * BASE.n_state, BASE.n_vars


def _problem(objective, **kw):
    return tracking_problem(BASE, TrackingSettings(objective, **kw), LQR.S, LQR.Q, TAU_MIN)


def _state(rng):
    """J, L2 at a random state of the envelope and a random certificate state ξ̂ of the size a run meets."""
    x = np.array([0.0, rng.uniform(-0.6, 0.6)])
    u = np.array([rng.uniform(-0.9, 0.9), rng.uniform(0.4, 2.2)])
    L1, L2 = closed_loop_blocks(PLANT.A(x, u), PLANT.B(x, u))
    return closed_loop_jacobian(L1, L2, GAINS.K), L2, rng.normal(size=4) * rng.choice([0.01, 0.1, 0.5])


def _x(dk):
    return np.r_[np.ravel(dk), np.zeros(NV - NK)]


def test_horizon_sensitivities_match_expm_and_its_finite_differences():
    rng = np.random.default_rng(3)
    J, L2 = rng.normal(size=(4, 4)), rng.normal(size=(4, 2))
    xi = rng.normal(size=4)
    Phi, Gam = horizon_sensitivities(J, L2, xi, 0.25, 4)  # ‖J‖ dt > 1/2: the step is cut
    eps = 1e-6
    for k, t in enumerate(0.25 * np.arange(1, 5)):
        assert np.allclose(Phi[k], scipy.linalg.expm(J * t) @ xi, rtol=1e-10, atol=1e-12)
        for a in range(8):
            d = np.zeros(8)
            d[a] = eps
            dK = d.reshape(2, 4)
            fd = (scipy.linalg.expm((J + L2 @ dK) * t) - scipy.linalg.expm((J - L2 @ dK) * t)) @ xi / (2 * eps)
            assert np.allclose(Gam[k][:, a], fd, rtol=1e-6, atol=1e-8)


def test_horizon_sensitivities_are_the_van_loan_block_of_the_full_exponential():
    rng = np.random.default_rng(4)
    J, L2, xi = rng.normal(size=(4, 4)), rng.normal(size=(4, 2)), rng.normal(size=4)
    N, nk = 4, 8
    M = np.zeros((N + nk * N, N + nk * N))
    M[:N, :N] = J
    for a in range(nk):
        i, j = divmod(a, N)
        M[N + a * N : N + (a + 1) * N, j] = L2[:, i]
        M[N + a * N : N + (a + 1) * N, N + a * N : N + (a + 1) * N] = J
    z = scipy.linalg.expm(0.3 * M) @ np.r_[xi, np.zeros(nk * N)]
    Phi, Gam = horizon_sensitivities(J, L2, xi, 0.1, 3)
    assert np.allclose(Phi[-1], z[:N], rtol=1e-10) and np.allclose(Gam[-1], z[N:].reshape(nk, N).T, rtol=1e-9)


def test_cost_to_go_data_reproduce_the_predicted_cost_at_any_gain():
    rng = np.random.default_rng(5)
    s = TrackingSettings("cost_to_go", step_s=0.1, rho_error=0.7, rho_floor=1e-3)
    for _ in range(20):
        J, L2, xi = _state(rng)
        obj = cost_to_go_objective(J, L2, xi, LQR.S, s, NV)
        dk = rng.uniform(-1, 1, size=(2, 4))
        e1 = xi + s.step_s * (J + L2 @ dk) @ xi
        f = e1 @ LQR.S @ e1 + (s.rho_error * xi @ xi + s.rho_floor) * np.sum(dk**2)
        assert obj.value(_x(dk)) == pytest.approx(f, rel=1e-10)
        assert obj.scaled_value(np.zeros(NV)) == pytest.approx(1.0)
        assert np.linalg.eigvalsh(obj.Q[:NK, :NK])[0] > 0 and not np.any(obj.Q[NK:]) and not np.any(obj.q[NK:])


def test_horizon_objective_is_the_weighted_sum_of_the_linearised_predictions():
    rng = np.random.default_rng(6)
    s = TrackingSettings("horizon", horizon_s=2.0, horizon_steps=20, rho_error=0.3)
    J, L2, xi = _state(rng)
    obj = horizon_objective(J, L2, xi, LQR.Q, s, NV)
    dk = rng.uniform(-0.5, 0.5, size=(2, 4))
    Phi, Gam = horizon_sensitivities(J, L2, xi, 0.1, 20)
    pred = Phi + Gam @ dk.ravel()
    f = 0.1 * np.einsum("ka,ab,kb->", pred, LQR.Q, pred) + (0.3 * xi @ xi + s.rho_floor) * np.sum(dk**2)
    assert obj.value(_x(dk)) == pytest.approx(f, rel=1e-10)
    # first order in ΔK: the linearised prediction's error against the true closed loop shrinks as ΔK²
    errs = []
    for scale in (1e-2, 1e-3):
        true = np.array([scipy.linalg.expm((J + L2 @ (scale * dk)) * t) @ xi for t in 0.1 * np.arange(1, 21)])
        errs.append(np.abs(true - (Phi + scale * Gam @ dk.ravel())).max())
    assert errs[1] < 0.02 * errs[0]


@pytest.mark.parametrize("objective", ["cost_to_go", "horizon"])
def test_clarabel_direct_matches_cvxpy_and_every_answer_passes_the_region_verifier(objective):
    pr = _problem(objective, trust_region=1.0 if objective == "horizon" else 0.0)
    ref, direct = CvxpyTrackingSolver(pr), ClarabelTrackingSolver(pr)
    verifier = RegionVerifier(BASE)
    rng = np.random.default_rng(7)
    solved = 0
    for _ in range(50):
        J, L2, xi = _state(rng)
        obj = pr.objective(J, L2, xi)
        a, b = ref.solve(J, L2, obj), direct.solve(J, L2, obj)
        assert (a.status == "solved") == (b.status == "solved"), (a.status, b.status)
        if b.status != "solved":
            continue
        solved += 1
        fa, fb = obj.value(_x(a.delta_k)), obj.value(_x(b.delta_k))
        assert abs(fa - fb) <= 1e-6 * max(abs(fa), 1e-12 / obj.scale)
        assert verifier.rate(J, L2, b.delta_k) >= TAU_MIN
        assert np.abs(b.delta_k).max() <= pr.box * (1 + 1e-9)
    assert solved >= 40


def test_a_tracking_answer_beats_the_gain_that_does_nothing_and_the_decay_answer():
    pr = _problem("cost_to_go")
    solver = ClarabelTrackingSolver(pr)
    rng = np.random.default_rng(8)
    for _ in range(10):
        J, L2, xi = _state(rng)
        obj = pr.objective(J, L2, xi)
        sol = solver.solve(J, L2, obj)
        if sol.status == "solved" and RegionVerifier(BASE).rate(J, L2, np.zeros((2, 4))) >= pr.tau_floor:
            assert obj.value(_x(sol.delta_k)) <= obj.value(np.zeros(NV)) * (1 + 1e-7)


@pytest.mark.parametrize("kind, counter", [("exception", "exceptions"), ("wrong", "rejected"), ("nan", "rejected")])
def test_injected_faults_fall_back_to_a_verified_gain_with_the_tracking_policy(kind, counter):
    pr = _problem("horizon")
    rng = np.random.default_rng(9)
    J, L2, xi = _state(rng)
    pol = TrackingCompensationPolicy(
        FaultInjectingSolver(ClarabelTrackingSolver(pr), 1.0, (kind,), np.random.default_rng(0), delta=BASE.delta),
        pr,
        TAU_MIN,
    )
    r = pol.step(J, L2, xi)
    assert r.source != "solver" and getattr(pol, counter) == 1 and pol.fallbacks == 1
    assert not r.verified or RegionVerifier(BASE).rate(J, L2, r.delta_k) >= TAU_MIN


def test_tracking_policy_refuses_invalid_input_and_flies_nothing_unverified():
    pr = _problem("cost_to_go")
    pol = TrackingCompensationPolicy(ClarabelTrackingSolver(pr), pr, TAU_MIN)
    J, L2, xi = _state(np.random.default_rng(10))
    for bad in (None, np.full(4, np.nan), np.zeros(3)):
        r = pol.step(J, L2, bad)
        assert r.status == "invalid_input" and not r.verified and not np.any(r.delta_k)
    r = pol.step(J, L2, xi)
    assert r.source == "solver" and r.verified and r.tau >= TAU_MIN
    with pytest.raises(ValueError):
        TrackingCompensationPolicy(ClarabelTrackingSolver(pr), pr, 2 * pr.tau_floor)


def test_unknown_objective_is_a_config_error_naming_the_choices():
    with pytest.raises(ConfigError, match="decay, cost_to_go, horizon"):
        load_config(None, ["compensation.objective=fastest"])
    with pytest.raises(ConfigError, match="tracking_horizon_steps"):
        load_config(None, ["compensation.tracking_horizon_steps=0"])
    assert load_config(None).compensation.objective == "horizon"


def test_a_tracking_objective_without_a_region_flies_the_frozen_time_decay_problem():
    import dataclasses

    from fcbridge.control.stage2.policy import CompensationPolicy

    cfg = load_config(None, ["compensation.objective=horizon"])
    ctl = build_controller(cfg, dataclasses.replace(GAINS, region=None, region_vertices=None), PLANT)
    assert type(ctl.policy) is CompensationPolicy


def test_the_controller_hands_the_certificate_state_to_the_tracking_policy():
    cfg = load_config(None, ["compensation.objective=cost_to_go"])
    ctl = build_controller(cfg, GAINS, PLANT)
    assert isinstance(ctl.policy, TrackingCompensationPolicy)
    x, x_dot = np.array([0.3, 0.1]), np.array([0.05, -0.02])
    tick = ctl.tick(x, x_dot, 0.01)
    obj = ctl.policy.last_objective
    assert tick.ok and obj is not None and math.isfinite(obj.value(np.zeros(NV)))
    assert tick.source in ("solver", "last_verified", "zero", "zero_uncertified")


@pytest.mark.loopback
@pytest.mark.parametrize("objective, fault_rate", [("cost_to_go", 0.0), ("horizon", 0.0), ("horizon", 0.3)])
def test_every_certified_tick_of_a_tracking_run_rechecks_independently(objective, fault_rate):
    from sim.closed_loop import run_closed_loop
    from test_closed_loop import _recheck_certified

    cfg = load_config(
        None,
        [f"compensation.objective={objective}", f"compensation.fault_rate={fault_rate}", "scenario.duration_s=10"],
    )
    ctl = build_controller(cfg, GAINS, PLANT)
    rec = run_closed_loop(cfg, ctl)
    n = _recheck_certified(
        rec,
        GAINS.K,
        GAINS.region,
        cfg.scenario.airspeed_m_s,
        math.radians(cfg.scenario.flight_path_ref_deg),
        ctl.certificate_tau_min,
    )
    assert n > 200 and rec.hold_ticks == 0
    pol = ctl.policy
    if fault_rate:
        assert pol.fallbacks > 0 and (pol.exceptions > 0 or pol.rejected > 0)
    else:
        assert pol.exceptions == 0


def test_the_study_flies_the_tracking_variant_with_its_objective_and_holds_its_own_mean_fixed(tmp_path):
    from pathlib import Path

    from sim import sweep
    from sim.sweep.calibrate import plan_calibration

    base = (Path(__file__).resolve().parents[1] / "config" / "paper.toml").as_posix()
    text = f"""
[sweep]
base = "{base}"
seed = 7
samples = 2
variants = ["sound_K", "sound_K+tracking_dK", "sound_K+mean_tracking_dK"]

[calibration]
seed = 11
samples = 2

[set.scenario]
duration_s = 2.0
"""
    path = tmp_path / "tracking.toml"
    path.write_text(text, encoding="utf-8")
    spec = sweep.load_sweep(path)
    cal = plan_calibration(spec)
    assert len(cal) == 2 and all(c.run.variant.name == "sound_K+tracking_dK" for c in cal)
    assert all("compensation.objective=horizon" in c.run.overrides for c in cal)
    runs = sweep.plan_runs(spec, {(p.name, "sound_K+mean_tracking_dK"): ("x=1",) for p in spec.parts})
    by = {r.variant.name: r for r in runs}
    assert "compensation.objective=horizon" in by["sound_K+tracking_dK"].overrides
    assert "compensation.objective=horizon" not in by["sound_K"].overrides
    assert by["sound_K+mean_tracking_dK"].overrides[-1] == "x=1"


def test_the_config_defaults_are_the_calibrated_settings_file():
    import tomllib
    from pathlib import Path

    from fcbridge.config.control import CompensationConfig

    path = Path(__file__).resolve().parents[1] / "config" / "tracking.toml"
    chosen = tomllib.loads(path.read_text(encoding="utf-8"))["compensation"]
    defaults = CompensationConfig()
    assert chosen.pop("objective") == defaults.objective == "horizon"
    as_config = {k: tuple(v) if isinstance(v, list) else v for k, v in chosen.items()}
    assert as_config and all(getattr(defaults, k) == v for k, v in as_config.items()), as_config


# ---- the per-input weights of the ΔK penalty (compensation.tracking_input_weights)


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
