"""The measured aircraft sample: the aircraft state as the vehicle reports it (optionally noisy), or parked."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from fcbridge.units import wrap_angle
from sim.plants.aircraft import AircraftState
from sim.vehicle.config import NoiseConfig

__all__ = ["Measured", "measure", "parked", "body_from_ned"]

_NO_DRAWS = (0.0,) * 13  # measure() without noise: every σ·r term is 0.0 · 0.0, as with np.zeros(13)


@dataclass(frozen=True, slots=True)
class Measured:
    """The reported (possibly noisy) sample of the aircraft state, computed once per physics step."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    yaw_rate_rad_s: float
    north_m: float
    east_m: float
    down_m: float
    v_north_m_s: float
    v_east_m_s: float
    v_down_m_s: float
    airspeed_m_s: float
    load_factor: float
    flight_path_rad: float


def parked(m: Measured) -> Measured:
    """The sample of an aircraft standing still where it is: level, no velocity, no airspeed, n_z = 1."""
    return replace(
        m,
        roll_rad=0.0,
        pitch_rad=0.0,
        roll_rate_rad_s=0.0,
        pitch_rate_rad_s=0.0,
        yaw_rate_rad_s=0.0,
        v_north_m_s=0.0,
        v_east_m_s=0.0,
        v_down_m_s=0.0,
        airspeed_m_s=0.0,
        load_factor=1.0,
        flight_path_rad=0.0,
    )


def measure(s: AircraftState, noise: NoiseConfig, rng: np.random.Generator) -> Measured:
    """The reported sample: s plus N(0, σ²) per field, σ from ``noise`` (13 draws per call, none when off).

    γ is recomputed from the noisy velocity, γ = atan2(−v_D, ‖v_NE‖), as the daemon will decode it.
    """
    nz = noise
    # the draws as Python floats: the same doubles, without 13 numpy scalar look-ups and products per step
    if nz.enabled:
        r = rng.standard_normal(13).tolist()
        att, rate, vel, pos, lf = (
            nz.attitude_std_rad,
            nz.rate_std_rad_s,
            nz.velocity_std_m_s,
            nz.position_std_m,
            nz.load_factor_std,
        )
    else:
        r = _NO_DRAWS
        att = rate = vel = pos = lf = 0.0
    vn, ve, vd = s.v_north_m_s + vel * r[6], s.v_east_m_s + vel * r[7], s.v_down_m_s + vel * r[8]
    return Measured(
        roll_rad=s.roll_rad + att * r[0],
        pitch_rad=s.pitch_rad + att * r[1],
        yaw_rad=wrap_angle(s.yaw_rad + att * r[2]),
        roll_rate_rad_s=s.roll_rate_rad_s + rate * r[3],
        pitch_rate_rad_s=s.pitch_rate_rad_s + rate * r[4],
        yaw_rate_rad_s=s.yaw_rate_rad_s + rate * r[5],
        north_m=s.north_m + pos * r[9],
        east_m=s.east_m + pos * r[10],
        down_m=s.down_m + pos * r[11],
        v_north_m_s=vn,
        v_east_m_s=ve,
        v_down_m_s=vd,
        airspeed_m_s=s.airspeed_m_s,
        load_factor=s.load_factor + lf * r[12],
        flight_path_rad=math.atan2(-vd, math.hypot(vn, ve)),
    )


def body_from_ned(v: tuple[float, float, float], roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """v_body = R_x(φ)ᵀ R_y(θ)ᵀ R_z(ψ)ᵀ v_ned (ZYX Euler)."""
    n, e, d = v
    cy, sy, cp, sp, cr, sr = (
        math.cos(yaw),
        math.sin(yaw),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(roll),
        math.sin(roll),
    )
    x1, y1 = cy * n + sy * e, -sy * n + cy * e  # yaw
    x2, z2 = cp * x1 - sp * d, sp * x1 + cp * d  # pitch
    return x2, cr * y1 + sr * z2, -sr * y1 + cr * z2  # roll
