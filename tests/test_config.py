"""Tests for fcbridge.config: the embedded default, validation errors and --set overrides."""

import json
import math
import re
import subprocess
import sys
import tomllib
import typing
from pathlib import Path

import numpy as np
import pytest

from fcbridge.config import (
    Config,
    ConfigError,
    config_from_dict,
    config_to_toml,
    load_config,
)
from fcbridge.validation import CONFIG_BOUNDS
from support.fakes import CaptureLink

ROOT = Path(__file__).resolve().parents[1]


def test_paper_toml_equals_the_embedded_default():
    assert load_config(ROOT / "config" / "paper.toml") == Config()


def test_effective_config_round_trips_through_toml():
    c = load_config(None, ["scenario.seed=7", "compensation.backend=cvxpy", "limits.roll_max_deg=45"])
    assert config_from_dict(tomllib.loads(config_to_toml(c))) == c
    assert (c.scenario.seed, c.compensation.backend, c.limits.roll_max_deg) == (7, "cvxpy", 45.0)


@pytest.mark.parametrize(
    "override, fragment",
    [
        ("scenario.dt_s=-5", "scenario.dt_s must be"),
        ("scenario.seed=1.5", "scenario.seed must be an integer"),
        ("scenario.seed=true", "scenario.seed must be an integer"),
        ("design.k_max=nan", "design.k_max must be finite"),
        ("design.k_max=inf", "design.k_max must be finite"),
        ("compensation.backend=gurobi", "compensation.backend must be one of"),
        ("scenario.bogus=1", "scenario.bogus is not a known key"),
        ("nosuch.key=1", "[nosuch] is not a known section"),
        ("limits.load_factor_max=0.5", "limits.load_factor_max must be"),
        ('scenario.airspeed_m_s="fast"', "scenario.airspeed_m_s must be a number"),
        ("controller.gains=file", "controller.gains_file must be"),
        ("controller.compensation=fixed", 'controller.delta_k_fixed must be set when compensation = "fixed"'),
        ("controller.delta_k_fixed=[[1.0, 2.0], [3.0, 4.0]]", "controller.delta_k_fixed must be empty or a finite 2×4"),
        ("controller.delta_k_fixed=[[1.0, 2.0, 3.0, nan], [0.0, 0.0, 0.0, 0.0]]", "controller.delta_k_fixed"),
        ("seed=3", "--set key must be section.key"),
        ("scenario.seed", "--set expects KEY=VALUE"),
    ],
)
def test_bad_values_give_clear_errors(override, fragment):
    with pytest.raises(ConfigError) as err:
        load_config(None, [override])
    assert fragment in str(err.value)


def test_a_value_nested_too_deeply_is_a_clear_error_not_a_recursion_crash(tmp_path):
    # tomllib parses nested arrays recursively: a hostile file or --set value ended in a RecursionError traceback
    deep = "[" * 3000 + "]" * 3000
    bad = tmp_path / "deep.toml"
    bad.write_text(f"[scenario]\nseed = {deep}\n")
    with pytest.raises(ConfigError, match="nests too deeply"):
        load_config(bad)
    with pytest.raises(ConfigError, match="--set scenario.seed: the value nests too deeply"):
        load_config(None, [f"scenario.seed={deep}"])


def test_bad_files_give_clear_errors(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario\nseed = 1\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
    bad.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ConfigError):
        load_config(bad)
    bad.write_text("scenario = 3\n")
    with pytest.raises(ConfigError, match="must be a table"):
        load_config(bad)
    bad.write_text("[scenario]\nsed = 3\n")
    with pytest.raises(ConfigError) as err:
        load_config(bad)
    assert str(bad) in str(err.value) and "did you mean 'seed'" in str(err.value)
    bad.write_text("[limits]\nroll_max_deg = 120\n")
    with pytest.raises(ConfigError) as err:
        load_config(bad)
    assert str(bad) in str(err.value) and "limits.roll_max_deg" in str(err.value) and "120" in str(err.value)


