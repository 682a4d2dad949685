"""The JSBSim plant's value types: its configuration, the scenario limits it accepts, and the report of its trim."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from fcbridge.validation import (
    Bound,
    ConfigError,
    bound_of,
    need,
    need_choice,
    need_finite,
    need_in_range,
    need_int,
)
from sim.plants.jsbsim_inner_loops import JsbsimInnerLoopGains

__all__ = [
    "DEFAULT_JSBSIM_RATE_HZ",
    "JsbsimAircraftConfig",
    "jsbsim_rate_for",
    "TrimReport",
    "JSBSIM_SCENARIO_BOUNDS",
    "TURBULENCE_MODELS",
    "TurbulenceLevel",
    "TURBULENCE_LEVELS",
]

DEFAULT_JSBSIM_RATE_HZ = 120.0  # JSBSim's own default integration rate
# What the airframe can be started at, narrower than the config's bounds. JSBSim's trims (turn, then the
# wings-level fallback) found no trim for J3Cub at 25 m/s from φ₀ = 74° (72° trims): 70° keeps a margin.
_FLIGHT_PATH0_DEG = Bound(-45.0, 45.0, lo_open=True, hi_open=True, unit="deg", doc="initial flight-path angle")
_ROLL0_DEG = Bound(-70.0, 70.0, unit="deg", doc="initial bank the airframe can be trimmed at")
# the same limits in radians (math.radians is monotone, so a degree value inside maps inside)
_FLIGHT_PATH0_RAD = Bound(
    math.radians(_FLIGHT_PATH0_DEG.lo), math.radians(_FLIGHT_PATH0_DEG.hi), lo_open=True, hi_open=True, unit="rad"
)
_ROLL0_RAD = Bound(math.radians(_ROLL0_DEG.lo), math.radians(_ROLL0_DEG.hi), unit="rad")
# the inner loops' default airspeed clip, which must hold the scenario's airspeed (J3Cub clear of the stall)
_AIRSPEED_MIN_M_S, _AIRSPEED_MAX_M_S = 20.0, 40.0
_KNOT_M_S = 1852.0 / 3600.0

TURBULENCE_MODELS = ("none", "milspec", "tustin")


@dataclass(frozen=True, slots=True)
class TurbulenceLevel:
    """One MIL-F-8785C intensity as JSBSim takes it: its severity index and W20 (the wind at 20 ft)."""

    severity: int
    wind_20ft_m_s: float


#: atmosphere.severity → JSBSim (FGWinds' reference table, from figures 7 and 9 of MIL-F-8785C)
TURBULENCE_LEVELS: Mapping[str, TurbulenceLevel] = MappingProxyType(
    {
        "light": TurbulenceLevel(3, 15.0 * _KNOT_M_S),
        "moderate": TurbulenceLevel(4, 30.0 * _KNOT_M_S),
        "severe": TurbulenceLevel(6, 45.0 * _KNOT_M_S),
    }
)


@dataclass(frozen=True, slots=True)
class JsbsimAircraftConfig:
    """Airframe, initial condition, rates and inner-loop gains of the JSBSim plant (SI, radians).

    aircraft: a model shipped in the jsbsim wheel (under jsbsim.get_default_root_dir()/aircraft).
    course0/flight_path0/roll0: the initial χ, γ, φ; the aircraft is trimmed there (see JsbsimAircraft).
    altitude_m: initial height above the flat ground, whose elevation above sea level is ground_elevation_m;
    down_m is measured from the ground under the start point, so it starts at −altitude_m (as the kinematic
    plant's does). latitude/longitude: where JSBSim flies (default: the vehicle's default home, CMAC).
    rate_hz: JSBSim's integration rate; control_dt_s × rate_hz must be an integer (steps per control period).
    roll_limit_rad, load_factor_min/max, airspeed_min/max_m_s: what the inner loops accept (commands are
    clipped, as an autopilot's inner loops do); the defaults keep J3Cub at 25 m/s clear of the stall.
    turbulence: none | milspec | tustin (JSBSim's Dryden models, TURBULENCE_MODELS), its generator seeded
    from seed; turbulence_severity: JSBSim's severity index 1…7 (0 with none), the MIL-F-8785C probability-of-
    exceedance curve that sets the intensity above 2000 ft; turbulence_wind_20ft_m_s: W20, which sets it
    below 1000 ft (σ_w = 0.1 W20; 300 m is 984 ft, so here W20 alone sets the intensity).
    wind_north_m_s, wind_east_m_s: a steady wind (where the air moves to), |w| ≤ airspeed / 2; the aircraft is
    trimmed in the air mass and starts with its ground track at course0 (its heading turned into the wind).
    """

    aircraft: str = "J3Cub"
    airspeed_m_s: float = 25.0
    course0_rad: float = math.radians(60.0)
    flight_path0_rad: float = math.radians(4.0)
    roll0_rad: float = math.radians(30.0)
    altitude_m: float = 300.0
    ground_elevation_m: float = 0.0
    latitude_deg: float = -35.363261
    longitude_deg: float = 149.165230
    rate_hz: float = 200.0
    control_dt_s: float = 0.01
    gains: JsbsimInnerLoopGains = field(default_factory=JsbsimInnerLoopGains)
    roll_limit_rad: float = math.radians(60.0)
    load_factor_min: float = -0.5
    load_factor_max: float = 1.9
    airspeed_min_m_s: float = _AIRSPEED_MIN_M_S
    airspeed_max_m_s: float = _AIRSPEED_MAX_M_S
    turbulence: str = "none"
    turbulence_severity: int = 0
    turbulence_wind_20ft_m_s: float = 5.0
    wind_north_m_s: float = 0.0
    wind_east_m_s: float = 0.0
    seed: int = 12345

    def __post_init__(self) -> None:
        need(
            isinstance(self.aircraft, str) and bool(self.aircraft) and "/" not in self.aircraft,
            "jsbsim.aircraft",
            "the name of an aircraft in the jsbsim wheel",
            self.aircraft,
        )
        need_in_range("jsbsim.airspeed_m_s", self.airspeed_m_s, bound_of("scenario.airspeed_m_s"))
        need_finite("jsbsim.course0_rad", self.course0_rad)
        need_in_range("jsbsim.flight_path0_rad", self.flight_path0_rad, _FLIGHT_PATH0_RAD)
        need_in_range("jsbsim.roll0_rad", self.roll0_rad, _ROLL0_RAD)
        need_in_range("jsbsim.altitude_m", self.altitude_m, Bound(20.0, 10000.0, unit="m"))
        need_in_range("jsbsim.ground_elevation_m", self.ground_elevation_m, Bound(-400.0, 5000.0, unit="m"))
        need_in_range(
            "jsbsim.latitude_deg", self.latitude_deg, Bound(-89.0, 89.0, lo_open=True, hi_open=True, unit="deg")
        )
        need_in_range("jsbsim.longitude_deg", self.longitude_deg, Bound(-180.0, 180.0, unit="deg"))
        need_in_range("jsbsim.rate_hz", self.rate_hz, Bound(10.0, 2000.0, unit="Hz"))
        need_in_range("jsbsim.control_dt_s", self.control_dt_s, Bound(1e-4, 1.0, unit="s"))
        ratio = self.control_dt_s * self.rate_hz
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ConfigError(
                f"jsbsim.rate_hz × jsbsim.control_dt_s must be a whole number of JSBSim steps per control "
                f"period, got {self.rate_hz} Hz × {self.control_dt_s} s = {ratio:.6g} "
                f"(e.g. rate_hz = {jsbsim_rate_for(self.control_dt_s)} for this control period)"
            )
        need(isinstance(self.gains, JsbsimInnerLoopGains), "jsbsim.gains", "a JsbsimInnerLoopGains", self.gains)
        need_in_range(
            "jsbsim.roll_limit_rad", self.roll_limit_rad, Bound(0.0, math.radians(80), lo_open=True, unit="rad")
        )
        need_in_range("jsbsim.load_factor_min", self.load_factor_min, Bound(-3.0, 1.0, hi_open=True, unit="g"))
        need_in_range("jsbsim.load_factor_max", self.load_factor_max, Bound(1.0, 9.0, lo_open=True, unit="g"))
        need_in_range(
            "jsbsim.airspeed_min_m_s", self.airspeed_min_m_s, Bound(0.0, self.airspeed_m_s, lo_open=True, unit="m/s")
        )
        need_in_range("jsbsim.airspeed_max_m_s", self.airspeed_max_m_s, Bound(self.airspeed_m_s, math.inf, unit="m/s"))
        need_choice("jsbsim.turbulence", self.turbulence, TURBULENCE_MODELS)
        if self.turbulence == "none":
            need_int("jsbsim.turbulence_severity", self.turbulence_severity, Bound(0, 0, doc="turbulence is none"))
        else:  # JSBSim reads index 0 as "off": refuse a model that would silently do nothing
            need_int("jsbsim.turbulence_severity", self.turbulence_severity, Bound(1, 7))
        need_in_range(  # W20 = 0 is no turbulence below 1000 ft: refused with a model on, as severity 0 is
            "jsbsim.turbulence_wind_20ft_m_s",
            self.turbulence_wind_20ft_m_s,
            Bound(0.0, math.inf, lo_open=self.turbulence != "none", unit="m/s"),
        )
        need_finite("jsbsim.wind_north_m_s", self.wind_north_m_s)
        need_finite("jsbsim.wind_east_m_s", self.wind_east_m_s)
        need_in_range(  # the heading that puts the ground track on course0 exists only for |w| < V
            "jsbsim.wind_speed_m_s",
            math.hypot(self.wind_north_m_s, self.wind_east_m_s),
            Bound(0.0, 0.5 * self.airspeed_m_s, unit="m/s", doc="half the airspeed"),
        )
        need_int("jsbsim.seed", self.seed, Bound(0, 2**31, hi_open=True))

    @property
    def steps_per_control(self) -> int:
        return int(round(self.control_dt_s * self.rate_hz))

    @property
    def has_wind(self) -> bool:
        return self.wind_north_m_s != 0.0 or self.wind_east_m_s != 0.0


def jsbsim_rate_for(control_dt_s: float, minimum_hz: float = DEFAULT_JSBSIM_RATE_HZ) -> float:
    """The smallest JSBSim rate ≥ minimum_hz that is a whole multiple of the control rate 1/control_dt_s."""
    need_in_range("jsbsim.control_dt_s", control_dt_s, Bound(0.0, math.inf, lo_open=True, unit="s"))
    steps = max(1, math.ceil(minimum_hz * control_dt_s - 1e-9))
    return steps / control_dt_s


@dataclass(frozen=True, slots=True)
class TrimReport:
    """How the initial condition was trimmed.

    steady: JSBSim's trim converged at the requested (V, γ₀, φ₀); otherwise the controls of the fallback
    trim (γ = 0 at φ₀, or wings level) are held and γ₀ is imposed, a momentary (zoom-climb) start.
    mode: the JSBSim trim mode that converged (1 full, 5 turn), 0 if none.
    """

    steady: bool
    mode: int
    trimmed_flight_path_rad: float
    alpha_rad: float
    throttle: float
    elevator: float
    aileron: float
    rudder: float
    load_factor: float
    note: str


#: The scenario keys the JSBSim plant accepts in a narrower range than the config: checked first, so a refusal
#: names the key the user set (the vehicle exits 2 before READY) instead of a JsbsimAircraftConfig field.
JSBSIM_SCENARIO_BOUNDS: Mapping[str, Bound] = MappingProxyType(
    {
        "scenario.airspeed_m_s": Bound(
            _AIRSPEED_MIN_M_S, _AIRSPEED_MAX_M_S, unit="m/s", doc="inside the inner loops' airspeed clip"
        ),
        "scenario.flight_path0_deg": _FLIGHT_PATH0_DEG,
        "scenario.roll0_deg": _ROLL0_DEG,
    }
)
