"""The daemon's stall guard: near the autopilot's minimum airspeed it stops commanding nose-up and levels the wings.

Airspeed V from VFR_HUD; the minimum V_min from the autopilot's own parameter (ARSPD_FBW_MIN on ArduPlane
4.1–4.4, AIRSPEED_MIN on 4.5+, FW_AIRSPD_MIN on PX4) when it answers, else ``autopilot.min_airspeed_m_s``.
The guard trips when V < V_min + margin and releases when V > V_min + margin + hysteresis; each change is
said once in STATUSTEXT. The default margin, 5 m/s, keeps V above V_min + 3 m/s (the floor the daemon
promises) through the guard's own reaction: V falls on after the trip until the flight path has come
down — VFR_HUD's age (10 Hz), the autopilot's pitch delay (0.28 s on ArduPlane 4.1 SITL) and the turn
toward the descent at rate k — by up to 1.6 m/s below the trip point on the personalities' energy model
(a +15° flight-path command at 16 m/s, the throttle cut above TECS's height; 0.8 m/s on PX4 with its
airspeed → thrust loop). The default hysteresis, 2 m/s, resumes at V_min + 7 m/s. While tripped the command is ``guarded_command``: wings level and a load factor
that turns the flight path down toward a shallow descent, never up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fcbridge.units import GRAVITY_M_S2

__all__ = ["AIRSPEED_RATE_HZ", "MIN_AIRSPEED_PARAMS", "StallGuard", "StallGuardSettings", "guarded_command"]

#: the autopilot parameters naming its minimum airspeed (m/s), per profile
MIN_AIRSPEED_PARAMS = {"ardupilot": ("ARSPD_FBW_MIN", "AIRSPEED_MIN"), "px4": ("FW_AIRSPD_MIN",)}
AIRSPEED_RATE_HZ = 10.0  # VFR_HUD asked for at this rate
_AIRSPEED_MAX_AGE_S = 1.0  # an older VFR_HUD airspeed is not acted on
_PARAM_RANGE = (1.0, 100.0)  # a reported minimum outside this is ignored


@dataclass(frozen=True, slots=True)
class StallGuardSettings:
    """``enabled``; ``min_airspeed_m_s`` V_min when the autopilot does not report one; ``margin_m_s`` over it;
    ``hysteresis_m_s`` more before resuming; ``descent_deg`` the flight path the guard turns toward;
    ``recovery_rate_s`` k, how fast it turns there; ``load_factor_min`` the lowest n_z it commands."""

    enabled: bool = True
    min_airspeed_m_s: float = 10.0
    margin_m_s: float = 5.0
    hysteresis_m_s: float = 2.0
    descent_deg: float = -3.0
    recovery_rate_s: float = 1.0
    load_factor_min: float = 0.0


def guarded_command(
    u: np.ndarray, flight_path_rad: float, airspeed_m_s: float, s: StallGuardSettings, g: float = GRAVITY_M_S2
) -> np.ndarray:
    """The tripped guard's command: φ_cmd = 0 and

        n_cmd = max(n_min, min(n_u, cos γ − (V k / g)(γ − γ_d)))

    so that, wings level, γ̇ = g (n − cos γ)/V ≤ −k (γ − γ_d): the flight path turns toward the descent γ_d at
    rate k or faster, and a nose-down command already asked for is kept."""
    gamma_d = math.radians(s.descent_deg)
    n_max = math.cos(flight_path_rad) - airspeed_m_s * s.recovery_rate_s * (flight_path_rad - gamma_d) / g
    n = max(s.load_factor_min, min(float(u[1]), n_max))
    return np.array([0.0, n])


class StallGuard:
    """The guard's state: the minimum airspeed known, the last airspeed, tripped or not (see the module)."""

    def __init__(self, settings: StallGuardSettings, parameter_names: tuple[str, ...] = ()) -> None:
        self.settings = settings
        self.parameter_names = parameter_names
        self.min_airspeed_m_s = settings.min_airspeed_m_s
        self.min_from: str | None = None  # the parameter it came from (None: the config)
        self.airspeed_m_s: float | None = None
        self._airspeed_at_s = -math.inf
        self.tripped = False
        self.trips = 0

    def on_parameter(self, name: str, value: float) -> None:
        """A minimum airspeed the autopilot reports (one of ``parameter_names``, within 1–100 m/s)."""
        if name in self.parameter_names and math.isfinite(value) and _PARAM_RANGE[0] <= value <= _PARAM_RANGE[1]:
            self.min_airspeed_m_s, self.min_from = float(value), name

    def on_airspeed(self, airspeed_m_s: float, now_s: float) -> None:
        if math.isfinite(airspeed_m_s) and airspeed_m_s >= 0.0:
            self.airspeed_m_s, self._airspeed_at_s = float(airspeed_m_s), now_s

    def update(self, now_s: float) -> str | None:
        """Trip or release on a fresh airspeed; the STATUSTEXT to send on a change, else None."""
        s = self.settings
        v = self.airspeed_m_s
        if not s.enabled or v is None or now_s - self._airspeed_at_s > _AIRSPEED_MAX_AGE_S:
            return None
        floor = self.min_airspeed_m_s + s.margin_m_s
        if not self.tripped and v < floor:
            self.tripped = True
            self.trips += 1
            # v to one decimal rounded down, so that 14.96 under a floor of 15 never reads "15.0 < 15.0"
            return f"FCB: airspeed {math.floor(v * 10.0) / 10.0:.1f} < {floor:.1f}: stall guard, level"
        if self.tripped and v > floor + s.hysteresis_m_s:
            self.tripped = False
            return f"FCB: airspeed {v:.1f} recovered: resuming"
        return None