# -- every bound, walked: what the loader accepts starts the daemon; what it refuses exits 2 naming the key --


def _int_key(key: str) -> bool:
    section, name = key.split(".")
    return typing.get_type_hints(type(getattr(Config(), section)))[name] is int


def _ends(key: str) -> tuple[list, list]:
    """(lowest and highest accepted values, one value just outside each end)."""
    b = CONFIG_BOUNDS[key]
    if _int_key(key):
        lo = int(b.lo) + (1 if b.lo_open else 0)
        hi = int(b.hi) - (1 if b.hi_open else 0)
        return [lo, hi], [lo - 1, hi + 1]
    return list(b.extremes()), list(b.outside())


def _text(v) -> str:
    return str(v) if isinstance(v, int) else repr(float(v))


# keys that only matter in another mode are walked in that mode
_CONTEXT = {
    "design.eps_p": ["design.method=paper"],
    "design.hinf_alpha": [],
    "baseline.zeta": ["controller.gains=decoupled"],
    "baseline.omega_n": ["controller.gains=decoupled"],
}
# keys stage 1 depends on run the design; the others fly a gains file designed once (the same K)
_DESIGNED = {k for k in CONFIG_BOUNDS if k.startswith(("design.", "baseline."))} | {"scenario.airspeed_m_s"}


@pytest.fixture(scope="module")
def gains_file(tmp_path_factory):
    from fcbridge.gains import resolve_gains, save_gains

    path = tmp_path_factory.mktemp("gains") / "gains.json"
    save_gains(path, resolve_gains(Config()))
    return path


@pytest.fixture
def restore_signals():
    import signal

    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, h in saved.items():
        signal.signal(s, h)


@pytest.mark.parametrize("key", sorted(CONFIG_BOUNDS))
def test_every_accepted_bound_starts_the_daemon_and_every_refused_one_exits_2(key, gains_file, capsys, restore_signals):
    from fcbridge.cli import main
    from fcbridge.daemon.loop import ControllerDaemon
    from fcbridge.daemon.options import DaemonOptions

    accepted, refused = _ends(key)
    context = (
        _CONTEXT.get(key, [])
        if key in _DESIGNED
        else ["controller.gains=file", f"controller.gains_file={json.dumps(str(gains_file))}"]
    )
    section, name = key.split(".")
    for v in accepted:
        cfg = load_config(None, [*context, f"{key}={_text(v)}"])
        assert getattr(getattr(cfg, section), name) == v
        daemon = ControllerDaemon(cfg, DaemonOptions(enforce_solve_budget=False), link=CaptureLink())
        # the parameter table holds every default in range, and the controller flies a tick
        for d in daemon.params.definitions:  # compared as the float32 the wire carries
            stored = np.float32(daemon.params.value(d.name))
            assert np.float32(d.min_value) <= stored <= np.float32(d.max_value), (key, v, d.name)
        x0, u0 = daemon.plant.trim()
        daemon.controller.reset(u0)
        tick = daemon.controller.tick(x0 + 0.1, np.zeros(2), cfg.scenario.dt_s)
        assert tick.ok and np.all(np.isfinite(tick.u)), (key, v, tick.status)
        daemon.close()
    for v in refused:
        assert main(["config", "show", "--set", f"{key}={_text(v)}"]) == 2, (key, v)
        err = capsys.readouterr().err
        assert f"{key} must be" in err, (key, v, err)


def test_dt_must_be_a_whole_number_of_milliseconds():
    assert load_config(None, ["scenario.dt_s=0.007"]).scenario.dt_s == 0.007
    with pytest.raises(ConfigError, match="scenario.dt_s must be a whole number of milliseconds"):
        load_config(None, ["scenario.dt_s=0.0025"])


