"""sim.plants.actuation: "direct" is the bare plant, "ardupilot" flies the daemon's pitch loop and ArduPlane's first-order
pitch attitude loop (τ from [actuation]), the closed loops converge through it, sweeps select it, bad values are refused."""

import math
from pathlib import Path

import numpy as np
import pytest

from fcbridge.config import ConfigError, load_config
from fcbridge.daemon.profiles import make_profile
from fcbridge.daemon.profiles.base import TargetInputs, autopilot_settings
from fcbridge.units import GRAVITY_M_S2
from sim import sweep
from sim.closed_loop import VARIANTS, fly
from sim.plants.actuation import ArduPilotActuation, with_actuation
from sim.plants.aircraft import AttitudeCommand
from sim.plants.kinematic import aircraft_from_config
from sim.plants.registry import build_aircraft, build_plant

ROOT = Path(__file__).resolve().parents[1]
# level trim, no disturbance: a clean step response; the outer-loop gains pinned so a retune elsewhere moves no expectation
LEVEL = [
    "actuation.mode=ardupilot",
    "scenario.disturbance_level=0",
    "scenario.flight_path0_deg=0",
    "scenario.roll0_deg=0",
    "scenario.load_factor0=1",
    "autopilot.flight_path_gain=1.0",
    "autopilot.max_lead_deg=5.0",
    "autopilot.pitch_time_constant_s=0",  # no rate feed-forward: the pure first-order chain
]


def _commands(n: int) -> list[AttitudeCommand]:
    """A varied command sequence inside the limits (roll and load factor both move)."""
    t = 0.01 * np.arange(n)
    return [AttitudeCommand(0.6 * math.sin(0.7 * tk), 1.0 + 0.4 * math.sin(1.3 * tk), 25.0) for tk in t]


def test_direct_is_the_plant_itself_and_flies_exactly_as_the_unwrapped_factory():
    cfg = load_config(None, ["actuation.mode=direct"])
    assert load_config(None).actuation.mode == "direct"  # the default
    wrapped, bare = build_aircraft("kinematic", cfg), aircraft_from_config(cfg)
    assert type(wrapped) is type(bare) and with_actuation(bare, cfg) is bare
    for cmd in _commands(300):
        assert wrapped.step(cmd, 0.01) == bare.step(cmd, 0.01)  # every field, bit for bit


def test_ardupilot_wraps_either_plant_and_changes_what_is_flown():
    cfg = load_config(None, ["actuation.mode=ardupilot"])
    ac = build_aircraft("kinematic", cfg)
    assert isinstance(ac, ArduPilotActuation) and type(ac.inner) is type(build_plant("kinematic", cfg))
    bare = build_plant("kinematic", cfg)
    states = [(ac.step(c, 0.01), bare.step(c, 0.01)) for c in _commands(100)]
    assert states[-1][0].load_factor != states[-1][1].load_factor
    # reset starts the pitch loop again, bumpless: the same sequence flies the same states
    ac.reset()
    again = [ac.step(c, 0.01) for c in _commands(100)]
    assert again == [a for a, _ in states]


