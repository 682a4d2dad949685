"""Tests for sim.closed_loop on the paper scenario: response, the strict certificate flags, V along the loop."""

import json
import math

import numpy as np
import pytest

from fcbridge.config import load_config
from fcbridge.controller import build_controller
from fcbridge.gains import plant_from_config, resolve_gains
from fcbridge.run_folder import FlownDesign, write_design_files
from sim.closed_loop import Variant, fly, response_metrics, run_closed_loop

# Sound K on the paper scenario (docs/design.md §4): ITAE χ 6.93, γ 3.08; the paper's K 14.07 / 14.47 and the paper's
# fixed ΔK 30.31 / 20.96 are what the README calls failures: the thresholds sit between.
ITAE_OK = {"e_chi": 8.0, "e_gamma": 4.0}

# one xdist worker for the module: the paper_off flight and the designs it remembers are then made once
pytestmark = pytest.mark.xdist_group("test_closed_loop")


def _run(overrides=(), comp=None, gains="design"):
    cfg = load_config(None, list(overrides))
    flown = fly(cfg, Variant("test", gains, comp or cfg.controller.compensation))
    return flown.record, flown.gains


def _meets_itae(rec) -> bool:
    m = response_metrics(rec)
    return all(m[ch]["itae"] < lim for ch, lim in ITAE_OK.items())


@pytest.fixture(scope="module")
def paper_off():
    return _run(comp="off")


@pytest.mark.loopback
def test_the_sound_gain_meets_the_response_threshold_the_papers_gains_miss(paper_off):
    rec, _ = paper_off
    assert rec.hold_ticks == 0 and _meets_itae(rec)
    assert not _meets_itae(_run(comp="off", gains="paper")[0])
    assert not _meets_itae(_run(comp="paper_fixed", gains="paper")[0])


def test_every_certified_tick_has_xi_in_e_and_the_sector_lmi_with_the_applied_gain(paper_off):
    rec, g = paper_off
    reg = g.region
    plant = plant_from_config(load_config(None))
    # certified_nominal (d = 0): the start lies outside E: an honest share, not 100 %; certified (with the
    # disturbance bound): never at L = 0.5, whose two-channel ISS level exceeds c
    assert 0.5 < rec.certified_nominal.mean() < 1.0 and not rec.certified.any() and not reg.iss_split_inside
    for k in np.flatnonzero(rec.certified_nominal)[::7]:
        xi = rec.xi[k]
        assert xi @ reg.P @ xi <= reg.level
        x, u = rec.x[k], rec.u[k]
        Ka = g.K + rec.delta_k[k]
        A, B = plant.A(x, u), plant.B(x, u)
        L2 = np.vstack([-B, np.zeros((2, 2))])
        J = np.block([[A - B @ Ka[:, :2], -B @ Ka[:, 2:]], [np.eye(2), np.zeros((2, 2))]])
        C = -reg.P @ L2 + reg.G.T @ np.diag(reg.T)
        S = np.block([[J.T @ reg.P + reg.P @ J + 0.5 * reg.beta * reg.P, C], [C.T, -2 * np.diag(reg.T)]])
        # at the true state: the EKF estimate is close enough here that the verdict carries over
        assert np.linalg.eigvalsh(0.5 * (S + S.T))[-1] <= 1e-9


@pytest.mark.loopback
def test_v_never_rises_on_certified_ticks_without_disturbance():
    rec, _ = _run(["scenario.disturbance_level=0"], comp="off")
    both = rec.certified_nominal[:-1] & rec.certified_nominal[1:]
    assert both.sum() > 1000
    V = rec.v_lyap
    assert np.all(V[1:][both] <= V[:-1][both])


@pytest.mark.loopback
def test_v_rises_on_certified_ticks_only_below_the_iss_level():
    # a disturbance small enough that the design reports μ‖d̄‖² ≤ c (paper L = 0.5 is far beyond it)
    rec, g = _run(["scenario.disturbance_level=0.002"], comp="off")
    assert g.region.iss_inside
    both = rec.certified_nominal[:-1] & rec.certified_nominal[1:]
    V = rec.v_lyap
    rises = both & (V[1:] > V[:-1])
    assert rises.any()  # the disturbance does push V up; the certificate only bounds where
    assert np.all(V[:-1][rises] <= g.region.iss_level)


