"""The autopilot's pitch attitude loop: a pitch-angle target becomes the load factor the plants fly."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from fcbridge.units import GRAVITY_M_S2

__all__ = [
    "ARDUPLANE_41_SITL",
    "PitchResponse",
    "PitchResponseModel",
    "load_factor_for_pitch",
    "load_factor_for_pitch_rate",
    "loiter_bank_rad",
]


@dataclass(frozen=True, slots=True)
class PitchResponseModel:
    """θ = gain e^{−delay s} / (τ s + 1) θ_target, |θ̇| ≤ rate_max: an autopilot's pitch attitude loop as identified."""

    gain: float
    delay_s: float
    time_constant_s: float
    rate_max_rad_s: float

    def __post_init__(self) -> None:
        for name in ("gain", "time_constant_s", "rate_max_rad_s"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"PitchResponseModel.{name} must be finite and > 0")
        if not (math.isfinite(self.delay_s) and self.delay_s >= 0):
            raise ValueError("PitchResponseModel.delay_s must be finite and ≥ 0")


#: ArduPlane 4.1 SITL (stock plane, 22 m/s, GUIDED pitch-target steps of ±5° and +10°, 25 Hz telemetry):
#: gain 0.81, delay 0.28 s (with the telemetry's age), τ 0.09 s, peak |θ̇| 27 °/s
ARDUPLANE_41_SITL = PitchResponseModel(gain=0.81, delay_s=0.28, time_constant_s=0.09, rate_max_rad_s=math.radians(27.0))


class PitchResponse:
    """The state of a PitchResponseModel: ``step(θ_target, dt)`` gives θ after dt (a delay line, then the lag).

    θ_d(t) = θ_target(t − delay),   θ̇ = clip((gain θ_d − θ)/τ, ±rate_max)

    ``push`` and ``rate_rad_s`` are the two halves of a step for a caller whose θ is an aircraft's
    (the delay line, then θ̇ at the measured θ); ``step`` integrates its own θ.
    """

    def __init__(self, model: PitchResponseModel, pitch_rad: float = 0.0) -> None:
        self.model = model
        self.pitch_rad = pitch_rad
        self._line: deque[tuple[float, float]] = deque()
        self._t = 0.0
        self.delayed_rad: float | None = None  # θ_d: None until the first target

    def push(self, pitch_target_rad: float, dt_s: float) -> float:
        """Advance the delay line by dt_s with θ_target entering it; θ_d after the step."""
        self._t += dt_s
        self._line.append((self._t, pitch_target_rad))
        if self.delayed_rad is None:
            self.delayed_rad = pitch_target_rad  # before the first target has aged: the first target
        while self._line and self._line[0][0] <= self._t - self.model.delay_s + 1e-9:
            self.delayed_rad = self._line.popleft()[1]
        return self.delayed_rad

    def rate_rad_s(self, pitch_rad: float) -> float:
        """θ̇ = clip((gain θ_d − θ)/τ, ±rate_max) at θ (0 before the first target)."""
        m = self.model
        if self.delayed_rad is None:
            return 0.0
        rate = (m.gain * self.delayed_rad - pitch_rad) / m.time_constant_s
        return min(max(rate, -m.rate_max_rad_s), m.rate_max_rad_s)

    def step(self, pitch_target_rad: float, dt_s: float) -> float:
        self.push(pitch_target_rad, dt_s)
        self.pitch_rad += dt_s * self.rate_rad_s(self.pitch_rad)
        return self.pitch_rad


def load_factor_for_pitch(
    pitch_target_rad: float,
    pitch_rad: float,
    flight_path_rad: float,
    roll_rad: float,
    airspeed_m_s: float,
    time_constant_s: float,
    gravity_m_s2: float = GRAVITY_M_S2,
) -> float:
    """n_z that makes the pitch follow θ̇ = (θ_c − θ)/τ, as ArduPlane's PTCH2SRV_TCONST loop (first order) does.

    With zero angle of attack change the flight path moves with the pitch, γ̇ = θ̇, and the plants'
    γ̇ = g (n_z cos φ − cos γ) / V gives

        n_z = (cos γ + V (θ_c − θ) / (g τ)) / cos φ.

    The kinematic plant has θ = γ; on JSBSim θ = γ + α, so the loop closes on the measured pitch and a
    slowly changing α is absorbed. |φ| < 90° (the roll limits are at most 85°). The caller clips n_z.
    """
    return (
        math.cos(flight_path_rad) + airspeed_m_s * (pitch_target_rad - pitch_rad) / (gravity_m_s2 * time_constant_s)
    ) / math.cos(roll_rad)


def load_factor_for_pitch_rate(
    pitch_rate_rad_s: float,
    flight_path_rad: float,
    roll_rad: float,
    airspeed_m_s: float,
    gravity_m_s2: float = GRAVITY_M_S2,
) -> float:
    """n_z that flies the pitch rate θ̇ with the flight path following it in the same instant (γ̇ = θ̇, the
    incidence held), as ArduPlane 4.1 SITL showed (θ − γ moved < 1° over a pitch step):

        n_z = (cos γ + V θ̇ / g) / cos φ.

    |φ| < 90°; the caller clips n_z."""
    return (math.cos(flight_path_rad) + airspeed_m_s * pitch_rate_rad_s / gravity_m_s2) / math.cos(roll_rad)


def loiter_bank_rad(airspeed_m_s: float, radius_m: float, gravity_m_s2: float = GRAVITY_M_S2) -> float:
    """The bank of a coordinated circle of radius R: φ = atan(V² / (g R)) (clockwise, right wing down)."""
    return math.atan(airspeed_m_s * airspeed_m_s / (gravity_m_s2 * radius_m))
