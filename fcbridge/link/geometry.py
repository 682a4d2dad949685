"""Rotation and flight-path geometry of the target encoding: quaternion ⇄ Euler, wind-axis pitch rate ⇄ load factor."""

from __future__ import annotations

import math
from collections.abc import Sequence

from fcbridge.units import GRAVITY_M_S2

__all__ = [
    "quaternion_from_euler",
    "euler_from_quaternion",
    "wind_pitch_rate_from_load_factor",
    "load_factor_from_wind_pitch_rate",
]


def quaternion_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """q = (w, x, y, z) of the ZYX (yaw ψ, pitch θ, roll φ) rotation body → NED."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quaternion(q: Sequence[float]) -> tuple[float, float, float]:
    """(φ, θ, ψ) of a unit quaternion (w, x, y, z); θ is clipped to [−π/2, π/2] at the poles."""
    w, x, y, z = map(float, q)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def wind_pitch_rate_from_load_factor(
    load_factor: float, roll_rad: float, flight_path_rad: float, airspeed_m_s: float, gravity_m_s2: float = GRAVITY_M_S2
) -> float:
    """q = g (n_z − cos γ cos φ) / V, the wind-axis pitch rate (zero sideslip) in rad/s.

    From the normal-force balance in wind axes, V q = g (n_z − cos γ cos φ): the load factor beyond
    the part that holds up gravity (cos γ cos φ) turns the velocity vector. Needs V > 0.
    """
    return gravity_m_s2 * (load_factor - math.cos(flight_path_rad) * math.cos(roll_rad)) / airspeed_m_s


def load_factor_from_wind_pitch_rate(
    pitch_rate_rad_s: float,
    roll_rad: float,
    flight_path_rad: float,
    airspeed_m_s: float,
    gravity_m_s2: float = GRAVITY_M_S2,
) -> float:
    """n_z = cos γ cos φ + V q / g, the inverse of wind_pitch_rate_from_load_factor."""
    return math.cos(flight_path_rad) * math.cos(roll_rad) + airspeed_m_s * pitch_rate_rad_s / gravity_m_s2
