"""Tests for fcbridge.control.region.flags_batch: the flags of a run computed after it equal each tick's own flags
bit for bit (every path: the vectorised one, the ticks sent back to the per-tick functions, no region), and the
closed loop's deferred flags equal the tick-by-tick record."""

import dataclasses
import math

import numpy as np
import pytest

from fcbridge.config import load_config
from fcbridge.control.jacobian import closed_loop_blocks, closed_loop_jacobian
from fcbridge.control.region.flags import RegionFactors, certificate_flags
from fcbridge.control.region.flags_batch import certificate_flags_batch, fixed_gain_rates
from fcbridge.controller import build_controller
from fcbridge.gains import plant_from_config, resolve_gains
from fcbridge.summary import TIMING_COLUMNS

# the ISS envelope of tests/test_closed_loop.py: the two-channel ISS test is evaluated on the ticks with |d̂| ≤ d̄
_INSIDE = ["scenario.disturbance_level=0.001", "certificate.d_bar_rad_s=[0.0009, 0.0009]"]


@pytest.fixture(scope="module", params=["paper", "iss_inside"])
def setup(request):
    cfg = load_config(None, [] if request.param == "paper" else _INSIDE)
    gains = resolve_gains(cfg)
    assert gains.region is not None and gains.region.iss_split_inside == (request.param == "iss_inside")
    return cfg, plant_from_config(cfg), gains


def _states(rng, count):
    """(x, u, ẋ̂): from tiny errors at trim to far outside E, rates with small and large disturbances."""
    for _ in range(count):
        scale = 10.0 ** rng.uniform(-4, 0)
        x = scale * rng.uniform([-1, -0.5], [1, 0.5])
        u = np.array([scale * rng.uniform(-0.5, 0.5), 1.0 + scale * rng.uniform(-0.3, 0.3)])
        yield x, u, rng.uniform(-0.1, 0.1, 2) * scale


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


def _fields(tick):
    f = tick.flags
    return (f.v_lyap, f.sector_tau, f.sampled_rate, f.lmi_ok, f.in_region, f.sampled_ok, f.iss_ok, f.d_hat is not None)


@pytest.mark.parametrize("compensation", ["off", "online", "fixed"])
def test_deferred_flags_and_rates_equal_each_ticks_own(setup, compensation):
    cfg, plant, gains = setup
    if compensation == "fixed":
        cfg = cfg.replace(controller=dataclasses.replace(cfg.controller, delta_k_fixed=(0.01 * gains.K).tolist()))
    per_tick, deferred = (build_controller(cfg, gains, plant, compensation) for _ in range(2))
    log = deferred.defer_flags()
    ticks = []
    for x, u, xdot in _states(np.random.default_rng(5), 150):
        per_tick.reset(u)
        deferred.reset(u)
        a, b = per_tick.tick(x, xdot, 0.01), deferred.tick(x, xdot, 0.01)
        assert a.ok and b.ok and b.flags is None and _same(a.u, b.u)
        ticks.append(a)
    got = log.flags()
    names = ("v_lyap", "sector_tau", "sampled_rate", "lmi_ok", "in_region", "sampled_ok", "iss_ok", "has_d_hat")
    want = list(zip(*(_fields(t) for t in ticks)))
    for name, column in zip(names, want):
        assert _same(getattr(got, name), np.array(column)), name
    assert _same(got.certified, np.array([t.flags.certified for t in ticks]))
    assert _same(log.xi(), np.array([t.flags.xi for t in ticks]))
    rates = log.rates()
    if compensation == "online":
        assert rates is None
    else:
        assert _same(rates, np.array([t.tau for t in ticks]))
    # the test has teeth: both outcomes occur (and, inside the ISS envelope, iss_ok too)
    assert 0 < got.certified_nominal.sum() < len(ticks)
    if gains.region.iss_split_inside and compensation == "off":
        assert got.iss_ok.any()


def _one_tick_inputs(plant, gains, x, u, e):
    L1, L2 = closed_loop_blocks(plant.A(x, u), plant.B(x, u))
    return L1, L2, np.concatenate([-plant.f(x, u), e])


