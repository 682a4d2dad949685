"""The JSBSim plant's roll, load-factor, sideslip and airspeed inner loops: pure math, no jsbsim import."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from fcbridge.units import wrap_angle
from fcbridge.validation import is_number
from sim.plants.aircraft import AttitudeCommand
from sim.plants.jsbsim_properties import GRAVITY_M_S2

__all__ = [
    "all_finite",
    "PidGains",
    "pid_step",
    "JsbsimInnerLoopGains",
    "LoopMeasurement",
    "LoopIntegrators",
    "Surfaces",
    "inner_loops",
]


def all_finite(*values: Any) -> bool:
    """True when every value is a real number (numpy scalars included) and finite."""
    for v in values:
        # a float (every JSBSim reading, twice per physics step) needs no type checks
        if not (math.isfinite(v) if type(v) is float else is_number(v) and math.isfinite(float(v))):
            return False
    return True


@dataclass(frozen=True, slots=True)
class PidGains:
    """u = clip(I + kp e − kd ẏ, u_min, u_max) with İ = ki e (derivative on the measurement ẏ: no kick).

    i_zone: the integral only runs while |e| ≤ i_zone, so a large step is flown on kp/kd and the
    integral is left to remove the small steady error (it would otherwise wind up during the rise).
    """

    kp: float
    ki: float
    kd: float
    u_min: float
    u_max: float
    i_zone: float = math.inf

    def __post_init__(self) -> None:
        if not (all_finite(self.kp, self.ki, self.kd) and self.kp >= 0 and self.ki >= 0 and self.kd >= 0):
            raise ValueError(f"PID gains must be finite and ≥ 0, got kp={self.kp}, ki={self.ki}, kd={self.kd}")
        if not (all_finite(self.u_min, self.u_max) and self.u_min < self.u_max):
            raise ValueError(f"PID limits must be finite with u_min < u_max, got [{self.u_min}, {self.u_max}]")
        if not (isinstance(self.i_zone, (int, float)) and self.i_zone > 0):
            raise ValueError(f"PID i_zone must be > 0 (inf: always integrate), got {self.i_zone}")


def pid_step(gains: PidGains, integral: float, error: float, rate: float, dt_s: float) -> tuple[float, float]:
    """One PID sample: returns (u, integral′).

    u = clip(I + kp e − kd ẏ, u_min, u_max). Anti-windup by conditional integration: I ← I + ki e dt only
    when |e| ≤ i_zone and the unclipped output is inside the limits or e pulls it back inside; I is also
    kept within the limits, so a long saturation never leaves a stored integral to unwind. I is in output
    units, so it starts at the trim value (bumpless start).
    """
    u_raw = integral + gains.kp * error - gains.kd * rate
    pushing_out = (u_raw >= gains.u_max and error > 0.0) or (u_raw <= gains.u_min and error < 0.0)
    if not pushing_out and abs(error) <= gains.i_zone:
        integral = min(max(integral + gains.ki * error * dt_s, gains.u_min), gains.u_max)
    return min(max(u_raw, gains.u_min), gains.u_max), integral


@dataclass(frozen=True, slots=True)
class JsbsimInnerLoopGains:
    """The four inner loops, each a PidGains in the loop's own signal units (see JsbsimAircraft).

    roll: e = φ_c − φ (rad), ẏ = φ̇ (rad/s) → aileron (norm).
    load_factor: e = n_c − n_z (g), ẏ = q − q_c (rad/s) → "pull" = −elevator (norm).
    yaw: e = β (rad), ẏ = r − r_turn (rad/s) → −rudder (norm): nose-right yaw against sideslip, damped about
    the coordinated turn rate r_turn = g sin φ cos θ / V.
    airspeed: e = V_c − V (m/s), ẏ = 0 → throttle (0…1).
    aileron_to_rudder: nose-right yaw command per unit aileron (interconnect against adverse yaw).

    Tuned on J3Cub at 25 m/s by step responses (checked 22–35 m/s). Measured at 25 m/s, 200 Hz:
    roll 0 → 30° rise (10–90 %) 0.53 s, overshoot 2.9 %, within ±2° after 0.71 s, |β| ≤ 2.4°;
    n_z 1 → 1.3 rise 0.28 s, overshoot 5 %, within ±0.03 g after 0.35 s; airspeed within 0.4 m/s
    through a 30° turn entry, 25 → 28 m/s within ±0.3 m/s after 4 s (thrust-limited rise 2.9 s).
    The roll integral runs only within 3° of the target: during a large step it would wind the wrong
    way and leave a slow 1–2° overbank (measured with a plain PI).
    """

    roll: PidGains = PidGains(kp=4.0, ki=3.0, kd=0.2, u_min=-1.0, u_max=1.0, i_zone=math.radians(3.0))
    load_factor: PidGains = PidGains(kp=1.0, ki=8.0, kd=0.3, u_min=-1.0, u_max=1.0)
    yaw: PidGains = PidGains(kp=2.0, ki=0.5, kd=1.0, u_min=-1.0, u_max=1.0)
    airspeed: PidGains = PidGains(kp=0.5, ki=0.1, kd=0.0, u_min=0.0, u_max=1.0)
    aileron_to_rudder: float = 0.5


@dataclass(frozen=True, slots=True)
class LoopMeasurement:
    """What the inner loops read before each JSBSim step (SI, body rates, sideslip wind-from-the-right +)."""

    roll_rad: float
    pitch_rad: float
    flight_path_rad: float
    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    yaw_rate_rad_s: float
    sideslip_rad: float
    load_factor: float
    airspeed_m_s: float


@dataclass(frozen=True, slots=True)
class LoopIntegrators:
    """The loops' integral terms in output units: aileron, pull (−elevator), nose-right yaw (−rudder), throttle."""

    roll: float
    load_factor: float
    yaw: float
    airspeed: float


