"""The plant registry: each plant's factory (Config → SimAircraft) and default scenario, from registry.toml."""

from __future__ import annotations

import importlib
from pathlib import Path

from fcbridge.config import Config
from fcbridge.orchestrate.sim_entry import PlantInfo, read_plant_table
from sim.plants.aircraft import SimAircraft

__all__ = ["REGISTRY_FILE", "registry", "plant_names", "get_plant", "build_plant", "build_aircraft"]

REGISTRY_FILE = Path(__file__).with_name("registry.toml")


def registry() -> dict[str, PlantInfo]:
    """Every registered plant by name, in file order."""
    return read_plant_table(REGISTRY_FILE)


def plant_names() -> tuple[str, ...]:
    return tuple(registry())


def get_plant(name: str) -> PlantInfo:
    """One plant's entry; a ValueError names the known plants."""
    table = registry()
    if name not in table:
        raise ValueError(f"unknown plant {name!r} (known: {', '.join(table)})")
    return table[name]


def build_plant(name: str, config: Config) -> SimAircraft:
    """The named plant's bare aircraft for a scenario (what the simulated vehicle flies: its personality is
    the autopilot). Its module is imported only now, so a plant's heavy dependency (jsbsim) is loaded only
    when that plant flies."""
    module, _, function = get_plant(name).factory.partition(":")
    return getattr(importlib.import_module(module), function)(config)


def build_aircraft(name: str, config: Config) -> SimAircraft:
    """The named plant as the offline closed loop flies it: the bare plant behind config.actuation
    (sim.plants.actuation; "direct" is the bare plant itself)."""
    plant = build_plant(name, config)
    if config.actuation.mode == "direct":
        return plant  # and the daemon's modules behind the actuation stay unimported
    from sim.plants.actuation import with_actuation

    return with_actuation(plant, config)
