"""The autopilot's pitch attitude loop: a pitch-angle target becomes the load factor the plants fly."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from fcbridge.units import GRAVITY_M_S2

__all__ = ["ARDUPLANE_41_SITL", "PitchResponse", "PitchResponseModel", "load_factor_for_pitch", "loiter_bank_rad"]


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
    """

    def __init__(self, model: PitchResponseModel, pitch_rad: float = 0.0) -> None:
        self.model = model
        self.pitch_rad = pitch_rad
        self._line: deque[tuple[float, float]] = deque()
        self._t = 0.0
        self._delayed: float | None = None

    def step(self, pitch_target_rad: float, dt_s: float) -> float:
        m = self.model
        self._t += dt_s
        self._line.append((self._t, pitch_target_rad))
        if self._delayed is None:
            self._delayed = pitch_target_rad  # before the first target has aged: the first target
        while self._line and self._line[0][0] <= self._t - m.delay_s + 1e-9:
            self._delayed = self._line.popleft()[1]
        rate = (m.gain * self._delayed - self.pitch_rad) / m.time_constant_s
        rate = min(max(rate, -m.rate_max_rad_s), m.rate_max_rad_s)
        self.pitch_rad += dt_s * rate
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


def loiter_bank_rad(airspeed_m_s: float, radius_m: float, gravity_m_s2: float = GRAVITY_M_S2) -> float:
    """The bank of a coordinated circle of radius R: φ = atan(V² / (g R)) (clockwise, right wing down)."""
    return math.atan(airspeed_m_s * airspeed_m_s / (gravity_m_s2 * radius_m))