@pytest.mark.loopback
def test_inside_the_iss_envelope_a_run_once_certified_stays_certified_over_ten_seeds():
    # |d| ≤ 0.0005 rad/s per channel with the certificate's d̄ = 0.0009 (the largest with 2μ_s‖d̄‖² ≤ c is
    # ≈ 0.00097): `certified` (with the disturbance bound) can hold, and the estimate's d̂ stays within d̄.
    # The seed only redraws the disturbance; 10 s leave > 4 s of tail after the entry (≈ 5.8 s).
    cfg = load_config(
        None,
        ["scenario.disturbance_level=0.001", "certificate.d_bar_rad_s=[0.0009, 0.0009]", "scenario.duration_s=10"],
    )
    g = resolve_gains(cfg)
    reg = g.region
    assert reg.iss_split_inside and reg.iss_split_level < reg.level
    plant = plant_from_config(cfg)
    tau_min, dt = 0.5 * reg.beta, cfg.scenario.dt_s
    for seed in range(10):
        c = cfg.replace(
            scenario=type(cfg.scenario)(
                **{**{f: getattr(cfg.scenario, f) for f in cfg.scenario.__slots__}, "seed": seed}
            )
        )
        rec = run_closed_loop(c, build_controller(c, g, plant, "off"))
        k0 = int(np.argmax(rec.certified))
        # one interval from the first entry to the end
        assert rec.certified[k0] and rec.certified[k0:].all(), seed
        assert k0 < rec.certified.size - 300, seed
        V = rec.v_lyap[k0:]
        assert np.all(V <= reg.level), seed
        # the ISS bound with its rate β': V(t + s) ≤ e^{−β's} V(t) + 2μ_s‖d̄‖², every 100 ticks
        j = 100
        assert np.all(V[j:] <= np.exp(-reg.iss_beta * j * dt) * V[:-j] + reg.iss_split_level), seed
        # and while V is well above where the run ends (the worst-case level above is close to c; white noise is
        # far from worst case) it decays at ≥ τ_min over each 100-tick window
        far = V[:-j] > 10 * V[-1]
        assert far.sum() > 50, seed
        assert np.all(np.log(V[:-j][far] / V[j:][far]) / (j * dt) >= tau_min), seed


@pytest.mark.loopback
def test_online_compensation_lowers_gamma_overshoot_against_the_same_k(paper_off):
    off, _ = paper_off
    online, _ = _run(["compensation.objective=decay"], comp="online")
    m_off, m_on = response_metrics(off), response_metrics(online)
    # measured (seed 12345): γ overshoot 7.3 % → 2.8 %; the decay objective's region-constrained ΔK maximises the decay of
    # V = ξᵀPξ, not ITAE, and pays for the overshoot with ≈ 6 % more γ ITAE; χ is untouched
    assert m_on["e_gamma"]["overshoot_pct"] < 0.6 * m_off["e_gamma"]["overshoot_pct"]
    assert m_on["e_chi"]["itae"] <= 1.01 * m_off["e_chi"]["itae"]
    assert m_on["e_gamma"]["itae"] <= 1.10 * m_off["e_gamma"]["itae"]
    # and every tick's applied gain passes the sector LMI where the fixed K does
    assert online.lmi_ok.mean() >= off.lmi_ok.mean()


@pytest.mark.loopback
def test_the_default_horizon_objective_lowers_the_itaes_against_the_same_k(paper_off):
    off, _ = paper_off
    online, _ = _run(comp="online")  # the default objective, "horizon"
    assert load_config(None).compensation.objective == "horizon"
    m_off, m_on = response_metrics(off), response_metrics(online)
    # it minimises the predicted errors over a 2 s horizon, so it pays in ITAE, not only in overshoot: γ's, and the
    # sum; the roll row is held near K (its weight ≫ 1), so χ's ITAE stays within half a percent of K's
    assert m_on["e_gamma"]["itae"] < m_off["e_gamma"]["itae"]
    assert m_on["e_chi"]["itae"] + m_on["e_gamma"]["itae"] < m_off["e_chi"]["itae"] + m_off["e_gamma"]["itae"]
    assert m_on["e_chi"]["itae"] < 1.005 * m_off["e_chi"]["itae"]
    # inside the same certificate: the certified_nominal share is not lower than the fixed K's
    assert online.certified_nominal.mean() >= off.certified_nominal.mean()


