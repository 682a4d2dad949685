"""Tests for fcbridge.control.stage1 (sound, paper): the paper EVPs' structural facts and the sound GEVP."""

import numpy as np
import pytest

from fcbridge.config import load_config
from fcbridge.control.certificate import lyapunov_residual_max_eig
from fcbridge.control.jacobian import closed_loop_blocks, closed_loop_jacobian
from fcbridge.control.stage1 import paper
from fcbridge.control.stage1 import sound as stage1
from fcbridge.gains import design_from_config
from fcbridge.plant import FixedWingKinematic


@pytest.fixture(scope="module")
def trim_blocks():
    p = FixedWingKinematic()
    x, u = p.trim()
    return closed_loop_blocks(p.A(x, u), p.B(x, u))


@pytest.fixture(scope="module")
def sound(trim_blocks):
    return stage1.design_sound(*trim_blocks, stage1.SoundDesignSettings(k_max=5.0))


def test_lower_right_block_is_zero_for_every_k(trim_blocks):
    L1, L2 = trim_blocks
    rng = np.random.default_rng(0)
    for _ in range(100):
        K = rng.normal(scale=5, size=(2, 4))
        LK = L1 + L1.T + L2 @ K + K.T @ L2.T
        np.testing.assert_array_equal(LK[2:, 2:], 0.0)
        assert np.linalg.eigvalsh(LK)[-1] >= -1e-12
    assert paper.zero_block_reason(L1, L2) is not None


def test_zero_block_reason_absent_when_structure_differs():
    rng = np.random.default_rng(1)
    assert paper.zero_block_reason(rng.normal(size=(4, 4)), rng.normal(size=(4, 2))) is None


def test_paper_evp1_gives_no_negative_lambda_and_ki_is_b_inverse(trim_blocks):
    res = paper.design_paper_evp1(*trim_blocks)
    assert res.lam >= -1e-6
    assert not res.certificate_ok
    assert any("identically zero" in n for n in res.notes)
    assert any("infeasible" in n for n in res.notes)  # λ ≤ −1e-6 added
    np.testing.assert_allclose(res.K[:, 2:], 25 / 9.81 * np.eye(2), rtol=1e-4, atol=1e-6)


def test_paper_evp1_hinf_is_reported_infeasible_or_violated(trim_blocks):
    res = paper.design_paper_evp1_hinf(*trim_blocks)
    assert not res.certificate_ok
    assert res.status.startswith("infeasible") or res.status.endswith("violated")


def test_sound_design_certifies_alpha_and_bounds(sound):
    assert sound.certificate_ok
    assert sound.alpha >= 0.7
    J = closed_loop_jacobian(*closed_loop_blocks(np.zeros((2, 2)), 9.81 / 25 * np.eye(2)), sound.K)
    assert lyapunov_residual_max_eig(J, sound.P, sound.alpha) <= 1e-6
    assert np.linalg.norm(sound.K, 2) <= 5.0 * (1 + 1e-6)
    # LMI is tight for one LTI matrix: α* equals minus the spectral abscissa
    assert -np.max(np.linalg.eigvals(J).real) == pytest.approx(sound.alpha, rel=2e-3)


def test_alpha_just_past_optimum_is_infeasible_and_just_below_is_feasible(trim_blocks, sound):
    s = stage1.SoundDesignSettings(k_max=5.0)
    assert not stage1.sound_feasible(*trim_blocks, sound.alpha * 1.01, s)
    assert stage1.sound_feasible(*trim_blocks, sound.alpha * 0.99, s)


@pytest.mark.parametrize("k_max", [2.0, 3.0, 10.0])
def test_larger_gain_bound_gives_faster_certified_decay(trim_blocks, sound, k_max):
    res = stage1.design_sound(*trim_blocks, stage1.SoundDesignSettings(k_max=k_max, bisection_steps=18))
    assert res.certificate_ok
    assert (res.alpha > sound.alpha) == (k_max > 5.0)


def test_hinf_variant_certifies_rate_and_bound(trim_blocks):
    res = stage1.design_sound_hinf(*trim_blocks, 0.5)
    assert res.certificate_ok
    assert res.hinf_bound is not None and 0 < res.hinf_bound < 10
    # the bound really upper-bounds the peak gain from d̃ to e: check on a frequency grid
    J = closed_loop_jacobian(*trim_blocks, res.K)
    Bw = np.vstack([np.eye(2), np.zeros((2, 2))])
    C = np.hstack([np.zeros((2, 2)), np.eye(2)])
    peak = max(np.linalg.norm(C @ np.linalg.solve(1j * w * np.eye(4) - J, Bw), 2) for w in np.logspace(-3, 2, 400))
    assert peak <= res.hinf_bound * (1 + 1e-6)


def test_infeasible_design_is_a_typed_failure():
    # an unstabilisable pair: B = 0
    L1, L2 = closed_loop_blocks(np.eye(2), np.zeros((2, 2)))
    res = stage1.design_sound(L1, L2, stage1.SoundDesignSettings(bisection_steps=3))
    assert res.K is None and not res.certificate_ok
    assert "infeasible" in res.status


def test_the_bisection_ends_only_on_gains_numpy_certifies():
    # a case from the evidence sweep: at this trim the solver's "optimal_inaccurate" answer near α* missed
    # the LMI by 1.3e-6, the bisection accepted it, and the design was refused as failing its own check
    config = load_config(
        None,
        ["scenario.airspeed_m_s=29.5219", "scenario.flight_path_ref_deg=5.1727", "scenario.course_ref_deg=29.8737"],
    )
    res = design_from_config(config)
    assert res.certificate_ok, res.notes
    assert res.certificate_max_eig <= 1e-6 and res.alpha > 0.5
