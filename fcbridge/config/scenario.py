"""The [scenario] and [atmosphere] sections: the experiment flown, and JSBSim's air around it."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fcbridge.config.checks import check_bounds, is_plain_finite
from fcbridge.validation import need, need_choice, need_finite

__all__ = ["ScenarioConfig", "AtmosphereConfig"]


@dataclass(frozen=True, slots=True)
class ScenarioConfig:
    """The experiment: T, dt, seed, airspeed, initial state and input, references, disturbance.

    disturbance_level is the paper's L: d ~ U(−L/2, L/2) rad/s per channel, drawn every dt_s.
    """

    duration_s: float = 20.0
    dt_s: float = 0.01
    seed: int = 12345
    airspeed_m_s: float = 25.0
    course0_deg: float = 60.0
    flight_path0_deg: float = 45.0
    roll0_deg: float = 60.0
    load_factor0: float = 1.0
    course_ref_deg: float = 0.0
    flight_path_ref_deg: float = 0.0
    disturbance_level: float = 0.5

    def __post_init__(self) -> None:
        check_bounds(self, "scenario")
        ms = 1000.0 * self.dt_s
        # the vehicle's lockstep stamps each tick with MAVLink's time_boot_ms (whole milliseconds)
        need(abs(ms - round(ms)) < 1e-9, "scenario.dt_s", "a whole number of milliseconds", self.dt_s)

    @property
    def ticks(self) -> int:
        return int(round(self.duration_s / self.dt_s))

    @property
    def x0(self) -> np.ndarray:
        return np.radians([self.course0_deg, self.flight_path0_deg])

    @property
    def u0(self) -> np.ndarray:
        return np.array([math.radians(self.roll0_deg), self.load_factor0])

    @property
    def reference(self) -> np.ndarray:
        return np.radians([self.course_ref_deg, self.flight_path_ref_deg])


@dataclass(frozen=True, slots=True)
class AtmosphereConfig:
    """JSBSim's atmosphere: its own turbulence and a steady wind (the kinematic plant ignores this section).

    turbulence: none | milspec | tustin, JSBSim's two Dryden (MIL-F-8785C) models, seeded from scenario.seed;
    severity: light | moderate | severe (MIL-F-8785C's levels; the JSBSim plant maps them to its severity
    index and to W20, the wind at 20 ft that sets the intensity below 1000 ft); windspeed_20ft_m_s > 0
    overrides that W20 (0: the level's). wind_north_m_s, wind_east_m_s: where the air moves to (NED),
    at most 10 m/s together. With wind the controller's χ and γ are ground-track angles (from the NED
    velocity, as an autopilot's GPS gives them); the plant still holds airspeed.
    """

    turbulence: str = "none"
    severity: str = "moderate"
    windspeed_20ft_m_s: float = 0.0
    wind_north_m_s: float = 0.0
    wind_east_m_s: float = 0.0

    def __post_init__(self) -> None:
        need_choice("atmosphere.turbulence", self.turbulence, ("none", "milspec", "tustin"))
        need_choice("atmosphere.severity", self.severity, ("light", "moderate", "severe"))
        need(
            is_plain_finite(self.windspeed_20ft_m_s) and 0 <= self.windspeed_20ft_m_s <= 40,
            "atmosphere.windspeed_20ft_m_s",
            "in [0, 40] m/s (0: the severity's)",
            self.windspeed_20ft_m_s,
        )
        for name in ("wind_north_m_s", "wind_east_m_s"):
            need_finite(f"atmosphere.{name}", getattr(self, name))
        speed = math.hypot(self.wind_north_m_s, self.wind_east_m_s)
        need(speed <= 10.0, "atmosphere.wind_north_m_s/wind_east_m_s", "a wind speed ≤ 10 m/s", round(speed, 6))