@pytest.mark.loopback
def test_same_seed_is_bit_reproducible_and_other_seed_differs(paper_off):
    # the disturbance is drawn tick by tick, so a 5 s flight of the same seed is the first 5 s of the 20 s one
    a, _ = paper_off
    b, _ = _run(["scenario.duration_s=5"], comp="off")
    n = b.x.shape[0]
    assert 400 < n < a.x.shape[0]
    np.testing.assert_array_equal(a.x[:n], b.x)
    np.testing.assert_array_equal(a.u[:n], b.u)
    np.testing.assert_array_equal(a.certified_nominal[: n - 1], b.certified_nominal)
    c, _ = _run(["scenario.seed=99", "scenario.duration_s=5"], comp="off")
    assert not np.array_equal(a.x[:n], c.x)


@pytest.mark.parametrize(
    "overrides, region_exists",
    [
        (["scenario.course0_deg=-120", "scenario.flight_path0_deg=-20", "scenario.roll0_deg=-30"], True),
        # d̄ = L/2 = 0.5 rad/s: Kp d̄ alone exceeds the rate limits, so no sector region exists (and none is claimed)
        (["scenario.airspeed_m_s=18", "scenario.disturbance_level=1.0"], False),
        (["scenario.course_ref_deg=170", "scenario.course0_deg=-170", "scenario.flight_path_ref_deg=5"], True),
    ],
)
@pytest.mark.loopback
def test_other_scenarios_settle_and_are_certified_exactly_where_a_region_exists(overrides, region_exists):
    # measured at 30 s: every |e| is under 0.05 from 7.7 s on and certified from tick 700, so 15 s leaves a
    # settled tail longer than the 500 ticks checked below
    cfg = load_config(None, overrides + ["scenario.duration_s=15"])
    flown = fly(cfg, Variant("fixed_K", cfg.controller.gains, "off"))
    rec, g, m = flown.record, flown.gains, flown.metrics
    assert m["e_chi"]["final_abs"] < 0.05 and m["e_gamma"]["final_abs"] < 0.05
    assert np.all(np.isfinite(rec.u))
    assert (g.region is not None) == region_exists
    if region_exists:
        assert rec.certified_nominal[-500:].all()
        assert math.isfinite(rec.v_lyap[-1]) and rec.v_lyap[-1] <= g.region.level
    else:
        assert not rec.certified.any() and not rec.lmi_ok.any()


@pytest.mark.loopback
def test_a_start_that_loops_is_recorded_as_flown_and_settles():
    # n_z = 3 from a 70° climb at 14 m/s takes the aircraft over the top: the record holds the state as flown
    # (|γ| ≤ π/2, inverted while over the top), so the errors and their ITAE are those of the flight, not of a 2π
    cfg = load_config(
        None,
        [
            "scenario.flight_path0_deg=70",
            "scenario.load_factor0=3",
            "scenario.airspeed_m_s=14",
            "scenario.roll0_deg=0",
            "scenario.disturbance_level=0",
            "scenario.duration_s=15",
        ],
    )
    flown = fly(cfg, Variant("fixed_K", cfg.controller.gains, "off"))
    rec, m = flown.record, flown.metrics
    assert np.any(np.abs(rec.u[:, 0]) > math.pi / 2)  # the loop was flown
    assert np.all(np.abs(rec.x[:, 1]) <= math.pi / 2) and np.all(np.abs(rec.e[:, 1]) < math.pi)
    assert m["e_chi"]["final_abs"] < 0.01 and m["e_gamma"]["final_abs"] < 0.01
    assert m["e_gamma"]["itae"] < 3 * ITAE_OK["e_gamma"]


def test_the_estimate_error_the_certificate_ignores_is_small_against_the_region_on_the_paper_run(paper_off):
    # The flags are computed at ξ̂ (the EKF's estimate) and take it as exact. In this simulator (noise-free
    # velocity measurements, disturbance L = 0.5) that assumption costs < 2 % of c and flips no verdict.
    rec, g = paper_off
    n = rec.tau.size
    xi_true = np.concatenate([rec.e_dot[:n], rec.e[:n]], axis=1)
    v_true = np.einsum("ij,jk,ik->i", xi_true, g.region.P, xi_true)
    assert np.max(np.abs(rec.v_lyap - v_true)) <= 0.02 * g.region.level
    assert np.array_equal(v_true <= g.region.level, rec.in_region)