@pytest.mark.loopback
def test_vehicle_and_daemon_both_start_at_the_ends_of_the_shared_bounds(tmp_path):
    # the keys the vehicle process reads too (control rate, roll and load-factor limits, airspeed), all at their
    # lowest accepted values in one run and all at their highest in another; the two runs fly side by side
    keys = (
        "scenario.dt_s",
        "limits.roll_max_deg",
        "limits.load_factor_min",
        "limits.load_factor_max",
        "scenario.airspeed_m_s",
    )
    procs = []
    for end in (0, 1):
        sets = [a for k in keys for a in ("--set", f"{k}={_text(_ends(k)[0][end])}")]
        procs.append(
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "fcbridge.cli",
                    "--sim",
                    "kinematic",
                    "--out",
                    str(tmp_path / str(end)),
                    "--companion-port",
                    "0",
                    "--gcs",
                    "none",
                    "--no-plot",
                    "--duration",
                    "1.0",
                    *sets,
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
        )
    for end, proc in enumerate(procs):
        out, _ = proc.communicate(timeout=120)
        assert proc.returncode == 0, out
        summary = json.loads((tmp_path / str(end) / "summary.json").read_text())
        assert summary["ticks"] == round(1.0 / _ends("scenario.dt_s")[0][end]) and not summary["stopped_early"]


def test_certificate_section_defaults_derive_the_envelope_from_limits_and_scenario():
    from fcbridge.gains import envelope_from_config, region_settings_from_config

    cfg = load_config(None)
    env = envelope_from_config(cfg)
    assert env.roll_max_rad == pytest.approx(math.radians(cfg.limits.roll_max_deg))
    assert env.flight_path_max_rad == pytest.approx(math.radians(60.0))  # |γ₀| = 45° + 15°
    assert (env.load_factor_min, env.load_factor_max) == (0.0, 3.0)
    assert env.airspeed_min_m_s == env.airspeed_max_m_s == 25.0
    s = region_settings_from_config(cfg)
    np.testing.assert_allclose(s.d_bar, [0.25, 0.25])  # the paper's L/2
    s = region_settings_from_config(load_config(None, ["certificate.d_bar_rad_s=[0.1, 0.2]"]))
    np.testing.assert_allclose(s.d_bar, [0.1, 0.2])


@pytest.mark.parametrize(
    "override, fragment",
    [
        ("certificate.beta_fraction=1.0", "certificate.beta_fraction"),
        ("certificate.tau_min_fraction=0", "certificate.tau_min_fraction"),
        ("certificate.d_bar_rad_s=[0.1]", "certificate.d_bar_rad_s"),
        ("certificate.airspeed_min_m_s=2", "certificate.airspeed_min_m_s"),
    ],
)
def test_bad_certificate_values_are_rejected(override, fragment):
    with pytest.raises(ConfigError, match=fragment.replace(".", r"\.")):
        load_config(None, [override])


def test_an_envelope_beyond_the_limits_is_rejected():
    from fcbridge.gains import envelope_from_config

    with pytest.raises(ConfigError, match="roll_max_deg"):
        envelope_from_config(load_config(None, ["certificate.roll_max_deg=70"]))


# -- the vehicle side of the same walk: what the loader accepts builds the vehicle, its table and its plant --


@pytest.mark.parametrize("key", sorted(CONFIG_BOUNDS))
def test_every_accepted_bound_builds_the_vehicle_config_its_parameter_table_and_the_kinematic_plant(key):
    from fcbridge.link.params import ParamTable
    from sim.plants.kinematic import aircraft_from_config
    from sim.serve import _parser, _vehicle_config
    from sim.vehicle.param_table import vehicle_param_definitions
    from sim.vehicle.personalities import personality_for

    for v in _ends(key)[0]:
        cfg = load_config(None, [*_CONTEXT.get(key, []), f"{key}={_text(v)}"])
        # the vehicle flies two periods past the scenario's duration (fcbridge.run)
        duration = cfg.scenario.duration_s + 2 * cfg.scenario.dt_s
        for mode in ([], ["--realtime"]):
            args = _parser().parse_args([*mode, "--gcs", "none", "--duration", repr(duration)])
            vc = _vehicle_config(args, cfg, None)
            table = ParamTable(vehicle_param_definitions(vc, personality_for(vc)))
            for d in table.definitions:  # every default inside its range, as the float32 the wire carries
                stored = np.float32(table.value(d.name))
                assert np.float32(d.min_value) <= stored <= np.float32(d.max_value), (key, v, d.name)
        assert vc.control_period_ms == round(1000 * cfg.scenario.dt_s)
        state = aircraft_from_config(cfg).step(_trim_command(cfg), cfg.scenario.dt_s)
        assert np.isfinite(state.course_rad) and np.isfinite(state.flight_path_rad), (key, v)


