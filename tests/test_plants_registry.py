"""sim.plants.registry: every registered plant builds its aircraft from its own default scenario, jsbsim loads lazily,
and fcbridge's view of the table (through its sim entry point) is the registry."""

import math
import subprocess
import sys

import pytest

from fcbridge.config import load_config
from fcbridge.orchestrate import sim_entry
from sim.plants.aircraft import AircraftState
from sim.plants.registry import REGISTRY_FILE, build_aircraft, get_plant, plant_names, registry


def test_registry_names_kinematic_and_jsbsim_with_their_scenarios():
    table = registry()
    assert list(table) == ["kinematic", "jsbsim"]
    # kinematic flies the embedded default (no file needed after a plain install); jsbsim its own scenario
    assert table["kinematic"].scenario is None and table["jsbsim"].scenario.name == "jsbsim.toml"
    assert all(p.scenario.is_file() for p in table.values() if p.scenario is not None)


def test_every_scenario_the_registry_names_ships_as_package_data():
    # a wheel holds the packages and their package data only: a scenario elsewhere (the repository's config/)
    # is missing after `pip install .`, and `fcbridge --sim jsbsim` could not start
    import fnmatch
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    globs = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["sim"]
    sim_dir = root / "sim"
    shipped = [REGISTRY_FILE.resolve()] + [p.scenario.resolve() for p in registry().values() if p.scenario]
    for path in shipped:
        assert path.is_relative_to(sim_dir), path
        assert any(fnmatch.fnmatch(path.relative_to(sim_dir).as_posix(), g) for g in globs), (path, globs)


def test_fcbridge_sees_the_same_plants_without_importing_sim():
    assert sim_entry.plants() == registry()
    assert sim_entry.plant_names() == plant_names()
    assert sim_entry.sim_package_dir().joinpath("plants", "registry.toml").resolve() == REGISTRY_FILE.resolve()
    for name in plant_names():
        assert sim_entry.default_scenario(name) == get_plant(name).scenario


def test_unknown_plant_names_the_known_ones():
    with pytest.raises(ValueError, match="known: kinematic, jsbsim"):
        get_plant("glider")
    with pytest.raises(ValueError, match="known: kinematic, jsbsim"):
        sim_entry.default_scenario("glider")


def test_a_malformed_row_is_rejected_with_its_name(tmp_path):
    bad = tmp_path / "sim" / "plants" / "registry.toml"
    bad.parent.mkdir(parents=True)
    bad.write_text('glider = { factory = "no_colon_here", scenario = "config/paper.toml" }\n')
    with pytest.raises(ValueError, match="glider must be"):
        sim_entry.read_plant_table(bad)


@pytest.mark.jsbsim
@pytest.mark.parametrize("name", ["kinematic", "jsbsim"])
def test_each_plant_starts_at_its_own_scenario(name):
    scenario = get_plant(name).scenario
    config = load_config(None if scenario is None else str(scenario))
    s0 = build_aircraft(name, config).reset()
    assert isinstance(s0, AircraftState)
    assert s0.flight_path_rad == pytest.approx(math.radians(config.scenario.flight_path0_deg), abs=0.02)


@pytest.mark.loopback
def test_building_the_kinematic_plant_does_not_import_jsbsim():
    code = (
        "import sys; from fcbridge.config import load_config; from sim.plants.registry import build_aircraft; "
        "build_aircraft('kinematic', load_config(None)); print('jsbsim' in sys.modules)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "False", r.stderr
