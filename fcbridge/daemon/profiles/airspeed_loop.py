"""PX4's thrust from the measured airspeed: a PI loop around the trim thrust toward the trim airspeed.

PX4 in OFFBOARD flies the setpoint's normalised thrust as given (no TECS underneath), so the airspeed is
the daemon's to hold. With e = V_ref − V (VFR_HUD airspeed):

    u = u₀ + k_p e + I,   I ← I + k_i e dt,   thrust = clip(u, u_min, u_max)

with u₀ the configured trim thrust and V_ref the trim airspeed. Anti-windup by conditional integration:
I moves only while u is inside the limits or e drives it back in, and I itself stays within
[u_min − u₀, u_max − u₀]. An airspeed older than ``stale_s`` (or none yet) drops the proportional term and
freezes I: the thrust holds u₀ + I. k_p = k_i = 0 is the constant trim thrust.

Tuning against V̇ = a (u − u₀ (V/V₀)²) − g sin γ (a = 0.3 g, the simulated PX4's energy model): the loop's
characteristic polynomial is s² + (2 a u₀/V₀ + a k_p) s + a k_i; the defaults k_p 0.1, k_i 0.03 give
ω ≈ 0.3 rad/s, ζ ≈ 0.7 at V₀ = 25 m/s, slow against the pitch loop and sampled well at VFR_HUD's 2–4 Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["AirspeedLoopConfig", "AirspeedThrustLoop"]


@dataclass(frozen=True, slots=True)
class AirspeedLoopConfig:
    """u₀ trim_thrust, k_p gain (per m/s), k_i integral_gain (per m/s per s), the thrust limits, stale_s."""

    trim_thrust: float = 0.5
    gain: float = 0.1
    integral_gain: float = 0.03
    thrust_min: float = 0.05
    thrust_max: float = 1.0
    stale_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("trim_thrust", "gain", "integral_gain", "thrust_min", "thrust_max", "stale_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"airspeed loop {name} must be finite and ≥ 0, got {v!r}")
        if not (0.0 <= self.thrust_min <= self.trim_thrust <= self.thrust_max <= 1.0):
            raise ValueError(
                f"need 0 ≤ thrust_min ≤ thrust ≤ thrust_max ≤ 1, got "
                f"{self.thrust_min}, {self.trim_thrust}, {self.thrust_max}"
            )


class AirspeedThrustLoop:
    """The PI loop of the module docstring; ``measure`` takes each airspeed, ``step`` gives the thrust."""

    def __init__(self, config: AirspeedLoopConfig) -> None:
        self.config = config
        self.integral = 0.0
        self.thrust = config.trim_thrust
        self._airspeed: float | None = None
        self._age_s = math.inf

    def reset(self) -> None:
        self.integral, self.thrust = 0.0, self.config.trim_thrust

    def measure(self, airspeed_m_s: float) -> bool:
        """One measured airspeed (m/s); a non-finite or implausible one (< 0, > 150) is dropped (False)."""
        if not (isinstance(airspeed_m_s, (int, float)) and math.isfinite(airspeed_m_s) and 0 <= airspeed_m_s <= 150):
            return False
        self._airspeed, self._age_s = float(airspeed_m_s), 0.0
        return True

    def step(self, reference_m_s: float, dt_s: float) -> float:
        """The thrust for the next dt_s toward reference_m_s (V_ref)."""
        c = self.config
        self._age_s += dt_s
        if self._airspeed is None or self._age_s > c.stale_s or not math.isfinite(reference_m_s):
            self.thrust = min(max(c.trim_thrust + self.integral, c.thrust_min), c.thrust_max)
            return self.thrust
        e = reference_m_s - self._airspeed
        u = c.trim_thrust + c.gain * e + self.integral
        if (c.thrust_min < u < c.thrust_max) or (u >= c.thrust_max and e < 0) or (u <= c.thrust_min and e > 0):
            lo, hi = c.thrust_min - c.trim_thrust, c.thrust_max - c.trim_thrust
            self.integral = min(max(self.integral + c.integral_gain * e * dt_s, lo), hi)
        self.thrust = min(max(c.trim_thrust + c.gain * e + self.integral, c.thrust_min), c.thrust_max)
        return self.thrust