def _trim_command(cfg: Config):
    from sim.plants.aircraft import AttitudeCommand

    return AttitudeCommand(0.0, 1.0, cfg.scenario.airspeed_m_s)


def _jsbsim_bounds():
    from sim.plants.jsbsim_config import JSBSIM_SCENARIO_BOUNDS

    return JSBSIM_SCENARIO_BOUNDS


@pytest.mark.jsbsim
@pytest.mark.parametrize("key", ["scenario.airspeed_m_s", "scenario.flight_path0_deg", "scenario.roll0_deg"])
def test_jsbsim_limits_start_the_plant_inside_and_name_the_scenario_key_outside(key):
    from sim.plants.jsbsim_plant import jsbsim_aircraft_from_config

    bound = _jsbsim_bounds()[key]
    for v in bound.extremes():
        cfg = load_config(str(ROOT / "sim" / "plants" / "jsbsim.toml"), [f"{key}={_text(v)}"])
        state = jsbsim_aircraft_from_config(cfg).step(_trim_command(cfg), cfg.scenario.dt_s)
        assert np.isfinite(state.course_rad) and np.isfinite(state.flight_path_rad), (key, v)
    for v in bound.outside():
        cfg = load_config(str(ROOT / "sim" / "plants" / "jsbsim.toml"), [f"{key}={_text(v)}"])  # the loader accepts it
        with pytest.raises(ConfigError, match=rf"^{re.escape(key)} must be {re.escape(bound.describe())}, got"):
            jsbsim_aircraft_from_config(cfg)


def test_jsbsim_limits_lie_inside_the_config_bounds():
    for key, bound in _jsbsim_bounds().items():
        lo, hi = bound.extremes()
        assert CONFIG_BOUNDS[key].contains(lo) and CONFIG_BOUNDS[key].contains(hi), key


@pytest.mark.loopback
@pytest.mark.jsbsim
def test_a_gamma0_beyond_the_airframe_exits_2_naming_the_key_before_the_vehicle_is_ready(tmp_path):
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "fcbridge.cli",
            "--sim",
            "jsbsim",
            "--set",
            "scenario.flight_path0_deg=60",
            "--out",
            str(tmp_path),
            "--companion-port",
            "0",
            "--gcs",
            "none",
            "--no-plot",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        check=False,
    )
    assert done.returncode == 2, done.stderr
    assert "scenario.flight_path0_deg must be in (-45, 45) deg, got 60.0" in done.stderr
    assert "Traceback" not in done.stderr and not (tmp_path / "summary.json").exists()


def test_a_config_error_the_daemon_finds_exits_2_before_the_vehicle_starts(tmp_path, capsys, restore_signals):
    from fcbridge.cli import main

    # the loader accepts a gains file it has not read; the daemon's stage 1 reads it
    rc = main(
        [
            "--sim",
            "kinematic",
            "--out",
            str(tmp_path),
            "--companion-port",
            "0",
            "--gcs",
            "none",
            "--no-plot",
            "--set",
            "controller.gains=file",
            "--set",
            f"controller.gains_file={json.dumps(str(tmp_path / 'no.json'))}",
        ]
    )
    assert rc == 2
    assert "cannot read gains file" in capsys.readouterr().err
    assert not list(tmp_path.glob("vehicle*")) and not (tmp_path / "summary.json").exists()
