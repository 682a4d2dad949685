"""The JSBSim plant's [atmosphere]: seeded Dryden turbulence (milspec, tustin) and a steady wind, in the plant,
the offline closed loop and a sweep (local and Dask byte-identical)."""

from __future__ import annotations

import csv
import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fcbridge.config import AtmosphereConfig, ConfigError, load_config
from fcbridge.summary import TIMING_COLUMNS
from sim import sweep
from sim.closed_loop import VARIANTS, fly
from sim.plants.jsbsim_aircraft import JsbsimAircraft
from sim.plants.jsbsim_config import TURBULENCE_LEVELS, JsbsimAircraftConfig
from sim.plants.jsbsim_plant import atmosphere_fields, jsbsim_aircraft_from_config
from sim.plants.jsbsim_properties import Props

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "sim" / "plants" / "jsbsim.toml"
DT = 0.01
KNOT_M_S = 1852.0 / 3600.0


def _hold_trim(ac: JsbsimAircraft, duration_s: float) -> np.ndarray:
    """Fly the trimmed command; rows (n_z, γ, airspeed, χ) per control period, the start included."""
    hold = ac.command
    rows = [ac.state()]
    for _ in range(int(round(duration_s / DT))):
        rows.append(ac.step(hold, DT))
    return np.array([(s.load_factor, s.flight_path_rad, s.airspeed_m_s, s.course_rad) for s in rows])


# ---- configuration (no JSBSim) ---------------------------------------------------------------------------------


def test_atmosphere_is_at_rest_by_default_so_the_plant_config_is_unchanged():
    assert load_config(SCENARIO).atmosphere == AtmosphereConfig()
    assert atmosphere_fields(AtmosphereConfig()) == {}
    # the severity of a switched-off model is not passed on either
    assert atmosphere_fields(AtmosphereConfig(severity="severe")) == {}


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("atmosphere.turbulence=dryden", "atmosphere.turbulence must be one of none, milspec, tustin"),
        ("atmosphere.severity=extreme", "atmosphere.severity must be one of light, moderate, severe"),
        ("atmosphere.windspeed_20ft_m_s=-1.0", "atmosphere.windspeed_20ft_m_s must be in [0, 40] m/s"),
        ("atmosphere.wind_north_m_s=nan", "atmosphere.wind_north_m_s must be finite"),
        ("atmosphere.wind_east_m_s=10.5", "a wind speed ≤ 10 m/s"),
        ("atmosphere.gusts=1", "atmosphere.gusts is not a known key"),
    ],
)
def test_atmosphere_keys_are_validated_with_their_dotted_path(override, message):
    with pytest.raises(ConfigError) as err:
        load_config(SCENARIO, [override])
    assert message in str(err.value)


def test_wind_of_ten_m_s_in_any_direction_is_accepted():
    a = load_config(SCENARIO, ["atmosphere.wind_north_m_s=-6.0", "atmosphere.wind_east_m_s=8.0"]).atmosphere
    assert (a.wind_north_m_s, a.wind_east_m_s) == (-6.0, 8.0)


def test_severity_levels_are_mil_f_8785c_as_jsbsim_tabulates_them():
    expect = {"light": (3, 15.0), "moderate": (4, 30.0), "severe": (6, 45.0)}
    for name, (index, knots) in expect.items():
        fields = atmosphere_fields(AtmosphereConfig(turbulence="tustin", severity=name))
        assert fields == {
            "turbulence": "tustin",
            "turbulence_severity": index,
            "turbulence_wind_20ft_m_s": pytest.approx(knots * KNOT_M_S),
        }
        assert TURBULENCE_LEVELS[name].severity == index
    # windspeed_20ft_m_s > 0 replaces the level's W20, the level's index stays
    fields = atmosphere_fields(AtmosphereConfig(turbulence="milspec", severity="light", windspeed_20ft_m_s=4.0))
    assert (fields["turbulence_severity"], fields["turbulence_wind_20ft_m_s"]) == (3, 4.0)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"turbulence": "milspec", "turbulence_severity": 0}, "jsbsim.turbulence_severity"),
        ({"turbulence": "none", "turbulence_severity": 3}, "jsbsim.turbulence_severity"),
        ({"turbulence": "milspec", "turbulence_severity": 3, "turbulence_wind_20ft_m_s": 0.0}, "wind_20ft"),
        ({"turbulence": "karman"}, "jsbsim.turbulence"),
        ({"wind_north_m_s": 12.6}, "jsbsim.wind_speed_m_s"),
    ],
)
def test_plant_config_refuses_turbulence_that_would_do_nothing_and_wind_beyond_half_the_airspeed(fields, message):
    with pytest.raises(ConfigError, match=message):
        JsbsimAircraftConfig(**fields)


# ---- the aircraft in JSBSim --------------------------------------------------------------------------------------


