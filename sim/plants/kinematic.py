"""The paper's fixed-wing kinematic plant with a seeded uniform disturbance, integrated by RK4."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fcbridge.config import Config
from fcbridge.plant import FixedWingKinematic
from fcbridge.units import wrap_angle
from sim.plants.aircraft import AircraftState, AttitudeCommand

__all__ = ["KinematicAircraftConfig", "KinematicAircraft", "rk4_step", "aircraft_from_config"]

_HALF_PI = 0.5 * math.pi


def rk4_step(f, x: np.ndarray, dt_s: float) -> np.ndarray:
    """One classical Runge–Kutta step of ẋ = f(x) over dt_s (inputs held)."""
    k1 = f(x)
    k2 = f(x + 0.5 * dt_s * k1)
    k3 = f(x + 0.5 * dt_s * k2)
    k4 = f(x + dt_s * k3)
    return x + (dt_s / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _rk4_step_course_path(
    rates: Callable[[float, float], tuple[float, ...]], s: tuple[float, ...], dt_s: float
) -> tuple[float, ...]:
    """rk4_step of s = (χ, γ, north, east, down) on floats, where ṡ = rates(χ, γ) depends on χ and γ only.

    The same operations as rk4_step, element by element and in the same order; the stage values of the
    position, which no rate depends on, are not formed.
    """
    h = 0.5 * dt_s
    chi, gamma = s[0], s[1]
    k1 = rates(chi, gamma)
    k2 = rates(chi + h * k1[0], gamma + h * k1[1])
    k3 = rates(chi + h * k2[0], gamma + h * k2[1])
    k4 = rates(chi + dt_s * k3[0], gamma + dt_s * k3[1])
    w = dt_s / 6.0
    return tuple([si + w * (a + 2.0 * b + 2.0 * c + d) for si, a, b, c, d in zip(s, k1, k2, k3, k4)])


@dataclass(frozen=True, slots=True)
class KinematicAircraftConfig:
    """Initial condition and disturbance of the kinematic aircraft.

    The disturbance d ~ U(−L/2, L/2) per channel (rad/s) is drawn once per step and held
    over the step (zero-order hold), as the paper's "uniform white noise" needs a sample rate.
    """

    airspeed_m_s: float = 25.0
    course0_rad: float = math.pi / 3
    flight_path0_rad: float = math.pi / 4
    roll0_rad: float = math.pi / 3
    load_factor0: float = 1.0
    disturbance_level: float = 0.5
    seed: int = 12345
    altitude0_m: float = 100.0


class KinematicAircraft:
    """χ̇ = g tan φ / V + d_χ, γ̇ = g (n_z cos φ − cos γ)/V + d_γ; attitude follows the command.

    Roll and load factor are applied as commanded (the paper's u is the command, no inner-loop
    lag). Position integrates V (cos γ cos χ, cos γ sin χ, −sin γ). Zero sideslip and zero angle
    of attack are assumed for the reported attitude: pitch = γ, yaw = χ. The model's γ runs on past
    ±π/2 (a loop, the roll held relative to its plane); the state reports it as flown, χ and γ of the
    velocity (|γ| ≤ π/2) and the Euler angles of the same orientation, (φ + π, π − γ, χ + π) while inverted,
    as the MAVLink vehicle and the offline loop's record then need.
    """

    def __init__(self, config: KinematicAircraftConfig, rng: np.random.Generator | None = None) -> None:
        self._config = config
        self._model = FixedWingKinematic(airspeed_m_s=config.airspeed_m_s)
        self._rng_given = rng
        self.reset()

    @property
    def model(self) -> FixedWingKinematic:
        return self._model

    def reset(self) -> AircraftState:
        c = self._config
        self._rng = self._rng_given if self._rng_given is not None else np.random.default_rng(c.seed)
        self._t = 0.0
        # the state as Python floats (the float64 values an array would hold): scalar arithmetic on a
        # five-state RK4 is the same IEEE operations as numpy's, without an array per operation
        self._x = (float(c.course0_rad), float(c.flight_path0_rad))
        self._u = (float(c.roll0_rad), float(c.load_factor0))
        self._pos = (0.0, 0.0, float(-c.altitude0_m))
        self._rates = (0.0, 0.0, 0.0)
        self._last_disturbance = np.zeros(2)
        self._state = self._make_state()
        return self._state

    def state(self) -> AircraftState:
        return self._state

    @property
    def last_disturbance(self) -> np.ndarray:
        return self._last_disturbance.copy()

    def step(self, command: AttitudeCommand, dt_s: float) -> AircraftState:
        """Advance by dt_s with the command held; returns the new state.

        s = (χ, γ, north, east, down) takes one rk4_step of ṡ = (f(x, u) + d, V (cos γ cos χ, cos γ sin χ, −sin γ)),
        computed on floats with the operations of rk4_step and FixedWingKinematic.f in their order (the same
        doubles as the array form, which tests/test_kinematic_plant.py checks). u and d are held over the step,
        so f's u-only terms k tan φ and n_z cos φ are computed once, not in each of the five evaluations.
        """
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s}")
        phi, nz = float(command.roll_rad), float(command.load_factor)
        if not (math.isfinite(phi) and math.isfinite(nz)):
            raise ValueError("non-finite attitude command")
        half = 0.5 * self._config.disturbance_level
        d = self._rng.uniform(-half, half, size=2) if half > 0.0 else np.zeros(2)
        d_chi, d_gamma = d.tolist()
        V = self._config.airspeed_m_s
        model = self._model
        # f(x, u) = [k tan φ, k (n_z cos φ − cos γ)], with numpy's tan and cos as FixedWingKinematic.f has them
        k = model.gravity_m_s2 / model.airspeed_m_s
        chi_dot = float(k * np.tan(phi)) + d_chi  # independent of the state: the same in every stage
        nz_cos_phi = float(nz * np.cos(phi))

        def gamma_dot(gamma: float) -> float:
            return float(k * (nz_cos_phi - np.cos(gamma))) + d_gamma

        def rates(chi: float, gamma: float) -> tuple[float, ...]:
            # ṡ for s = (χ, γ, north, east, down)
            v_cg = V * math.cos(gamma)
            return (chi_dot, gamma_dot(gamma), v_cg * math.cos(chi), v_cg * math.sin(chi), -V * math.sin(gamma))

        s = _rk4_step_course_path(rates, self._x + self._pos, dt_s)
        roll_rate = (phi - self._u[0]) / dt_s
        self._rates = (roll_rate, gamma_dot(s[1]), chi_dot)
        self._x = s[:2]
        self._pos = s[2:]
        self._u = (phi, nz)
        self._t += dt_s
        self._last_disturbance = d
        self._state = self._make_state()
        return self._state

    def _make_state(self) -> AircraftState:
        V = self._config.airspeed_m_s
        chi, gamma = self._x
        cg = math.cos(gamma)
        vn, ve, vd = V * cg * math.cos(chi), V * cg * math.sin(chi), -V * math.sin(gamma)
        roll, pitch_rate = self._u[0], self._rates[1]
        if not -_HALF_PI <= gamma <= _HALF_PI:
            # past the vertical (the model's γ runs on through a loop): the same velocity and orientation as
            # AircraftState defines them, χ = atan2(v_E, v_N), |γ| ≤ π/2, and the Euler triple (φ + π, π − γ, χ + π)
            gamma_w = wrap_angle(gamma)
            if not -_HALF_PI <= gamma_w <= _HALF_PI:
                gamma_w = math.copysign(math.pi, gamma_w) - gamma_w
                chi, roll, pitch_rate = chi + math.pi, wrap_angle(roll + math.pi), -pitch_rate
            gamma = gamma_w
        wrapped = wrap_angle(chi)
        return AircraftState(
            time_s=self._t,
            roll_rad=roll,
            pitch_rad=gamma,
            yaw_rad=wrapped,
            roll_rate_rad_s=self._rates[0],
            pitch_rate_rad_s=pitch_rate,
            yaw_rate_rad_s=self._rates[2],
            north_m=self._pos[0],
            east_m=self._pos[1],
            down_m=self._pos[2],
            v_north_m_s=vn,
            v_east_m_s=ve,
            v_down_m_s=vd,
            airspeed_m_s=V,
            load_factor=self._u[1],
            course_rad=wrapped,
            flight_path_rad=gamma,
        )


def aircraft_from_config(config: Config) -> KinematicAircraft:
    """The kinematic aircraft for a scenario: airspeed, χ₀, γ₀, φ₀, n_z0, disturbance level and seed."""
    s = config.scenario
    return KinematicAircraft(
        KinematicAircraftConfig(
            airspeed_m_s=s.airspeed_m_s,
            course0_rad=math.radians(s.course0_deg),
            flight_path0_rad=math.radians(s.flight_path0_deg),
            roll0_rad=math.radians(s.roll0_deg),
            load_factor0=s.load_factor0,
            disturbance_level=s.disturbance_level,
            seed=s.seed,
        )
    )