@dataclass(frozen=True, slots=True)
class Surfaces:
    """Normalised JSBSim commands: aileron (+ rolls right), elevator (+ nose down), rudder (+ nose left),
    throttle (0…1)."""

    aileron: float
    elevator: float
    rudder: float
    throttle: float


def inner_loops(
    gains: JsbsimInnerLoopGains,
    integrators: LoopIntegrators,
    command: AttitudeCommand,
    m: LoopMeasurement,
    dt_s: float,
    gravity_m_s2: float = GRAVITY_M_S2,
) -> tuple[Surfaces, LoopIntegrators]:
    """One sample of the four loops (see JsbsimInnerLoopGains for each loop's error and rate).

    The damping terms act on rates relative to the manoeuvre being flown, so that a steady climbing turn
    needs no error to hold (plain p, q, r dampers would each fight it):

        φ̇ = p + (q sin φ + r cos φ) tan θ                  (Euler roll rate: 0 in a steady turn)
        q_c = g (n_c − cos γ cos φ) / V                     (body pitch rate of n_c, zero α and β; docs/design.md §6)
        r_turn = g sin φ cos θ / V                         (body yaw rate of a coordinated turn)

    The aileron–rudder interconnect adds aileron_to_rudder × aileron to the nose-right yaw command
    against the adverse yaw of a roll entry.
    """
    v = max(m.airspeed_m_s, 1.0)  # guards the divisions only; the loops never see a speed this low in flight
    sin_phi, cos_phi = math.sin(m.roll_rad), math.cos(m.roll_rad)
    roll_rate = m.roll_rate_rad_s + (m.pitch_rate_rad_s * sin_phi + m.yaw_rate_rad_s * cos_phi) * math.tan(m.pitch_rad)
    aileron, i_roll = pid_step(gains.roll, integrators.roll, wrap_angle(command.roll_rad - m.roll_rad), roll_rate, dt_s)
    q_c = gravity_m_s2 * (command.load_factor - math.cos(m.flight_path_rad) * cos_phi) / v
    pull, i_nz = pid_step(
        gains.load_factor, integrators.load_factor, command.load_factor - m.load_factor, m.pitch_rate_rad_s - q_c, dt_s
    )
    r_turn = gravity_m_s2 * sin_phi * math.cos(m.pitch_rad) / v
    yaw, i_yaw = pid_step(gains.yaw, integrators.yaw, m.sideslip_rad, m.yaw_rate_rad_s - r_turn, dt_s)
    yaw = min(max(yaw + gains.aileron_to_rudder * aileron, gains.yaw.u_min), gains.yaw.u_max)
    throttle, i_speed = pid_step(gains.airspeed, integrators.airspeed, command.airspeed_m_s - m.airspeed_m_s, 0.0, dt_s)
    return Surfaces(aileron, -pull, -yaw, throttle), LoopIntegrators(i_roll, i_nz, i_yaw, i_speed)
