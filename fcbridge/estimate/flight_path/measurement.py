"""One telemetry sample for the flight-path EKF: its type, its construction from NED velocity, its screening."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["FlightPathMeasurement", "measurement_from_velocity", "measurement_problem"]

_FIELDS = ("time_s", "course_rad", "flight_path_rad", "roll_rad", "load_factor")


@dataclass(frozen=True, slots=True)
class FlightPathMeasurement:
    """One telemetry sample: the measured x = (χ, γ) and the measured input u = (φ, n_z).

    time_s: sample time (any monotonic origin, s). course_rad χ_m = atan2(v_E, v_N);
    flight_path_rad γ_m = atan2(−v_D, ‖v_NE‖) (climb positive); roll_rad φ (right wing down
    positive); load_factor n_z (g, 1 in level flight). Fields may be NaN: the estimator checks
    them (see `measurement_problem`) and rejects the sample instead of raising.
    """

    time_s: float
    course_rad: float
    flight_path_rad: float
    roll_rad: float
    load_factor: float

    def __post_init__(self) -> None:
        # coerce numpy scalars and ints once, so every later check is on plain floats (unrolled:
        # one sample per control tick)
        set_field = object.__setattr__
        set_field(self, "time_s", float(self.time_s))
        set_field(self, "course_rad", float(self.course_rad))
        set_field(self, "flight_path_rad", float(self.flight_path_rad))
        set_field(self, "roll_rad", float(self.roll_rad))
        set_field(self, "load_factor", float(self.load_factor))

    @property
    def state(self) -> np.ndarray:
        """z = (χ_m, γ_m) : (2,)."""
        return np.array([self.course_rad, self.flight_path_rad], dtype=float)

    @property
    def input(self) -> np.ndarray:
        """u = (φ, n_z) : (2,)."""
        return np.array([self.roll_rad, self.load_factor], dtype=float)


def measurement_from_velocity(
    time_s: float,
    v_north_m_s: float,
    v_east_m_s: float,
    v_down_m_s: float,
    roll_rad: float,
    load_factor: float,
    min_ground_speed_m_s: float = 1.0,
) -> FlightPathMeasurement:
    """χ_m = atan2(v_E, v_N), γ_m = atan2(−v_D, ‖v_NE‖) from NED velocity (m/s).

    Below ``min_ground_speed_m_s`` of horizontal speed the course is undefined (and dominated by
    the 1 cm/s quantisation): course_rad is then NaN and the estimator rejects the sample.
    Non-finite velocity components give NaN angles the same way. Raises ValueError only for an
    invalid ``min_ground_speed_m_s``.
    """
    if not (math.isfinite(min_ground_speed_m_s) and min_ground_speed_m_s >= 0.0):
        raise ValueError(f"min_ground_speed_m_s must be finite and ≥ 0, got {min_ground_speed_m_s}")
    vn, ve, vd = float(v_north_m_s), float(v_east_m_s), float(v_down_m_s)
    if not (math.isfinite(vn) and math.isfinite(ve) and math.isfinite(vd)):
        return FlightPathMeasurement(float(time_s), math.nan, math.nan, float(roll_rad), float(load_factor))
    v_ne = math.hypot(vn, ve)
    # χ needs a horizontal velocity; at exactly zero atan2 would silently return 0
    course = math.atan2(ve, vn) if (v_ne > min_ground_speed_m_s and v_ne > 0.0) else math.nan
    flight_path = math.atan2(-vd, v_ne)
    return FlightPathMeasurement(float(time_s), course, flight_path, float(roll_rad), float(load_factor))


def measurement_problem(measurement: FlightPathMeasurement) -> str | None:
    """Why a measurement cannot be used for an update, or None if it can.

    Rejected: any non-finite field, |γ_m| ≥ π/2 (χ undefined there), |χ_m| > π or |φ| > π
    (not an angle from atan2 / ATTITUDE).
    """
    m = measurement
    isfinite = math.isfinite
    if not (
        isfinite(m.time_s)
        and isfinite(m.course_rad)
        and isfinite(m.flight_path_rad)
        and isfinite(m.roll_rad)
        and isfinite(m.load_factor)
    ):
        for name in _FIELDS:  # name the first bad field
            if not isfinite(getattr(m, name)):
                return f"{name} is not finite"
    if abs(m.flight_path_rad) >= 0.5 * math.pi:
        return "|flight_path_rad| ≥ π/2"
    if abs(m.course_rad) > math.pi or abs(m.roll_rad) > math.pi:
        return "angle outside [−π, π]"
    return None
