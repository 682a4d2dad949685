"""The one named place where fcbridge reaches the sim package at run time: the sim modules it launches and the plant table it reads."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "SERVE",
    "SWEEP",
    "RUN_OFFLINE",
    "SIM_MODULES",
    "PlantInfo",
    "module_argv",
    "call_module",
    "sim_package_dir",
    "read_plant_table",
    "plants",
    "plant_names",
    "default_scenario",
]

# the sim modules fcbridge starts as child processes (`python -m NAME`); fcbridge never imports them
SERVE = "sim.serve"
SWEEP = "sim.sweep"
RUN_OFFLINE = "sim.run_offline"
SIM_MODULES = (SERVE, SWEEP, RUN_OFFLINE)
_PLANT_TABLE = ("plants", "registry.toml")  # inside the sim package


@dataclass(frozen=True, slots=True)
class PlantInfo:
    """One row of sim/plants/registry.toml. factory : "module:function" (Config → SimAircraft);
    scenario : the plant's default scenario TOML, an absolute path, or None for the embedded default
    (fcbridge.config's dataclass defaults, the paper scenario: no file needed)."""

    name: str
    factory: str
    scenario: Path | None


def module_argv(module: str, *args: str) -> list[str]:
    """argv of `python -m module args...` with this interpreter; module must be one of SIM_MODULES."""
    if module not in SIM_MODULES:
        raise ValueError(f"{module!r} is not a sim entry point (known: {', '.join(SIM_MODULES)})")
    return [sys.executable, "-m", module, *args]


def call_module(module: str, *args: str) -> int:
    """Run `python -m module args...` in the foreground and return its exit status (130 on Ctrl-C)."""
    try:
        return subprocess.call(module_argv(module, *args))
    except KeyboardInterrupt:
        return 130


def sim_package_dir() -> Path:
    """The folder of the sim package, found on sys.path without importing it."""
    spec = importlib.util.find_spec("sim")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("the sim package is not importable (is fcbridge installed from its repository?)")
    return Path(next(iter(spec.submodule_search_locations)))


def read_plant_table(path: Path) -> dict[str, PlantInfo]:
    """The plant table in file order; scenario paths are resolved against the table's own folder (package data
    of sim, so that an installed wheel has them too)."""
    doc = tomllib.loads(path.read_text(encoding="utf-8"))
    root = path.resolve().parent
    out: dict[str, PlantInfo] = {}
    for name, row in doc.items():
        if not (
            isinstance(row, dict)
            and isinstance(row.get("factory"), str)
            and ":" in row["factory"]
            and isinstance(row.get("scenario"), str)
        ):
            raise ValueError(
                f'{path}: {name} must be {{ factory = "module:function", scenario = "path" }}, got {row!r}'
            )
        out[name] = PlantInfo(
            name=name, factory=row["factory"], scenario=root / row["scenario"] if row["scenario"] else None
        )
    return out


def plants() -> dict[str, PlantInfo]:
    """sim's plant registry, read from its table (fcbridge's CLI choices and default scenarios)."""
    return read_plant_table(sim_package_dir().joinpath(*_PLANT_TABLE))


def plant_names() -> tuple[str, ...]:
    return tuple(plants())


def default_scenario(plant: str) -> Path | None:
    """The scenario a plant flies when no --config is given (None: the embedded default)."""
    table = plants()
    if plant not in table:
        raise ValueError(f"unknown plant {plant!r} (known: {', '.join(table)})")
    return table[plant].scenario
