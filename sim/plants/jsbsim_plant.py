"""The JSBSim plant's entry point: the factory registry.toml names, and the names of its modules in one import.

The plant lives in four modules: jsbsim_properties (the property catalogue), jsbsim_inner_loops (pure inner-loop
math), jsbsim_config (its value types and limits) and jsbsim_aircraft (the only one importing jsbsim).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from fcbridge.config import AtmosphereConfig, Config
from fcbridge.validation import need_in_range
from sim.plants.jsbsim_aircraft import JsbsimAircraft
from sim.plants.jsbsim_config import (
    JSBSIM_SCENARIO_BOUNDS,
    TURBULENCE_LEVELS,
    JsbsimAircraftConfig,
    TrimReport,
    jsbsim_rate_for,
)
from sim.plants.jsbsim_inner_loops import (
    JsbsimInnerLoopGains,
    LoopIntegrators,
    LoopMeasurement,
    PidGains,
    Surfaces,
    inner_loops,
    pid_step,
)
from sim.plants.jsbsim_properties import Property, Props

__all__ = [
    "Property",
    "Props",
    "PidGains",
    "pid_step",
    "JsbsimInnerLoopGains",
    "LoopMeasurement",
    "LoopIntegrators",
    "Surfaces",
    "inner_loops",
    "JsbsimAircraftConfig",
    "TrimReport",
    "JsbsimAircraft",
    "jsbsim_rate_for",
    "jsbsim_aircraft_from_config",
    "JSBSIM_SCENARIO_BOUNDS",
    "TURBULENCE_LEVELS",
    "atmosphere_fields",
]


def atmosphere_fields(atmosphere: AtmosphereConfig) -> dict[str, Any]:
    """The JsbsimAircraftConfig fields of [atmosphere]: none when it is at rest (the defaults then hold), else
    the model, the severity level's JSBSim index and W20 (windspeed_20ft_m_s > 0 replaces the level's) and the
    wind."""
    out: dict[str, Any] = {}
    if atmosphere.turbulence != "none":
        level = TURBULENCE_LEVELS[atmosphere.severity]
        out["turbulence"] = atmosphere.turbulence
        out["turbulence_severity"] = level.severity
        out["turbulence_wind_20ft_m_s"] = atmosphere.windspeed_20ft_m_s or level.wind_20ft_m_s
    if atmosphere.wind_north_m_s or atmosphere.wind_east_m_s:
        out["wind_north_m_s"] = atmosphere.wind_north_m_s
        out["wind_east_m_s"] = atmosphere.wind_east_m_s
    return out


def jsbsim_aircraft_from_config(config: Config, **overrides: Any) -> JsbsimAircraft:
    """The JSBSim aircraft for a scenario: χ₀, γ₀, φ₀, airspeed, seed and dt from [scenario], turbulence and
    wind from [atmosphere] (the turbulence generator is seeded from scenario.seed).

    The JSBSim rate defaults to the smallest whole multiple of the control rate ≥ 120 Hz (200 Hz for
    dt = 0.01 s). overrides are JsbsimAircraftConfig fields (e.g. aircraft="J3Cub", rate_hz=…).
    scenario.load_factor0 is not used: n_z at the start is whatever the trim gives (cos γ₀ / cos φ₀ in a
    steady climbing turn); scenario.disturbance_level is not used either: JSBSim supplies the dynamics.
    """
    s = config.scenario
    for key, bound in JSBSIM_SCENARIO_BOUNDS.items():
        need_in_range(key, getattr(s, key.split(".", 1)[1]), bound)
    kwargs: dict[str, Any] = {
        "airspeed_m_s": s.airspeed_m_s,
        "course0_rad": math.radians(s.course0_deg),
        "flight_path0_rad": math.radians(s.flight_path0_deg),
        "roll0_rad": math.radians(s.roll0_deg),
        "seed": s.seed % 2**31,
        "control_dt_s": s.dt_s,
        "rate_hz": jsbsim_rate_for(s.dt_s),
        **atmosphere_fields(config.atmosphere),
    }
    kwargs.update(overrides)
    names = {f.name for f in dataclasses.fields(JsbsimAircraftConfig)}
    unknown = set(kwargs) - names
    if unknown:
        raise ValueError(f"unknown JsbsimAircraftConfig field(s): {', '.join(sorted(unknown))}")
    return JsbsimAircraft(JsbsimAircraftConfig(**kwargs))