def _recheck_certified(rec, K, region, airspeed, gamma_ref, tau_min):
    """Every certified tick re-checked from ξ̂ and ΔK alone: V ≤ c, the sector LMI, the rows, ‖K + ΔK‖₂.

    All ticks at once (stacked (n, ·, ·) arrays, numpy's batched eigvalsh and norms), each tick's check its own.
    """
    k = 9.81 / airspeed
    P, T, G = region.P, region.T, region.G
    Pinv = np.linalg.inv(P)
    idx = np.flatnonzero(rec.certified_nominal)
    n = idx.size
    xi = rec.xi[idx]  # (n, 4)
    assert np.all(np.einsum("ni,ij,nj->n", xi, P, xi) <= region.level)
    Ka = K + rec.delta_k[idx]  # (n, 2, 4)
    phi = np.arctan(-xi[:, 0] / k)
    gamma = gamma_ref - xi[:, 3]
    nz = (np.cos(gamma) - xi[:, 1] / k) / np.cos(phi)
    A = np.zeros((n, 2, 2))
    A[:, 1, 1] = k * np.sin(gamma)
    B = np.zeros((n, 2, 2))
    B[:, 0, 0] = k / np.cos(phi) ** 2
    B[:, 1, 0] = -k * nz * np.sin(phi)
    B[:, 1, 1] = k * np.cos(phi)
    J = np.zeros((n, 4, 4))
    J[:, :2, :2] = A - B @ Ka[:, :, :2]
    J[:, :2, 2:] = -B @ Ka[:, :, 2:]
    J[:, 2:, :2] = np.eye(2)
    L2 = np.zeros((n, 4, 2))
    L2[:, :2, :] = -B
    C = -P @ L2 + G.T * T  # (n, 4, 2)
    S = np.zeros((n, 6, 6))
    S[:, :4, :4] = np.swapaxes(J, 1, 2) @ P + P @ J + tau_min * P
    S[:, :4, 4:] = C
    S[:, 4:, :4] = np.swapaxes(C, 1, 2)
    S[:, 4:, 4:] = -2 * np.diag(T)
    assert np.all(np.linalg.eigvalsh(0.5 * (S + np.swapaxes(S, 1, 2)))[:, -1] <= 1e-9)
    rw = Ka - G  # (n, 2, 4)
    rows = np.sqrt(region.level * np.einsum("nji,ik,njk->nj", rw, Pinv, rw)) + np.abs(rw[:, :, :2]) @ region.d_bar
    assert np.all(rows <= region.rate_limits)
    assert np.all(np.linalg.norm(Ka, 2, axis=(1, 2)) <= region.k_max * (1 + 1e-9))
    return n


@pytest.mark.loopback
def test_on_the_default_sweep_every_certified_tick_rechecks_independently():
    from pathlib import Path

    from fcbridge.config import apply_overrides, config_from_dict
    from sim.sweep.plan import plan_runs
    from sim.sweep.spec import load_sweep

    spec = load_sweep(Path(__file__).resolve().parents[1] / "config" / "sweep.toml")
    runs = [r for r in plan_runs(spec) if r.variant.name in ("sound_K", "sound_K+online_dK")]
    # both sound variants on the first three cases at L = 0.5 and the first at L = 1.0 (measured: no case at
    # L = 1.0 has a region, the second and third only repeated "none certified"), flown 10 s: the first
    # certified tick comes at ≈ 5 s, so each run still rechecks ≈ 500 certified ticks, the entry included
    picked = [r for r in runs if r.case_index % spec.samples < (3 if r.case_index < spec.samples else 1)]
    assert len(picked) == 8
    certified_runs = 0
    for run in picked:
        cfg = config_from_dict(apply_overrides(run.base_data, [*run.overrides, "scenario.duration_s=10"]))
        plant = plant_from_config(cfg)
        g = resolve_gains(cfg, run.variant.gains)
        ctl = build_controller(cfg, g, plant, run.variant.compensation)
        rec = run_closed_loop(cfg, ctl)
        if g.region is None:
            assert not rec.certified.any()
            continue
        n = _recheck_certified(
            rec,
            g.K,
            g.region,
            cfg.scenario.airspeed_m_s,
            math.radians(cfg.scenario.flight_path_ref_deg),
            ctl.certificate_tau_min,
        )
        certified_runs += n > 0
    assert certified_runs >= 3


