"""Autopilot actuation as a plant option: the controller's (φ_cmd, n_cmd) flown through an autopilot's attitude loops.

"direct" is the paper's u: the plant gets (φ_cmd, n_cmd) as commanded. "ardupilot" flies the chain the
loopback flies with ``fcbridge sim --autopilot ardupilot`` and ``fcbridge daemon --autopilot ardupilot``,
without the wire in between, once per control period dt:

    θ_cmd = PitchLoop.step(n_cmd, φ, θ, γ, dt)                 (the daemon's outer loop, [autopilot])
    φ_t   = clip(φ_cmd, ±roll_max)                             (the daemon's roll clip)
    θ_t   = clip(θ_cmd, PTCH_LIM_MIN, PTCH_LIM_MAX)            (the vehicle's pitch clip)
    θ_d   = θ_t delayed by round(actuation.pitch_delay_s / dt) control periods      (transport delay)
    θ_e   = θ + clip(θ_d − θ, ±τ·θ̇_max)                      (PTCH_RATE_MAX: |θ̇| ≤ θ̇_max, 0 = none)
    n_z   = clip(load_factor_for_pitch(θ_e, θ, γ, φ_t, V, τ), NZ_LIM_MIN, NZ_LIM_MAX)
                                                               (ArduPlane's pitch attitude loop, θ̇ = (θ_e − θ)/τ)

with φ, θ, γ, V the plant's state at the step's start (what the daemon measures and what the vehicle's
physics step reads), τ = actuation.pitch_time_constant_s; the plant then flies (φ_t, n_z) over dt. The
daemon's outer loop assumes its own τ (autopilot.pitch_time_constant_s): a study that draws τ, the delay and
the rate limit per case measures the daemon against an autopilot that is not its design model. The
PitchLoop starts bumpless at the state after reset (θ_cmd = θ), as the daemon does at engagement, and
its pitch clip is narrowed to the vehicle's PTCH_LIM_* as the daemon does once it has read them.

What is not modelled, as the ardupilot personality does not model it either: a roll attitude loop
(RLL2SRV_TCONST: the kinematic plant banks at once, JSBSim's own inner loop tracks φ_t), TECS and
throttle (the plant holds its airspeed), the 3 s forced-angle timeout and its loiter fallback (the offline
loop never stops sending). Not modelled of the wire: telemetry sampling (the daemon sees 25 Hz streams,
stamped apart, and predicts between them), the float32 quaternion and the integer-ms clocks. Against the
real-time loopback, started from its state at engagement (tools/actuation_equivalence.py, docs/design.md §9):
ITAE within 2–3 % on the kinematic plant without disturbance, trajectories within 1.5° (rms 0.3°).
"""

from __future__ import annotations

import math
from collections import deque

from fcbridge.config import Config
from fcbridge.daemon.profiles.ardupilot import pitch_loop_config as profile_pitch_loop_config
from fcbridge.daemon.profiles.base import autopilot_settings
from fcbridge.daemon.profiles.pitch_loop import (
    FIRST_ORDER_FLIGHT_PATH_GAIN,
    FIRST_ORDER_LEAD_S,
    PitchLoop,
    PitchLoopConfig,
)
from sim.plants.aircraft import AircraftState, AttitudeCommand, SimAircraft
from sim.vehicle.config import VehicleConfig
from sim.vehicle.pitch_loop import load_factor_for_pitch

__all__ = ["ArduPilotActuation", "ardupilot_vehicle_config", "pitch_loop_config", "with_actuation"]


def pitch_loop_config(config: Config) -> PitchLoopConfig:
    """The daemon's n_z → θ loop settings from [autopilot], built as the ardupilot profile builds them, with the
    design for the first-order pitch loop flown here where [autopilot] leaves k_γ / τ_p unset."""
    return profile_pitch_loop_config(autopilot_settings(config), FIRST_ORDER_FLIGHT_PATH_GAIN, FIRST_ORDER_LEAD_S)


def ardupilot_vehicle_config(config: Config) -> VehicleConfig:
    """The simulated ArduPlane's settings for this scenario, as ``fcbridge sim --autopilot ardupilot`` sets them:
    the [limits] as ROLL_LIMIT_DEG / NZ_LIM_*, actuation.pitch_time_constant_s as PTCH2SRV_TCONST, and the
    vehicle's own PTCH_LIM_* defaults."""
    return VehicleConfig(
        gcs_url=None,
        autopilot="ardupilot",
        roll_limit_deg=config.limits.roll_max_deg,
        load_factor_min=config.limits.load_factor_min,
        load_factor_max=config.limits.load_factor_max,
        pitch_time_constant_s=config.actuation.pitch_time_constant_s,
    )


