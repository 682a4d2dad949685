"""Trimming the JSBSim aircraft at the scenario state: JSBSim's trim with its fallbacks, wind and turbulence.

No jsbsim import: the trim works through a ``TrimExecutive``, the property binding that sim.plants.jsbsim_aircraft
(the only module importing jsbsim) provides.
"""

from __future__ import annotations

import math
from typing import Protocol

from fcbridge.units import wrap_angle
from sim.plants.jsbsim_config import JsbsimAircraftConfig, TrimReport
from sim.plants.jsbsim_properties import (
    TRIM_FULL,
    TRIM_TURN,
    TURB_MILSPEC,
    TURB_NONE,
    TURB_TUSTIN,
    Property,
    Props,
)

__all__ = ["JsbsimTrimmer", "TrimExecutive"]


class TrimExecutive(Protocol):
    """What trimming needs of a JSBSim executive: properties in SI, its IC runs and its trim."""

    def get(self, prop: Property) -> float:
        """A property's value in SI."""
        ...

    def set(self, prop: Property, si_value: float) -> None:
        """Write a property, given in SI."""
        ...

    def reset_to_initial_conditions(self) -> None:
        """JSBSim's reset_to_initial_conditions(0)."""
        ...

    def run_ic(self) -> None:
        """Apply the initial condition (JSBSim's run_ic)."""
        ...

    def simple_trim(self, mode: int, flight_path_rad: float, roll_rad: float) -> bool:
        """JSBSim's trim in mode; False if it did not converge (γ and φ only name the attempt in the log)."""
        ...