def test_inside_the_iss_envelope_v_decays_at_tau_min_on_certified_ticks_where_the_rate_limit_acts_inside_e(tmp_path):
    # a roll-rate limit of 5°/s (not the default 60°/s) and a start 3° off course, level: the region then reaches
    # beyond the rate limit (max over E of |K_φ ξ| > φ̇_max), and the loop starts inside it; |d| ≤ 0.0005 rad/s
    # against d̄ = 0.0006 puts the two-channel ISS level below c. 500 ticks: in process.
    cfg = load_config(
        None,
        [
            "limits.roll_rate_max_deg_s=5",
            "scenario.disturbance_level=0.001",
            "certificate.d_bar_rad_s=[0.0006, 0.0006]",
            "scenario.course0_deg=3",
            "scenario.flight_path0_deg=0",
            "scenario.roll0_deg=0",
            "scenario.duration_s=5",
        ],
    )
    g = resolve_gains(cfg)
    ctrl = build_controller(cfg, g, plant_from_config(cfg), "off")
    write_design_files(tmp_path, [FlownDesign.of(cfg, ctrl)], [0])
    path = tmp_path / "design.json"
    doc = json.loads(path.read_text(encoding="utf-8"))
    reg, K = doc["region"], np.array(doc["K"])
    P, c, r = np.array(reg["P"]), float(reg["level"]), np.array(reg["rate_limits"])
    iss_level, tau_min, dt = float(reg["iss"]["level_split"]), float(doc["tau_min"]), float(doc["dt_s"])
    # max over E = {ξᵀPξ ≤ c} of |K_i ξ| is √c ‖K_i‖_{P⁻¹}: beyond the roll-rate limit
    reach = np.sqrt(c * np.einsum("ij,jk,ik->i", K, np.linalg.inv(P), K))
    assert reach[0] > 1.2 * r[0]
    assert reg["iss"]["inside_split"] and iss_level < 0.5 * c
    rec = run_closed_loop(cfg, ctrl)
    cert = rec.certified
    assert cert.all()  # the start lies inside E and E is invariant under |d|, |d̂| ≤ d̄
    # the rate limit acts on certified ticks: u̇ = K ξ̂ − Kp d̂ (ė = −(f + d̂)) rebuilt here beyond φ̇_max
    u_dot = np.einsum("ij,kj->ki", K, rec.xi) - np.einsum("ij,kj->ki", K[:, :2], rec.d_hat)
    sat = cert & (np.abs(u_dot[:, 0]) > r[0])
    assert 10 <= sat.sum() and np.array_equal(sat, cert & rec.saturated_channels[:, 0])
    V = np.einsum("ki,ij,kj->k", rec.xi, P, rec.xi)
    assert np.all(V[cert] <= c) and V[0] > 2 * iss_level
    # V(t + Δ) ≤ max(2μ_s‖d̄‖², e^{−τ_min Δ} V(t)) + slack on certified pairs; slack: rounding of V (1e-9 c)
    for j in (1, 10, 50):
        both = cert[:-j] & cert[j:]
        bound = np.maximum(iss_level, np.exp(-tau_min * j * dt) * V[:-j]) + 1e-9 * c
        assert np.all(V[j:][both] <= bound[both]), j
    # on the saturated ticks themselves V still decays at ≥ τ_min, one tick at a time
    s = np.flatnonzero(sat[:-1] & cert[1:])
    assert s.size >= 10 and np.all(V[s + 1] <= np.exp(-tau_min * dt) * V[s])


def test_an_offline_run_whose_record_would_not_fit_in_memory_is_refused_before_it_flies(tmp_path, monkeypatch, capsys):
    from sim import run_offline

    monkeypatch.setattr(run_offline, "physical_memory_bytes", lambda: 4 * 10**9)  # a 4 GB machine
    flown = []
    monkeypatch.setattr(run_offline, "fly", lambda *a, **k: flown.append(1))
    argv = ["--out", str(tmp_path / "run"), "--no-plot", "--set", "scenario.dt_s=0.002"]
    assert run_offline.main([*argv, "--duration", "86400"]) == 2  # 43.2 M ticks
    assert "keeps its record in memory" in capsys.readouterr().err and not flown
    assert not (tmp_path / "run").exists()
    for bad in ("nan", "inf", "-1"):
        assert run_offline.main([*argv, "--duration", bad]) == 2
        assert "finite number" in capsys.readouterr().err
    assert run_offline.record_too_large(1_000_000, 4 * 10**9) is None  # 1 GB of record on 4 GB: flown
    assert run_offline.record_too_large(3_000_000, 4 * 10**9) is not None
    assert run_offline.record_too_large(10**9, None) is None  # a platform that does not say: not refused