@pytest.mark.jsbsim
def test_wind_start_keeps_the_trim_in_the_air_mass_and_the_ground_track_at_course0():
    still = JsbsimAircraft(JsbsimAircraftConfig())
    windy = JsbsimAircraft(JsbsimAircraftConfig(wind_north_m_s=-3.0, wind_east_m_s=-7.0))
    s, w = still.state(), windy.state()
    # the same trim (n_z is read after the wind is imposed: equal to rounding)
    assert windy.trim.steady and windy.trim == dataclasses.replace(still.trim, load_factor=windy.trim.load_factor)
    assert windy.trim.load_factor == pytest.approx(still.trim.load_factor, abs=1e-9)
    assert (windy.get(Props.WIND_NORTH), windy.get(Props.WIND_EAST)) == pytest.approx((-3.0, -7.0), abs=1e-9)
    assert w.airspeed_m_s == pytest.approx(25.0, abs=1e-6)
    assert w.course_rad == pytest.approx(windy.config.course0_rad, abs=1e-8)  # χ is the ground track
    for prop in (Props.ALPHA, Props.BETA, Props.ROLL, Props.NZ):  # the same state relative to the air
        assert windy.get(prop) == pytest.approx(still.get(prop), abs=1e-6)
    # into a 7.6 m/s wind: ground speed ≠ airspeed, the nose turned by the wind-correction angle
    # asin(w × track / A) (A the horizontal airspeed), γ over ground steeper
    ground = math.hypot(w.v_north_m_s, w.v_east_m_s)
    chi0 = windy.config.course0_rad
    correction = math.asin((-3.0 * math.sin(chi0) + 7.0 * math.cos(chi0)) / (25.0 * math.cos(s.flight_path_rad)))
    assert ground < s.airspeed_m_s - 5.0
    assert w.yaw_rad - s.yaw_rad == pytest.approx(correction, abs=math.radians(0.05))
    assert w.flight_path_rad > s.flight_path_rad + math.radians(1.0)
    rows = _hold_trim(windy, 3.0)
    assert np.abs(rows[:, 2] - 25.0).max() < 0.2  # the throttle loop holds airspeed, not ground speed
    # still a trim: the inner loops' pitch-rate feed-forward takes γ over ground (what an autopilot measures),
    # which costs a 0.01 g transient at the start, gone within the 3 s (still air: 5e-4 g)
    assert np.abs(rows[:, 0] - rows[0, 0]).max() < 0.02 and abs(rows[-1, 0] - rows[0, 0]) < 2e-3


@pytest.mark.jsbsim
def test_wind_reset_returns_to_the_same_state_and_a_new_executive_to_the_same_bytes():
    cfg = JsbsimAircraftConfig(wind_north_m_s=4.0, wind_east_m_s=2.0)
    ac = JsbsimAircraft(cfg)
    first = _hold_trim(ac, 1.0)
    assert _hold_trim(JsbsimAircraft(cfg), 1.0).tobytes() == first.tobytes()
    ac.reset()  # a reset re-trims from the last state: the same to rounding (as in still air)
    assert np.allclose(_hold_trim(ac, 1.0), first, rtol=0.0, atol=1e-9)


@pytest.mark.jsbsim
@pytest.mark.parametrize("model", ["milspec", "tustin"])
def test_turbulence_is_seeded_reset_and_a_new_executive_repeat_it_and_another_seed_changes_it(model):
    cfg = JsbsimAircraftConfig(turbulence=model, turbulence_severity=4, turbulence_wind_20ft_m_s=15.4, seed=11)
    ac = JsbsimAircraft(cfg)
    first = _hold_trim(ac, 2.0)
    ac.reset()
    again = _hold_trim(ac, 2.0)
    fresh = _hold_trim(JsbsimAircraft(cfg), 2.0)
    other = _hold_trim(JsbsimAircraft(dataclasses.replace(cfg, seed=12)), 2.0)
    # one seed, one record, to the byte: a new aircraft, and a reset (which takes a fresh executive)
    assert fresh.tobytes() == first.tobytes() == again.tobytes()
    assert other.tobytes() != first.tobytes()
    assert first[0].tobytes() == other[0].tobytes()  # the seed changes the gusts, not the trimmed start
    # the gusts act: the turbulence velocity is non-zero and the load factor moves
    assert abs(ac.get(Props.TURB_DOWN)) > 0.0 and np.std(first[:, 0]) > 0.01


@pytest.mark.jsbsim
def test_turbulence_intensity_rises_with_severity():
    def spread(level: str | None) -> tuple[float, float]:
        fields = {} if level is None else atmosphere_fields(AtmosphereConfig(turbulence="milspec", severity=level))
        rows = _hold_trim(JsbsimAircraft(JsbsimAircraftConfig(seed=5, **fields)), 4.0)
        gamma_rate = np.diff(rows[:, 1]) / DT
        return float(np.std(rows[:, 0])), float(np.std(gamma_rate))

    calm, light, moderate, severe = (spread(x) for x in (None, "light", "moderate", "severe"))
    assert calm[0] < 1e-3 and calm[1] < 1e-3
    for a, b in ((calm, light), (light, moderate), (moderate, severe)):
        assert b[0] > 1.4 * a[0] and b[1] > 1.4 * a[1]  # n_z and γ̇ spread grow with each level


# ---- through the config: closed loop and sweep -------------------------------------------------------------------