def test_ticks_off_the_vectorised_path_get_the_per_tick_answer(setup):
    cfg, plant, gains = setup
    region, K = gains.region, gains.K
    rng = np.random.default_rng(9)
    rows = [_one_tick_inputs(plant, gains, x, u, -x) for x, u, _ in _states(rng, 12)]
    L1 = np.array([r[0] for r in rows])
    L2 = np.array([r[1] for r in rows])
    xi = np.array([r[2] for r in rows])
    L1[1, 0, 0] = 0.3  # not the kinematic pattern: the series transition matrix
    L1[2, 1, 1] = 80.0  # a step that needs squaring
    L1[3, 0, 1] = math.nan  # not finite: no sampled rate
    xi[4] = 1e60  # V would overflow
    L2[5, 0, 0] = 1e200  # M overflows: the sector rate is −inf
    Ka = np.repeat(K[None], len(rows), axis=0)
    d_hat = np.zeros((len(rows), 2))
    factors, tau_min = RegionFactors(region), 0.5 * region.beta
    if region.iss_split_inside:
        # the ISS test of the non-finite tick raises tick by tick (Controller.tick would hold): so does the batch
        with pytest.raises(np.linalg.LinAlgError), np.errstate(all="ignore"):
            certificate_flags_batch(region, factors, Ka, L1, L2, xi, d_hat, tau_min, 0.01)
    d_hat[1:6] = 1.0  # beyond d̄: no ISS test on the odd ticks
    with np.errstate(all="ignore"):  # the per-tick functions warn on the overflowing ticks
        got = certificate_flags_batch(region, factors, Ka, L1, L2, xi, d_hat, tau_min, 0.01)
    for k in range(len(rows)):
        with np.errstate(all="ignore"):
            J = closed_loop_jacobian(L1[k], L2[k], Ka[k])
            f = certificate_flags(region, Ka[k], J, L2[k], xi[k], tau_min, factors, L1[k], 0.01, d_hat[k])
        assert _same(got.v_lyap[k], f.v_lyap) and _same(got.sector_tau[k], f.sector_tau), k
        assert _same(got.sampled_rate[k], f.sampled_rate) and got.lmi_ok[k] == f.lmi_ok, k
        assert (got.in_region[k], got.sampled_ok[k], got.iss_ok[k]) == (f.in_region, f.sampled_ok, f.iss_ok), k
    assert got.sector_tau[5] == -math.inf and got.sampled_rate[3] == -math.inf and not got.in_region[4]


def test_without_a_region_nothing_is_certified_and_no_rate_is_made(setup):
    _, _, gains = setup
    got = certificate_flags_batch(None, None, np.zeros((3, 2, 4)), np.zeros((3, 4, 4)), np.zeros((3, 4, 2)),
                                  np.zeros((3, 4)), np.zeros((3, 2)), 0.1, 0.01)  # fmt: skip
    # nothing is certified; each tick still carries the estimate's d̂, as its own flags do (for the record)
    assert not got.certified_nominal.any() and np.all(got.v_lyap == math.inf) and got.has_d_hat.all()
    assert np.all(fixed_gain_rates(np.zeros((3, 4, 4)), np.zeros((3, 4, 2)), gains.K, gains.P, None) == -math.inf)


def test_the_closed_loops_deferred_record_equals_the_tick_by_tick_record():
    from sim import closed_loop

    cfg = load_config(None, ["scenario.duration_s=2.5"])
    gains = resolve_gains(cfg)
    plant = plant_from_config(cfg)
    recs = []
    for deferred in (False, True):
        controller = build_controller(cfg, gains, plant, "off")
        recs.append(closed_loop._run(cfg, controller, None, None, "kinematic", deferred=deferred))
    a, b = recs
    for field in dataclasses.fields(a):
        if field.name not in (*TIMING_COLUMNS, "wall_s"):
            assert _same(getattr(a, field.name), getattr(b, field.name)), field.name
    # the first 2.5 s: outside E, with the sector and sampled-data rates met
    assert a.lmi_ok.all() and a.sampled_ok.all() and not a.in_region.any() and np.isfinite(a.tau).all()


def test_a_run_longer_than_the_deferred_limit_checks_its_flags_tick_by_tick(monkeypatch):
    # FlagLog keeps every tick's certificate inputs (≈ 3.5 kB a tick): a long run must not defer
    from fcbridge.controller import Controller
    from sim import closed_loop

    cfg = load_config(None, ["scenario.duration_s=1.0"])  # 100 ticks
    gains, plant = resolve_gains(cfg), plant_from_config(cfg)
    short = closed_loop.run_closed_loop(cfg, build_controller(cfg, gains, plant, "off"))
    monkeypatch.setattr(closed_loop, "DEFERRED_FLAGS_MAX_TICKS", 99)

    def refuse(self):
        raise AssertionError("a run above the limit deferred its flags")

    monkeypatch.setattr(Controller, "defer_flags", refuse)
    long = closed_loop.run_closed_loop(cfg, build_controller(cfg, gains, plant, "off"))
    for field in dataclasses.fields(short):
        if field.name not in (*TIMING_COLUMNS, "wall_s"):
            assert _same(getattr(short, field.name), getattr(long, field.name)), field.name
