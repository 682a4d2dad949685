"""A simple airspeed (energy) model for the angle personalities: thrust against drag and the climb, and the stall."""

from __future__ import annotations

import math
from dataclasses import dataclass

from fcbridge.plant import GRAVITY_M_S2

__all__ = ["EnergyModel", "airspeed_rate", "stall_load_factor_max", "tecs_throttle"]

# thrust per unit throttle over weight: T/m = THRUST_ACCEL_G g throttle
THRUST_ACCEL_G = 0.3
# the throttle that holds the trim airspeed in level flight
TRIM_THROTTLE = 0.5
# the stall speed as a fraction of the configured minimum airspeed (ARSPD_FBW_MIN / FW_AIRSPD_MIN)
STALL_FRACTION = 0.8


def airspeed_rate(airspeed_m_s: float, flight_path_rad: float, throttle: float, trim_airspeed_m_s: float) -> float:
    """V̇ = (T − D)/m − g sin γ with T/m = a throttle and D/m = a t₀ (V/V₀)², a = 0.3 g, t₀ = 0.5 the trim throttle.

    At the trim airspeed V₀, level, with the trim throttle, V̇ = 0; a climb costs g sin γ.
    """
    a = THRUST_ACCEL_G * GRAVITY_M_S2
    drag = a * TRIM_THROTTLE * (airspeed_m_s / trim_airspeed_m_s) ** 2
    return a * throttle - drag - GRAVITY_M_S2 * math.sin(flight_path_rad)


def stall_load_factor_max(airspeed_m_s: float, min_airspeed_m_s: float) -> float:
    """The most n_z the wing gives at V: n_max = (V / V_s)² with V_s = 0.8 × the minimum airspeed (1 g at V_s)."""
    v_stall = STALL_FRACTION * min_airspeed_m_s
    return (airspeed_m_s / v_stall) ** 2


def tecs_throttle(
    height_error_m: float, airspeed_m_s: float, trim_airspeed_m_s: float, gain_per_m: float = 0.02
) -> float:
    """TECS-like throttle for a forced pitch: trim plus the total specific energy error, clipped to [0, 1].

    E = h + V²/(2g); throttle = t₀ + k (E_target − E) with E_target at the target height and the trim airspeed.
    """
    g = GRAVITY_M_S2
    energy_error = height_error_m + (trim_airspeed_m_s**2 - airspeed_m_s**2) / (2.0 * g)
    return min(1.0, max(0.0, TRIM_THROTTLE + gain_per_m * energy_error))


@dataclass(slots=True)
class EnergyModel:
    """The airspeed state one angle personality flies (integrated per physics step, explicit Euler)."""

    airspeed_m_s: float
    trim_airspeed_m_s: float
    throttle: float = TRIM_THROTTLE

    def step(self, flight_path_rad: float, throttle: float, dt_s: float) -> None:
        """Advance V by dt_s with the throttle held (V stays above 1 m/s)."""
        self.throttle = throttle
        rate = airspeed_rate(self.airspeed_m_s, flight_path_rad, throttle, self.trim_airspeed_m_s)
        self.airspeed_m_s = max(1.0, self.airspeed_m_s + rate * dt_s)