@pytest.mark.parametrize("tau", [0.3, 0.5, 0.8])
def test_a_step_in_n_cmd_gives_the_first_order_pitch_response_of_the_configured_tau(tau):
    cfg = load_config(None, [*LEVEL, f"actuation.pitch_time_constant_s={tau}"])
    ac = build_aircraft("kinematic", cfg)
    dt, v, k_gamma, n_step = cfg.scenario.dt_s, cfg.scenario.airspeed_m_s, 1.0, 1.1
    theta, gamma, nz, target = [], [], [], []
    s = ac.state()
    for _ in range(300):  # 3 s: > 7 τ / (1 + k_γ) for every τ here
        theta.append(s.pitch_rad)
        gamma.append(s.flight_path_rad)
        s = ac.step(AttitudeCommand(0.0, n_step, v), dt)
        target.append(ac.pitch_target_rad)
        nz.append(s.load_factor)  # the load factor the plant flew over that step
    theta, gamma, nz, target = map(np.array, (theta, gamma, nz, target))
    # the pitch follows θ̇ = (θ_t − θ)/τ: least squares over the record, within 0.1 % (only the plant's RK4 of cos γ differs)
    err, rate = target - theta, np.diff(np.append(theta, s.pitch_rad)) / dt
    tau_hat = (err @ err) / (err @ rate)
    assert tau_hat == pytest.approx(tau, rel=1e-3)
    # the realised flight-path rate lags the commanded one, first order with τ / (1 + k_γ) (the outer loop's lead):
    # per step the lag shrinks by 1 − dt (1 + k_γ) / τ (both loops are one forward-Euler step per period), within 1 %,
    # fitted over its first two time constants (later the slow ramp of the commanded rate, below, shows)
    lag = 1.0 - (nz - np.cos(gamma)) / (n_step - np.cos(gamma))
    t = dt * np.arange(lag.size)
    used = lag > math.exp(-2.0)
    tau_fit = -1.0 / np.polyfit(t[used], np.log(lag[used]), 1)[0]
    assert tau_fit == pytest.approx(-dt / math.log(1.0 - dt * (1.0 + k_gamma) / tau), rel=0.01)
    assert tau_fit == pytest.approx(tau / (1.0 + k_gamma), rel=0.04)  # its continuous-time value
    # it settles on the commanded γ̇_c = g (n_cmd − cos γ) / V, which itself ramps as cos γ falls: a first-order lag
    # follows a ramp τ_eff · dγ̇_c/dt = τ_eff (g / V) sin γ · γ̇_c behind (0.6–1.4 % here); within 0.5 % of that
    rate, rate_cmd = (GRAVITY_M_S2 * (n - math.cos(gamma[-1])) / v for n in (nz[-1], n_step))
    ramp_lag = (tau / (1.0 + k_gamma)) * GRAVITY_M_S2 / v * math.sin(gamma[-1])
    assert rate == pytest.approx(rate_cmd * (1.0 - ramp_lag), rel=0.005)


def test_with_the_rate_feed_forward_the_flight_path_rate_follows_the_command_without_the_lag():
    # [autopilot] pitch_time_constant_s = τ (the default 0.5 s = PTCH2SRV_TCONST): θ_cmd carries τ γ̇_cmd, so
    # the first-order pitch loop flies γ̇_cmd from the first period on instead of lagging by τ / (1 + k_γ)
    cfg = load_config(None, [*LEVEL[:-1], "autopilot.pitch_time_constant_s=0.5"])
    ac = build_aircraft("kinematic", cfg)
    dt, v, n_step = cfg.scenario.dt_s, cfg.scenario.airspeed_m_s, 1.1
    s, lag = ac.state(), []
    for _ in range(100):
        gamma = s.flight_path_rad
        s = ac.step(AttitudeCommand(0.0, n_step, v), dt)
        lag.append(1.0 - (s.load_factor - math.cos(gamma)) / (n_step - math.cos(gamma)))
    lag = np.abs(np.array(lag))
    assert lag.max() < 0.05  # without the feed-forward the first periods lag by ≈ 1 − dt (1 + k_γ)/τ ≈ 96 %


def test_the_pitch_target_is_the_daemons_ardupilot_profile_target_tick_by_tick():
    ap = ["autopilot.flight_path_gain=1.7", "autopilot.max_lead_deg=3", "autopilot.incidence_time_constant_s=0.7"]
    ap.append("autopilot.pitch_time_constant_s=0.4")  # set: unset, the profile and the first-order actuation differ
    cfg = load_config(
        None, ["actuation.mode=ardupilot", "autopilot.pitch_min_deg=-10", "autopilot.pitch_max_deg=15", *ap]
    )
    ac = build_aircraft("kinematic", cfg)
    profile = make_profile("ardupilot", autopilot_settings(cfg))
    # what the daemon learns from the simulated ArduPlane's parameters (ROLL_LIMIT_DEG, PTCH_LIM_MIN/MAX_DEG)
    profile.set_limits(math.radians(cfg.limits.roll_max_deg), math.radians(-25.0), math.radians(20.0))
    s = ac.state()
    profile.reset(s.pitch_rad, s.flight_path_rad)
    for k, cmd in enumerate(_commands(400)):
        inputs = TargetInputs(
            k * 10,
            cmd.roll_rad,
            cmd.load_factor,
            s.roll_rad,
            s.pitch_rad,
            s.yaw_rad,
            s.flight_path_rad,
            25.0,
            0.01,
            1,
            1,
        )
        expected = profile.pitch_target(inputs)
        s = ac.step(cmd, 0.01)
        assert ac.pitch_target_rad == expected