_ROUGH = [
    "atmosphere.turbulence=milspec",
    "atmosphere.severity=moderate",
    "atmosphere.wind_north_m_s=-4.0",
    "atmosphere.wind_east_m_s=3.0",
]


@pytest.mark.jsbsim
def test_config_builds_the_plant_with_the_scenario_seed():
    config = load_config(SCENARIO, [*_ROUGH, "scenario.seed=4294967301"])
    c = jsbsim_aircraft_from_config(config).config
    assert (c.turbulence, c.turbulence_severity, c.seed) == ("milspec", 4, 4294967301 % 2**31)
    assert (c.wind_north_m_s, c.wind_east_m_s) == (-4.0, 3.0)


@pytest.mark.jsbsim
@pytest.mark.loopback
def test_offline_closed_loop_in_turbulence_is_reproducible_and_seed_dependent():
    variant = VARIANTS["sound_K+online_dK"]

    def record(seed: int) -> bytes:
        config = load_config(SCENARIO, [*_ROUGH, f"scenario.seed={seed}"])
        rec = fly(config, variant, plant="jsbsim", duration_s=2.0).record
        return rec.x.tobytes() + rec.u.tobytes() + rec.delta_k.tobytes()

    first = record(21)
    assert record(21) == first
    assert record(22) != first
    calm = fly(load_config(SCENARIO), variant, plant="jsbsim", duration_s=2.0).record
    assert calm.x.tobytes() + calm.u.tobytes() + calm.delta_k.tobytes() != first


def _sweep_file(tmp_path: Path) -> Path:
    text = f"""
[sweep]
base = "{SCENARIO.as_posix()}"
plant = "jsbsim"
seed = 9
samples = 2
variants = ["sound_K+online_dK"]

[set.scenario]
duration_s = 1.5

[set.atmosphere]
turbulence = "tustin"
severity = "severe"
wind_north_m_s = 3.0

[random.atmosphere]
wind_east_m_s = [-5.0, 5.0]
"""
    path = tmp_path / "rough.toml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.jsbsim
@pytest.mark.loopback
@pytest.mark.timeout(180)
def test_jsbsim_sweep_in_turbulence_and_wind_runs_and_dask_equals_local(tmp_path):
    spec = sweep.load_sweep(_sweep_file(tmp_path))
    local = sweep.run_sweep(spec, tmp_path / "local", executor="local", workers=2, progress=False)
    assert (local.total_runs, local.errors) == (2, 0)
    table = (local.out_dir / "results.csv").read_text(encoding="utf-8")
    assert "atmosphere.turbulence" in table.splitlines()[0] and "tustin" in table
    dask = sweep.run_sweep(spec, tmp_path / "dask", executor="dask", workers=2, progress=False)
    assert dask.errors == 0
    assert (dask.out_dir / "results.csv").read_bytes() == (local.out_dir / "results.csv").read_bytes()


@pytest.mark.jsbsim
def test_vehicle_plant_from_the_command_line_overrides_flies_the_turbulence():
    # `fcbridge --sim jsbsim --set ...` hands the same overrides to the vehicle, which builds its plant with
    # the registry's factory from the loaded config: the same path as here
    from sim.plants.registry import build_aircraft

    ac = build_aircraft("jsbsim", load_config(SCENARIO, _ROUGH))
    rows = _hold_trim(ac, 1.0)
    assert ac.config.turbulence == "milspec" and np.std(rows[:, 0]) > 0.005
    assert (ac.get(Props.WIND_NORTH), ac.get(Props.WIND_EAST)) == pytest.approx((-4.0, 3.0))


def _mavlink_record(out: Path, *overrides: str) -> list[list[str]]:
    """`fcbridge --sim jsbsim --set ...` for 3 simulated seconds in lockstep; record.csv without its timings."""
    sets = [a for o in (*_ROUGH, *overrides) for a in ("--set", o)]
    cmd = [sys.executable, "-m", "fcbridge.cli", "--sim", "jsbsim", *sets, "--duration", "3", "--out", str(out)]
    r = subprocess.run(
        [*cmd, "--companion-port", "0", "--gcs", "none", "--no-plot"], capture_output=True, text=True, timeout=150
    )
    assert r.returncode == 0, r.stdout + r.stderr
    with (out / "record.csv").open(newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    keep = [i for i, name in enumerate(rows[0]) if name not in TIMING_COLUMNS]
    return [[row[i] for i in keep] for row in rows]


@pytest.mark.jsbsim
@pytest.mark.loopback
@pytest.mark.timeout(400)
def test_mavlink_vehicle_flies_the_seeded_turbulence_from_command_line_overrides(tmp_path):
    first = _mavlink_record(tmp_path / "a", "scenario.seed=31")
    assert len(first) == 301  # header + 300 ticks
    assert _mavlink_record(tmp_path / "b", "scenario.seed=31") == first  # lockstep: one seed, one record
    # the jsbsim scenario adds no white noise: the seed reaches the flight only through the turbulence
    assert _mavlink_record(tmp_path / "c", "scenario.seed=32") != first