class JsbsimTrimmer:
    """Trims one executive at the configured state (V, γ₀, φ₀, χ₀), then sets its wind and turbulence.

    ``trim`` leaves the trimmed surfaces in the command channels the inner loops own and returns the TrimReport.
    """

    def __init__(self, config: JsbsimAircraftConfig, executive: TrimExecutive) -> None:
        self._config = config
        self._executive = executive

    def trim(self) -> TrimReport:
        """Trim at (V, γ₀, φ₀, χ₀) with JSBSim's trim, falling back to γ = 0 and then wings level.

        JSBSim's turn trim (mode 5) handles a banked, climbing or level start; a wings-level start uses the
        full trim (mode 1). When γ₀ (or φ₀) is beyond what the airframe can hold (J3Cub at 25 m/s climbs
        steadily at ≈ 5.5° wings level, ≈ 4.5° in a 30° bank, and cannot sustain the 2 g of a 60° level
        turn), the fallback's controls, α, β and rates are kept and γ₀, φ₀ imposed by a second IC: the start
        is then momentary, not steady. JSBSim's turn trim aligns heading with ground track and leaves a
        small sideslip (≈ 0.6° at 30° bank), which the yaw loop then coordinates away.
        """
        c = self._config
        if c.turbulence != "none":
            # a fresh executive's state (milspec at index 0: no turbulence, no random draws) for the trim,
            # which also clears the turbulent rates a previous flight left in FGWinds
            self._executive.set(Props.TURB_TYPE, TURB_MILSPEC)
            self._executive.set(Props.TURB_SEVERITY, 0.0)
        mode, gamma_trim, roll_trim, note = self._trim_with_fallbacks()
        steady = gamma_trim == c.flight_path0_rad and roll_trim == c.roll0_rad
        elevator, aileron, rudder, throttle, alpha = self._take_over_trims()
        if not steady:
            self._impose_initial_state(alpha)
        if c.has_wind:
            self._impose_wind()
        self._set_turbulence()
        return TrimReport(
            steady=steady,
            mode=mode,
            trimmed_flight_path_rad=gamma_trim,
            alpha_rad=alpha,
            throttle=throttle,
            elevator=elevator,
            aileron=aileron,
            rudder=rudder,
            load_factor=self._executive.get(Props.NZ),
            note=note,
        )

    def _set_ic(
        self,
        flight_path_rad: float,
        roll_rad: float,
        heading_rad: float,
        alpha_rad: float = 0.0,
        beta_rad: float = 0.0,
        rates_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        """Write every IC property we rely on, so nothing is left over from a previous reset or trim.

        The IC is in still air: a wind is added after the trim (_impose_wind)."""
        c = self._config
        if c.has_wind:
            self._executive.set(Props.IC_WIND_MAG, 0.0)  # JSBSim's IC keeps its wind through every setter below
        self._executive.set(Props.IC_TERRAIN, c.ground_elevation_m)
        self._executive.set(Props.IC_LAT, c.latitude_deg)
        self._executive.set(Props.IC_LON, c.longitude_deg)
        self._executive.set(Props.IC_H_SL, c.ground_elevation_m + c.altitude_m)
        self._executive.set(Props.IC_VT, c.airspeed_m_s)
        self._executive.set(Props.IC_ALPHA, alpha_rad)
        self._executive.set(Props.IC_BETA, beta_rad)
        self._executive.set(Props.IC_GAMMA, flight_path_rad)
        self._executive.set(Props.IC_PHI, roll_rad)
        self._executive.set(Props.IC_PSI, heading_rad)
        for prop, value in zip((Props.IC_P, Props.IC_Q, Props.IC_R), rates_rad_s):
            self._executive.set(prop, value)

    def _start_engines(self) -> None:
        # reset_to_initial_conditions zeroes engine state: start (and set the mixture) after every reset.
        self._executive.set(Props.MIXTURE_CMD, 1.0)
        self._executive.set(Props.MAGNETO, 3.0)
        self._executive.set(Props.SET_RUNNING, -1.0)

    def _try_trim(self, flight_path_rad: float, roll_rad: float) -> int:
        """Set the IC and run JSBSim's trim; returns the mode that converged or 0."""
        ex = self._executive
        ex.reset_to_initial_conditions()
        self._set_ic(flight_path_rad, roll_rad, self._config.course0_rad)
        for prop in (
            Props.AILERON_CMD,
            Props.ELEVATOR_CMD,
            Props.RUDDER_CMD,
            Props.PITCH_TRIM,
            Props.ROLL_TRIM,
            Props.YAW_TRIM,
        ):
            ex.set(prop, 0.0)
        ex.set(Props.THROTTLE_CMD, 0.6)
        ex.run_ic()
        self._start_engines()
        ex.run_ic()
        # full trim levels the wings, so a banked start needs the turn trim (level or climbing turn)
        mode = TRIM_TURN if abs(roll_rad) > math.radians(0.5) else TRIM_FULL
        return mode if ex.simple_trim(mode, flight_path_rad, roll_rad) else 0

    def _course(self) -> float:
        return math.atan2(self._executive.get(Props.V_EAST), self._executive.get(Props.V_NORTH))

    def _trim_with_fallbacks(self) -> tuple[int, float, float, str]:
        """Try the scenario state, then γ = 0 at φ₀, then wings level; returns (mode, γ_trim, φ_trim, note)."""
        c = self._config
        attempts = (
            (c.flight_path0_rad, c.roll0_rad, "steady trim at the scenario state"),
            (0.0, c.roll0_rad, "γ₀ not trimmable: the level-turn trim at φ₀ is held, γ₀ imposed (not steady)"),
            (0.0, 0.0, "γ₀/φ₀ not trimmable: the wings-level trim is held, γ₀ and φ₀ imposed (not steady)"),
        )
        mode, gamma_trim, roll_trim, note = 0, 0.0, 0.0, ""
        tried: set[tuple[float, float]] = set()
        for gamma_trim, roll_trim, note in attempts:  # noqa: B007 - the note of the attempt that held is reported below
            if (gamma_trim, roll_trim) in tried:
                continue
            tried.add((gamma_trim, roll_trim))
            mode = self._try_trim(gamma_trim, roll_trim)
            if mode:
                break
        if not mode:
            raise RuntimeError(f"JSBSim could not trim {c.aircraft} at {c.airspeed_m_s} m/s even in level flight")
        return mode, gamma_trim, roll_trim, note

    def _take_over_trims(self) -> tuple[float, float, float, float, float]:
        """Move the trims found by JSBSim into the command channels the inner loops own (same FCS sum);
        returns (elevator, aileron, rudder, throttle, α) at the trim."""
        elevator = self._executive.get(Props.ELEVATOR_CMD) + self._executive.get(Props.PITCH_TRIM)
        aileron = self._executive.get(Props.AILERON_CMD) + self._executive.get(Props.ROLL_TRIM)
        rudder = self._executive.get(Props.RUDDER_CMD) + self._executive.get(Props.YAW_TRIM)
        throttle = self._executive.get(Props.THROTTLE_CMD)
        alpha = self._executive.get(Props.ALPHA)
        for prop in (Props.PITCH_TRIM, Props.ROLL_TRIM, Props.YAW_TRIM):
            self._executive.set(prop, 0.0)
        self._executive.set(Props.ELEVATOR_CMD, elevator)
        self._executive.set(Props.AILERON_CMD, aileron)
        self._executive.set(Props.RUDDER_CMD, rudder)
        return elevator, aileron, rudder, throttle, alpha

    def _impose_initial_state(self, alpha_rad: float) -> None:
        """Impose γ₀, φ₀ on a fallback trim, keeping its α, β and rates (a momentary, not steady, start)."""
        c = self._config
        beta = self._executive.get(Props.BETA)
        rates = (self._executive.get(Props.P), self._executive.get(Props.Q), self._executive.get(Props.R))
        heading = c.course0_rad
        # the IC heading is the nose's; iterate so that the ground track starts at χ₀
        for _ in range(4):
            self._set_ic(c.flight_path0_rad, c.roll0_rad, heading, alpha_rad, beta, rates)
            self._executive.run_ic()
            err = wrap_angle(c.course0_rad - self._course())
            if abs(err) < 1e-9:
                break
            heading += err

    def _impose_wind(self) -> None:
        """Put the trimmed aircraft into the steady wind: the same state relative to the air (which a uniform
        wind leaves trimmed), the heading turned so that the ground track starts at χ₀.

        JSBSim's IC keeps the ground velocity when its wind is set, and keeps the wind when a ground velocity
        component is set; run_ic hands the IC's wind to the atmosphere. So the still-air IC is rebuilt from
        the trimmed state, the wind set, and the ground velocity moved by it (air = ground − wind). The air
        track that gives ground track χ₀ solves A sin(track − χ₀) = w_N sin χ₀ − w_E cos χ₀ (A: horizontal
        airspeed); a few fixed-point steps on the heading then remove what the small sideslip leaves.
        """
        c = self._config
        wn, we = c.wind_north_m_s, c.wind_east_m_s
        gamma, roll = self._executive.get(Props.GAMMA), self._executive.get(Props.ROLL)
        alpha, beta = self._executive.get(Props.ALPHA), self._executive.get(Props.BETA)
        rates = (self._executive.get(Props.P), self._executive.get(Props.Q), self._executive.get(Props.R))
        vn, ve = self._executive.get(Props.V_NORTH), self._executive.get(Props.V_EAST)  # still air: the air velocity
        offset = wrap_angle(math.atan2(ve, vn) - self._executive.get(Props.YAW))  # air track − heading (sideslip, turn)
        chi0 = c.course0_rad
        cross = wn * math.sin(chi0) - we * math.cos(chi0)
        heading = chi0 + math.asin(cross / math.hypot(vn, ve)) - offset
        for _ in range(6):
            self._set_ic(gamma, roll, heading, alpha, beta, rates)
            north, east = self._executive.get(Props.IC_V_NORTH), self._executive.get(Props.IC_V_EAST)
            self._executive.set(Props.IC_WIND_MAG, math.hypot(wn, we))
            self._executive.set(Props.IC_WIND_DIR, math.degrees(math.atan2(we, wn)))
            self._executive.set(Props.IC_V_NORTH, north + wn)
            self._executive.set(Props.IC_V_EAST, east + we)
            self._executive.run_ic()
            err = wrap_angle(chi0 - self._course())
            if abs(err) < 1e-9:
                break
            heading += err

    def _set_turbulence(self) -> None:
        """Switch the configured turbulence on, with a generator of its own seeded from the config's seed."""
        c = self._config
        if c.turbulence == "none":
            self._executive.set(Props.TURB_TYPE, TURB_NONE)
            return
        self._executive.set(Props.TURB_SEED, float(c.seed))
        self._executive.set(Props.TURB_WIND_20FT, c.turbulence_wind_20ft_m_s)
        self._executive.set(Props.TURB_SEVERITY, float(c.turbulence_severity))
        self._executive.set(Props.TURB_TYPE, TURB_MILSPEC if c.turbulence == "milspec" else TURB_TUSTIN)