def test_bad_actuation_values_are_config_errors_naming_the_key():
    with pytest.raises(ConfigError, match=r"actuation\.mode must be one of direct, ardupilot, got 'px5'"):
        load_config(None, ["actuation.mode=px5"])
    with pytest.raises(ConfigError, match=r"actuation\.pitch_time_constant_s must be in \[0\.2, 1\] s"):
        load_config(None, ["actuation.pitch_time_constant_s=0.1"])
    with pytest.raises(ConfigError, match=r"actuation\.tau is not a known key"):
        load_config(None, ["actuation.tau=0.5"])


def _converged(flown, within_deg: float = 2.0) -> bool:
    """The sweep's criterion: mean |e| over the last 2 s below within_deg on χ and γ."""
    e = flown.record.e[-int(round(2.0 / 0.01)) :]
    return bool(np.all(np.degrees(np.abs(e).mean(axis=0)) < within_deg))


@pytest.mark.loopback
def test_the_kinematic_closed_loop_converges_through_ardupilot_actuation():
    direct = fly(load_config(None), VARIANTS["sound_K+online_dK"])
    flown = fly(load_config(None, ["actuation.mode=ardupilot"]), VARIANTS["sound_K+online_dK"])
    assert flown.record.hold_ticks == 0 and _converged(flown) and _converged(direct)
    # the lag is seen: the γ channel flies differently, χ hardly (roll is not lagged)
    assert flown.metrics["e_gamma"]["itae"] != direct.metrics["e_gamma"]["itae"]
    assert flown.metrics["e_chi"]["itae"] == pytest.approx(direct.metrics["e_chi"]["itae"], rel=0.02)


@pytest.mark.jsbsim
@pytest.mark.loopback
def test_the_jsbsim_closed_loop_converges_through_ardupilot_actuation():
    cfg = load_config(ROOT / "sim" / "plants" / "jsbsim.toml", ["actuation.mode=ardupilot"])
    flown = fly(cfg, VARIANTS["sound_K+online_dK"], plant="jsbsim")
    assert flown.record.hold_ticks == 0 and _converged(flown, within_deg=0.5)


@pytest.mark.loopback
def test_a_sweep_grid_over_actuation_flies_both_modes(tmp_path):
    text = (
        f'[sweep]\nbase = "{(ROOT / "config" / "paper.toml").as_posix()}"\nseed = 5\nsamples = 1\n'
        'variants = ["sound_K"]\n[set.scenario]\nduration_s = 3.0\n[grid.actuation]\nmode = ["direct", "ardupilot"]\n'
    )
    path = tmp_path / "sweep.toml"
    path.write_text(text, encoding="utf-8")
    runs = sweep.plan_runs(sweep.load_sweep(path))
    assert [next(o for o in r.overrides if o.startswith("actuation.")) for r in runs] == [
        'actuation.mode="direct"',
        'actuation.mode="ardupilot"',
    ]
    rows = [sweep.run_one(r) for r in runs]
    assert all(r["error"] == "" for r in rows) and rows[0]["e_gamma_itae"] != rows[1]["e_gamma_itae"]
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('"ardupilot"]', '"ardupilt"]'), encoding="utf-8")
    with pytest.raises(sweep.SweepConfigError, match="actuation.mode"):
        sweep.load_sweep(bad)
