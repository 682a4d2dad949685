"""The flight envelope a stage-1 region must cover, as the corners of a polytope of (J, L2), and its value rows.

A = [[0, 0], [0, (g/V) sin γ]], B = (g/V)[[sec²φ, 0], [−n_z sin φ, cos φ]] are affine in
p = (sin γ, sec²φ, n_z sin φ, cos φ) for fixed V, so the box of p over |φ| ≤ φ_max, |γ| ≤ γ_max,
n_z ∈ [n_min, n_max], times V ∈ [V_min, V_max], has J and L2 in the convex hull of its corners; the LMIs,
affine in (J, L2), then hold on the whole envelope. The value rows keep E inside that envelope:
|ξ₀| ≤ (g/V) tan φ_max is exactly |φ| ≤ φ_max (ξ₀ = −χ̇ = −(g/V) tan φ); |ξ₁| ≤ (g/V) min(n_max cos φ_max − 1,
cos γ_max − max(n_min, 0)) is sufficient (conservative) for n_z ∈ [n_min, n_max]; |ξ₃| ≤ γ_max − |γ_ref| keeps γ
in range (ξ₃ = e_γ = γ_ref − γ).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from fcbridge.control.jacobian import closed_loop_blocks
from fcbridge.units import GRAVITY_M_S2

__all__ = ["EnvelopeSpec", "envelope_vertices", "value_constraints", "vertex_blocks"]


@dataclass(frozen=True, slots=True)
class EnvelopeSpec:
    """The flight envelope the region must cover: |φ| ≤ roll_max_rad, |γ| ≤ flight_path_max_rad,
    n_z ∈ [load_factor_min, load_factor_max], V ∈ [airspeed_min_m_s, airspeed_max_m_s];
    gamma_ref_rad the flight-path reference (ξ₃ = γ_ref − γ)."""

    roll_max_rad: float
    flight_path_max_rad: float
    load_factor_min: float
    load_factor_max: float
    airspeed_min_m_s: float
    airspeed_max_m_s: float
    gamma_ref_rad: float = 0.0
    gravity_m_s2: float = GRAVITY_M_S2

    def __post_init__(self) -> None:
        if not (0 < self.roll_max_rad < math.pi / 2 and 0 < self.flight_path_max_rad < math.pi / 2):
            raise ValueError("envelope: roll_max_rad and flight_path_max_rad must lie in (0, π/2)")
        if not (self.load_factor_min < 1 < self.load_factor_max):
            raise ValueError("envelope: load_factor_min < 1 < load_factor_max is required (trim n_z = 1)")
        if not (0 < self.airspeed_min_m_s <= self.airspeed_max_m_s):
            raise ValueError("envelope: 0 < airspeed_min_m_s ≤ airspeed_max_m_s is required")
        if abs(self.gamma_ref_rad) >= self.flight_path_max_rad:
            raise ValueError("envelope: the flight-path reference must lie inside the γ range")


def envelope_vertices(env: EnvelopeSpec) -> np.ndarray:
    """Corners of the box of p = (sin γ, sec²φ, n_z sin φ, cos φ) × V : (v, 5), duplicates removed."""
    s_g = math.sin(env.flight_path_max_rad)
    sec2 = 1.0 / math.cos(env.roll_max_rad) ** 2
    nz_abs = max(abs(env.load_factor_min), abs(env.load_factor_max))
    nzs = nz_abs * math.sin(env.roll_max_rad)
    cmin = math.cos(env.roll_max_rad)
    speeds = sorted({env.airspeed_min_m_s, env.airspeed_max_m_s})
    rows = [
        (a, b, c, d, v)
        for a, b, c, d, v in itertools.product((-s_g, s_g), (1.0, sec2), (-nzs, nzs), (cmin, 1.0), speeds)
    ]
    return np.array(rows, dtype=float)


def vertex_blocks(vertex: np.ndarray, gravity_m_s2: float = GRAVITY_M_S2) -> tuple[np.ndarray, np.ndarray]:
    """(L1, L2) at a vertex (sin γ, sec²φ, n_z sin φ, cos φ, V) from the plant equations' A and B."""
    sg, sec2, nzs, cphi, v = (float(x) for x in vertex)
    k = gravity_m_s2 / v
    A = np.array([[0.0, 0.0], [0.0, k * sg]])
    B = np.array([[k * sec2, 0.0], [-k * nzs, k * cphi]])
    return closed_loop_blocks(A, B)


def value_constraints(env: EnvelopeSpec) -> tuple[np.ndarray, np.ndarray]:
    """Rows h : (3, 4) and bounds b : (3,) of |h ξ| ≤ b keeping E inside the envelope (module docstring).

    Uses the slowest airspeed of the envelope where the bound scales with g/V (the tightest).
    """
    k = env.gravity_m_s2 / env.airspeed_max_m_s
    roll = k * math.tan(env.roll_max_rad)
    nz = k * min(
        env.load_factor_max * math.cos(env.roll_max_rad) - 1.0,
        math.cos(env.flight_path_max_rad) - max(env.load_factor_min, 0.0),
    )
    if nz <= 0:
        raise ValueError("envelope: no n_z margin (n_max cos φ_max ≤ 1 or cos γ_max ≤ n_min)")
    gamma = env.flight_path_max_rad - abs(env.gamma_ref_rad)
    H = np.zeros((3, 4))
    H[0, 0] = H[1, 1] = H[2, 3] = 1.0
    return H, np.array([roll, nz, gamma])