class ArduPilotActuation:
    """A SimAircraft that flies its inner plant through the daemon's pitch loop and ArduPlane's (module docstring).

    ``pitch_target_rad`` and ``load_factor_target`` are the last step's θ_t and n_z (after the clips).
    """

    def __init__(self, inner: SimAircraft, config: Config) -> None:
        vc = ardupilot_vehicle_config(config)
        self._inner = inner
        self._loop_config = pitch_loop_config(config)
        self._airspeed_m_s = config.scenario.airspeed_m_s  # the daemon's model V, the one K was designed for
        # the daemon clips roll to [limits] and to the autopilot's ROLL_LIMIT_DEG; the vehicle clips again
        self._roll_max_rad = math.radians(min(config.limits.roll_max_deg, vc.roll_limit_deg))
        self._pitch_min_rad = math.radians(vc.pitch_limit_min_deg)
        self._pitch_max_rad = math.radians(vc.pitch_limit_max_deg)
        self._nz_min, self._nz_max = vc.load_factor_min, vc.load_factor_max
        self.time_constant_s = vc.pitch_time_constant_s
        self._delay_s = config.actuation.pitch_delay_s
        self._rate_max_rad_s = math.radians(config.actuation.pitch_rate_max_deg_s)
        self._delayed: deque[float] = deque()
        self._loop = self._new_loop(inner.state())
        self.pitch_target_rad = inner.state().pitch_rad
        self.load_factor_target = inner.state().load_factor

    @property
    def inner(self) -> SimAircraft:
        return self._inner

    def _new_loop(self, state: AircraftState) -> PitchLoop:
        loop = PitchLoop(self._loop_config, airspeed_m_s=self._airspeed_m_s)
        loop.set_pitch_limits(self._pitch_min_rad, self._pitch_max_rad)
        loop.reset(state.pitch_rad, state.flight_path_rad)  # engagement: bumpless
        return loop

    def reset(self) -> AircraftState:
        state = self._inner.reset()
        self._loop = self._new_loop(state)
        self._delayed.clear()
        self.pitch_target_rad, self.load_factor_target = state.pitch_rad, state.load_factor
        return state

    def state(self) -> AircraftState:
        return self._inner.state()

    def step(self, command: AttitudeCommand, dt_s: float) -> AircraftState:
        """One control period: (φ_cmd, n_cmd) → (φ_t, θ_t) → (φ_t, n_z) → the inner plant over dt_s."""
        s = self._inner.state()
        roll = min(max(command.roll_rad, -self._roll_max_rad), self._roll_max_rad)
        theta = self._loop.step(command.load_factor, s.roll_rad, s.pitch_rad, s.flight_path_rad, dt_s)
        theta = min(max(theta, self._pitch_min_rad), self._pitch_max_rad)
        acted = self._acted_target(theta, s.pitch_rad, dt_s)
        nz = load_factor_for_pitch(acted, s.pitch_rad, s.flight_path_rad, roll, s.airspeed_m_s, self.time_constant_s)
        nz = min(max(nz, self._nz_min), self._nz_max)
        self.pitch_target_rad, self.load_factor_target = theta, nz
        return self._inner.step(AttitudeCommand(roll, nz, command.airspeed_m_s), dt_s)

    def _acted_target(self, theta_t: float, theta: float, dt_s: float) -> float:
        """θ_e: the target delayed by round(delay / dt) periods (the start pitch until then), then held to
        |θ_e − θ| ≤ τ·θ̇_max. With neither set it is θ_t itself."""
        steps = int(round(self._delay_s / dt_s)) if self._delay_s > 0 else 0
        if steps:
            if not self._delayed:
                self._delayed.extend([self.pitch_target_rad] * steps)
            self._delayed.append(theta_t)
            theta_t = self._delayed.popleft()
        if self._rate_max_rad_s > 0:
            step = self.time_constant_s * self._rate_max_rad_s
            theta_t = theta + min(max(theta_t - theta, -step), step)
        return theta_t


def with_actuation(aircraft: SimAircraft, config: Config) -> SimAircraft:
    """The plant as actuation.mode flies it: "direct" is the plant itself (nothing in between)."""
    if config.actuation.mode == "direct":
        return aircraft
    return ArduPilotActuation(aircraft, config)
