"""The flight envelope a stage-1 region must cover, as the corners of a polytope of (J, L2), and its value rows.

A = [[0, 0], [0, (g/V) sin γ]], B = (g/V)[[sec²φ, 0], [−n_z sin φ, cos φ]] are affine in
p = (sin γ, sec²φ, n_z sin φ, cos φ) for fixed V, so the box of p over |φ| ≤ φ_max, |γ| ≤ γ_max,
n_z ∈ [n_min, n_max], times V ∈ [V_min, V_max], has J and L2 in the convex hull of its corners; the LMIs,
affine in (J, L2), then hold on the whole envelope. The value rows keep E inside that envelope:
|ξ₀| ≤ (g/V) tan φ_max is exactly |φ| ≤ φ_max (ξ₀ = −χ̇ = −(g/V) tan φ); |ξ₃| ≤ γ_max − |γ_ref| keeps γ
in range (ξ₃ = e_γ = γ_ref − γ); n_z ∈ [n_min, n_max] is kept through the relation n_z = (V γ̇/g + cos γ)/cos φ
itself, by linear rows in (ξ₀, ξ₁) and (ξ₁, ξ₃) under concave minorants of its two bounds (load_factor_rows).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from fcbridge.control.jacobian import closed_loop_blocks
from fcbridge.units import GRAVITY_M_S2

__all__ = ["EnvelopeSpec", "envelope_vertices", "load_factor_rows", "value_constraints", "vertex_blocks"]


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
    """Rows h : (q, 4) and bounds b : (q,) of h ξ ≤ b keeping E inside the envelope (module docstring): the
    roll row, the γ row, then the load-factor rows (load_factor_rows).

    Uses the fastest airspeed of the envelope where the bound scales with g/V (the tightest).
    """
    k = env.gravity_m_s2 / env.airspeed_max_m_s
    H = np.zeros((2, 4))
    H[0, 0] = H[1, 3] = 1.0
    b = np.array([k * math.tan(env.roll_max_rad), env.flight_path_max_rad - abs(env.gamma_ref_rad)])
    H_nz, b_nz = load_factor_rows(env)
    return np.vstack([H, H_nz]), np.concatenate([b, b_nz])


def _lower_to_fit(lines: np.ndarray, h, lipschitz_h: float, t_max: float, n_grid: int = 20001) -> np.ndarray:
    """Lines (a_j, s_j) lowered so that min_j (a_j − s_j t) ≤ h(t) on all of [0, t_max], not only on a grid:
    with spacing Δ, d(t) = min_j ℓ_j(t) − h(t) is Lipschitz with L = L_h + max|s_j|, so d ≤ max_grid d + L Δ."""
    t = np.linspace(0.0, t_max, n_grid)
    d = np.min(lines[:, :1] - lines[:, 1:] * t, axis=0) - h(t)
    slack = max(float(np.max(d)), 0.0) + (lipschitz_h + float(np.max(np.abs(lines[:, 1])))) * t[1]
    return np.column_stack([lines[:, 0] - slack, lines[:, 1]])


def _minorant_lines(h, dh, t_max: float, t_inflection: float, pieces: int) -> np.ndarray:
    """(a_j, s_j) of a concave piecewise-linear ℓ(t) = min_j (a_j − s_j t) ≤ h on [0, t_max], for h concave on
    [0, t_inflection] and convex beyond: chords of h on [0, t_c] (below a concave h; their min is the
    interpolant), t_c = min(t_inflection, t_max), and beyond it tangents of h at points of [t_c, t_max] (below a
    convex h); finally lowered (_lower_to_fit), which makes the minorant sound on all of [0, t_max]."""
    t_c = min(t_inflection, t_max)
    rows = []
    for t0, t1 in itertools.pairwise(np.linspace(0.0, t_c, pieces + 1)):
        slope = (h(t1) - h(t0)) / (t1 - t0)
        rows.append((h(t0) - slope * t0, -slope))
    if t_max > t_c:
        for tp in np.linspace(t_c, t_max, pieces):
            rows.append((h(tp) - dh(tp) * tp, -dh(tp)))
    return np.array(rows, dtype=float)


def load_factor_rows(env: EnvelopeSpec, pieces: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Rows h : (q, 4), bounds b : (q,) with {|ξ₀| ≤ k tan φ_max, |ξ₃| ≤ γ_max − |γ_ref|, h ξ ≤ b} ⊂ {n_z ∈ [n_min,
    n_max]} for every V ≤ V_max (k = g/V_max), from the exact relation rather than a box.

    With t = tan φ = −Vξ₀/g, q = Vγ̇/g = −Vξ₁/g and γ = γ_ref − ξ₃: n_z cos φ = cos γ + q, cos φ = (1 + t²)^(−½).
    Upper: n_z ≤ n_max ⇐ q ≤ h_U(|t|) = n_max (1 + t²)^(−½) − 1 (cos γ ≤ 1). Lower: n_z ≥ n_min ⇐
    −q ≤ h_L(|γ|) = cos γ − max(n_min, 0) (then n_z ≥ n_min⁺/cos φ ≥ n_min). Each h is replaced by a concave
    piecewise-linear minorant min_j (a_j − s_j |·|) (_minorant_lines; s_j ≥ 0 as both h decrease), each line
    giving two rows (± the |·| argument):

        −ξ₁ ± s_j ξ₀ ≤ k a_j           (upper; at V ≤ V_max, q + s_j|t| = (−ξ₁ + s_j|ξ₀|)V/g ≤ a_j as a_j > 0)
        ξ₁ ± s_j k ξ₃ ≤ k (a_j − s_j|γ_ref|)   (lower; |γ| ≤ |γ_ref| + |ξ₃|; if ξ₁ ≥ 0, Vξ₁/g ≤ ξ₁/k; if ξ₁ < 0,
                                                  −q < 0 < h_L)

    A centred E lies inside {hξ ≤ b} iff c h P⁻¹ hᵀ ≤ b² (the same check as a two-sided row), so the rows go
    through the same inclusion margins as the others. Raises ValueError where the envelope leaves no n_z room.
    """
    t_max = math.tan(env.roll_max_rad)
    g_max = env.flight_path_max_rad
    n_hi, n_lo = env.load_factor_max, max(env.load_factor_min, 0.0)
    if n_hi * math.cos(env.roll_max_rad) - 1.0 <= 0 or math.cos(g_max) - n_lo <= 0:
        raise ValueError("envelope: no n_z margin (n_max cos φ_max ≤ 1 or cos γ_max ≤ n_min)")
    h_up = lambda t: n_hi / np.sqrt(1.0 + np.asarray(t) ** 2) - 1.0  # noqa: E731
    dh_up = lambda t: -n_hi * t / (1.0 + t * t) ** 1.5  # noqa: E731
    h_lo = lambda g: np.cos(g) - n_lo  # noqa: E731
    up = _lower_to_fit(_minorant_lines(h_up, dh_up, t_max, 1.0 / math.sqrt(2.0), pieces), h_up, 0.385 * n_hi, t_max)
    lo = _lower_to_fit(_minorant_lines(h_lo, lambda g: -np.sin(g), g_max, g_max, pieces), h_lo, 1.0, g_max)
    k = env.gravity_m_s2 / env.airspeed_max_m_s
    lo_b = lo[:, 0] - lo[:, 1] * abs(env.gamma_ref_rad)
    if np.any(up[:, 0] <= 0) or np.any(lo_b <= 0):
        raise ValueError("envelope: no n_z margin left by the load-factor rows")
    rows, bounds = [], []
    for (a, s), sign in itertools.product(up, (1.0, -1.0)):
        rows.append((sign * s, -1.0, 0.0, 0.0))
        bounds.append(k * a)
    for (s, b_j), sign in itertools.product(zip(lo[:, 1], lo_b), (1.0, -1.0)):
        rows.append((0.0, 1.0, 0.0, sign * s * k))
        bounds.append(k * b_j)
    return np.array(rows), np.array(bounds)
