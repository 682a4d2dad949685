"""Stage-1 region design: P, T, G and the level c of an invariant ellipsoid for the rate- and value-limited loop.

The gain K is kept from the sound GEVP design (so the fixed-K loop flies exactly as before) and only the
certificate is designed for it. In the variables X = P⁻¹, W = G X, S = T⁻¹ (diagonal), with Y = K X linear
because K is fixed, and the level normalised to c = 1 inside the SDP::

    [[L1ᵥX + XL1ᵥᵀ + L2ᵥY + YᵀL2ᵥᵀ + βX,  −L2ᵥS + Wᵀ],
     [·,                                  −2S      ]] ⪯ −ε I         at every envelope vertex v   (sector)
    [[X, (Y − W)ᵢᵀ], [(Y − W)ᵢ, ρᵢ²]] ⪰ 0                           each input i (E in the sector region)
    hⱼ X hⱼᵀ ≤ bⱼ²                                                   each value row j (E in the value limits)
    [[η, ξ₀ᵀ], [ξ₀, X]] ⪰ 0,   minimise η                            (the objective, see below)

ρᵢ = rᵢ − d̄ᵀ|((K − G)D)ᵢ| is the rate limit less the disturbance's share (G from a first pass); the level
is then recomputed in closed form with numpy from the final P, T, G (level_for), so the inclusion rows hold
exactly, with 1 % of each rᵢ left unused at K for stage 2's ΔK to start from.

Objective: along the scenario's initial direction ξ₀ (not volume). The question the flight asks is
"is the start inside a region of attraction, and if not how far along the way is it": minimising η makes
α = η^(−½) the largest factor with α ξ₀ ∈ E, so α ≥ 1 means the start itself is certified. A volume
objective would enlarge directions the mission never visits (E is thin in ξ anyway because the roll limit
bounds ξ_χ-rate tightly) and says nothing about the start.

The decay rate: β* is bisected as in the GEVP (the largest β for which any region exists; by homogeneity
a tiny one always does when the sector LMIs are feasible), and the region is designed at β = f β*
(f = beta_fraction from config): the region vanishes as β → β*, so rate is traded for size.

Envelope (fcbridge.control.region.envelope): the LMIs are imposed at the corners of a box containing every (J, L2) the
flight envelope can produce, so they hold on the whole envelope; value rows keep E inside it.

ISS (fcbridge.control.region.iss): the gain μ with limsup V ≤ μ‖d̄‖² for the designed P, T, G, and the
two-channel gain μ_s (d on the plant, d̂ in the controller) that the `certified` flag uses.

Sampled data (fcbridge.control.region.sampled_data): with dt_s > 0 the discrete sector LMI of the staircase loop
is checked at the corners of the envelope; a rate below τ_min = tau_min_fraction β refuses the design.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from fcbridge.control.jacobian import closed_loop_jacobian
from fcbridge.control.region.certificate import (
    SaturationRegion,
    inclusion_margins,
    sector_lmi,
    value_margins,
)
from fcbridge.control.region.envelope import EnvelopeSpec, envelope_vertices, value_constraints, vertex_blocks
from fcbridge.control.region.iss import iss_gain, iss_gain_split
from fcbridge.control.region.sampled_data import sampled_check
from fcbridge.units import GRAVITY_M_S2

if TYPE_CHECKING:
    from fcbridge.control.region.sdp import RegionProblem

__all__ = ["REFUSAL_BRIEF", "RegionDesign", "RegionDesignSettings", "design_region", "level_for", "region_checks"]

#: a refused design's status in a few words, for a ground station's 50-character STATUSTEXT
REFUSAL_BRIEF: dict[str, str] = {
    "infeasible_at_beta_0": "envelope too wide",
    "infeasible_at_design_beta": "envelope too wide",
    "no_level": "limits too tight",
    "check_failed": "numpy check failed",
    "sampled_rate_below_tau_min": "too slow at dt",
}


@dataclass(frozen=True, slots=True)
class RegionDesignSettings:
    """Settings of the region design: d_bar (n,) disturbance bound per channel, rate_limits (m,),
    beta_fraction f (design at f β*), beta_max / bisection_steps for β*, margin ε of the strict LMIs."""

    rate_limits: np.ndarray
    d_bar: np.ndarray
    beta_fraction: float = 0.5
    beta_max: float = 5.0
    bisection_steps: int = 10
    margin: float = 1e-6
    k_max: float = 5.0
    dt_s: float = 0.0
    tau_min_fraction: float = 0.5

    def __post_init__(self) -> None:
        r = np.asarray(self.rate_limits, dtype=float)
        d = np.asarray(self.d_bar, dtype=float)
        if r.ndim != 1 or not np.all(np.isfinite(r)) or np.any(r <= 0):
            raise ValueError("rate_limits must be a finite (m,) array > 0")
        if d.ndim != 1 or not np.all(np.isfinite(d)) or np.any(d < 0):
            raise ValueError("d_bar must be a finite (n,) array ≥ 0")
        if not (0 < self.beta_fraction < 1):
            raise ValueError(f"beta_fraction must lie in (0, 1), got {self.beta_fraction}")
        if not (math.isfinite(self.dt_s) and self.dt_s >= 0):
            raise ValueError(f"dt_s must be finite and ≥ 0 (0: no sampled-data check), got {self.dt_s}")
        object.__setattr__(self, "rate_limits", r)
        object.__setattr__(self, "d_bar", d)


@dataclass(frozen=True, slots=True)
class RegionDesign:
    """A region design and its numpy re-check.

    region: the certificate (None if infeasible); vertices : (v, 5) rows (sin γ, sec²φ, n_z sin φ, cos φ, V);
    beta_star: the largest rate with any region; start_scale α: α ξ₀ is on ∂E (≥ 1: start inside E);
    v_start = ξ₀ᵀPξ₀; iss_ok: μ‖d̄‖² ≤ c; d_bar_scale_max: the largest s with the ISS level of s d̄ ≤ c(s d̄);
    status: "optimal", or why not: "infeasible_at_beta_0", "infeasible_at_design_beta", "no_level" (the rate
    limits leave nothing once the disturbance takes its share), "check_failed" (a numpy re-check failed),
    "sampled_rate_below_tau_min";
    check_ok: every LMI at every vertex and every inclusion row re-checked by numpy (and, with dt_s > 0, the
    sampled-data rate ≥ τ_min); d_bar_scale_max_split: as d_bar_scale_max for the two-channel level 2μ_s‖d̄‖².
    """

    status: str
    region: SaturationRegion | None
    vertices: np.ndarray
    beta_star: float
    xi0: np.ndarray
    start_scale: float
    v_start: float
    iss_beta: float
    d_bar_scale_max: float
    check_ok: bool
    max_vertex_eig: float
    solve_time_s: float
    notes: tuple[str, ...] = field(default_factory=tuple)
    d_bar_scale_max_split: float = 0.0

    @property
    def start_inside(self) -> bool:
        return self.region is not None and self.v_start <= self.region.level


def _disturbance_share(K: np.ndarray, G: np.ndarray, d_bar: np.ndarray) -> np.ndarray:
    """d̄ᵀ|((K − G)D)ᵢ| : (m,), the rate command a bounded disturbance can add."""
    n = d_bar.shape[0]
    return np.abs((K - G)[:, :n]) @ d_bar


def level_for(
    K: np.ndarray,
    P: np.ndarray,
    G: np.ndarray,
    rate_limits: np.ndarray,
    d_bar: np.ndarray,
    value_rows: np.ndarray,
    value_bounds: np.ndarray,
    stage2_slack: float = 0.01,
) -> float:
    """The largest c with every inclusion and value margin ≥ 0 (closed form); 0 if none. The inclusion rows
    keep stage2_slack r_i of each rate limit unused at K: stage 2's ΔK needs a strict interior to start from
    (its interior-point method starts at ΔK = 0), and c set by a rate row with no slack leaves it none."""
    KG = K - G
    rho = (1.0 - stage2_slack) * rate_limits - _disturbance_share(K, G, d_bar)
    if np.any(rho <= 0):
        return 0.0
    rows = np.vstack([KG, value_rows])
    bounds = np.concatenate([rho, value_bounds])
    norms = np.sqrt(np.einsum("ij,ji->i", rows, np.linalg.solve(P, rows.T)))
    with np.errstate(divide="ignore"):
        return float(np.min((bounds / np.maximum(norms, 1e-300)) ** 2))


def region_checks(
    region: SaturationRegion, K: np.ndarray, vertices: np.ndarray, beta: float, gravity_m_s2: float = GRAVITY_M_S2
) -> tuple[bool, float]:
    """(ok, worst λ_max): the sector LMI at rate β at every vertex, inclusion and value margins ≥ 0."""
    worst = -math.inf
    for v in vertices:
        L1, L2 = vertex_blocks(v, gravity_m_s2)
        S = sector_lmi(closed_loop_jacobian(L1, L2, K), L2, region.P, region.T, region.G, beta)
        worst = max(worst, float(np.linalg.eigvalsh(S)[-1]))
    ok = bool(
        worst <= 1e-9
        and np.all(inclusion_margins(K, region) >= -1e-12)
        and np.all(value_margins(region) >= -1e-12)
        and np.all(region.T > 0)
        and np.all(np.linalg.eigvalsh(region.P) > 0)
    )
    return ok, worst


@functools.lru_cache(maxsize=8)
def _compiled(N: int, m: int, vertices: int, rows: int, margin: float) -> RegionProblem:
    """The region SDP for this shape and margin, built once per process; cvxpy compiles it at its first solve and
    every later solve only maps the new parameter values (set_case, β, ρ) into the solver's data."""
    # imported here: the SDP module imports cvxpy (≈ 0.4 s), which a process that only plans, reads or checks
    # regions (the sweep's parent process, a report) never needs
    from fcbridge.control.region import sdp

    return sdp.RegionProblem(N, m, vertices, rows, margin)


def _finish(K, X, W, s, H, b, settings: RegionDesignSettings, beta: float) -> SaturationRegion:
    """The region of a solve: P = X⁻¹, G = WP, T = 1/s and the exact level c (level_for); its ISS gains are
    left infinite until _with_iss (only the pass that is kept needs them)."""
    P = np.linalg.inv(0.5 * (X + X.T))
    P = 0.5 * (P + P.T)
    G = W @ P
    T = 1.0 / s
    c = level_for(K, P, G, settings.rate_limits, settings.d_bar, H, b)
    return SaturationRegion(
        P=P,
        level=c,
        beta=beta,
        T=T,
        G=G,
        rate_limits=settings.rate_limits,
        value_rows=H,
        value_bounds=b,
        d_bar=settings.d_bar,
        mu=math.inf,
        k_max=settings.k_max,
    )


def _with_iss(region: SaturationRegion, K: np.ndarray, blocks) -> tuple[SaturationRegion, float]:
    """(region with μ, μ_s and the two-channel β', the one-channel β') for its P, T, G at its β (iss module)."""
    P, T, G, beta = region.P, region.T, region.G, region.beta
    mu, beta_iss = iss_gain(blocks, K, P, T, G, beta)
    mu_split, beta_split = iss_gain_split(blocks, K, P, T, G, beta)
    return dataclasses.replace(region, mu=mu, mu_split=mu_split, iss_beta=beta_split), beta_iss


def _d_bar_scale_max(K: np.ndarray, region: SaturationRegion, split: bool = False) -> float:
    """The largest s with μ s²‖d̄‖² ≤ c(s d̄) (bisection; c shrinks as the disturbance share grows);
    split: with the two-channel level 2 μ_s s²‖d̄‖²."""
    dd = float(region.d_bar @ region.d_bar)
    mu = 2.0 * region.mu_split if split else region.mu
    if dd == 0 or not math.isfinite(mu):
        return math.inf if dd == 0 else 0.0

    def ok(s: float) -> bool:
        c = level_for(
            K, region.P, region.G, region.rate_limits, s * region.d_bar, region.value_rows, region.value_bounds
        )
        return mu * s * s * dd <= c and c > 0

    lo, hi = 0.0, 1.0
    while ok(hi) and hi < 1e6:
        lo, hi = hi, 2 * hi
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def _disturbance_pass(prob: RegionProblem, K, region: SaturationRegion, H, b, settings, beta: float, xi0):
    """The second pass: rows ρᵢ = rᵢ − d̄ᵀ|((K − G)D)ᵢ| for the first pass's G, kept if it gives the larger
    c / ξ₀ᵀPξ₀ (the level is recomputed exactly anyway); else the first region unchanged."""
    rho = settings.rate_limits - _disturbance_share(K, region.G, settings.d_bar)
    if np.all(rho > 0) and np.any(settings.d_bar > 0):
        sol2 = prob.solve(beta, rho)
        if sol2 is not None:
            region2 = _finish(K, *sol2[:3], H, b, settings, beta)
            ratio = lambda r: r.level / max(float(xi0 @ r.P @ xi0), 1e-300)  # noqa: E731
            region = region2 if ratio(region2) > ratio(region) else region
    return region


def _infeasible(
    status: str, vertices: np.ndarray, beta_star: float, xi0: np.ndarray, t0: float, notes: tuple[str, ...]
) -> RegionDesign:
    """The RegionDesign of an SDP that found no region: nothing certified, start scale 0, μ and λ_max infinite."""
    elapsed = time.perf_counter() - t0
    return RegionDesign(
        status, None, vertices, beta_star, xi0, 0.0, math.inf, 0.0, 0.0, False, math.inf, elapsed, notes
    )


def _failed_status(checks_ok: bool, has_level: bool) -> str:
    """Why a designed region is refused: no level (an empty region, whose inclusion rows the disturbance's share
    breaks too), else a numpy re-check that failed, else the sampled rate."""
    if not has_level:
        return "no_level"
    return "check_failed" if not checks_ok else "sampled_rate_below_tau_min"


def design_region(K: np.ndarray, env: EnvelopeSpec, settings: RegionDesignSettings, xi0: np.ndarray) -> RegionDesign:
    """Design P, T, G, c for the fixed gain K over the envelope (module docstring); every result re-checked."""
    t0 = time.perf_counter()
    K = np.asarray(K, dtype=float)
    xi0 = np.asarray(xi0, dtype=float)
    vertices = envelope_vertices(env)
    blocks = [vertex_blocks(v, env.gravity_m_s2) for v in vertices]
    H, b = value_constraints(env)
    prob = _compiled(K.shape[1], K.shape[0], len(blocks), H.shape[0], settings.margin)
    prob.set_case(K, blocks, H, b, xi0)
    r = settings.rate_limits
    notes: list[str] = []
    if prob.solve(0.0, r) is None:
        note = (
            "no common P, T, G makes the sector LMI hold at every envelope vertex for this K; "
            "shrink the envelope ([certificate] section)"
        )
        return _infeasible("infeasible_at_beta_0", vertices, 0.0, xi0, t0, (note,))
    # V̇ ≤ −βV at a vertex needs β ≤ −2 max Re λ(J_v) (ψ = 0 is allowed): an upper end for the bisection
    abscissa = max(float(np.max(np.linalg.eigvals(closed_loop_jacobian(L1, L2, K)).real)) for L1, L2 in blocks)
    lo, hi = 0.0, min(settings.beta_max, max(-2.0 * abscissa, 0.0))
    for _ in range(settings.bisection_steps):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if prob.solve(mid, r) is not None else (lo, mid)
    beta_star = lo
    beta = settings.beta_fraction * beta_star
    notes.append(
        f"β* ∈ [{lo:.4f}, {hi:.4f}] after {settings.bisection_steps} steps; region designed at "
        f"β = {settings.beta_fraction} β* = {beta:.4f}"
    )
    sol = prob.solve(beta, r)
    if sol is None:
        return _infeasible("infeasible_at_design_beta", vertices, beta_star, xi0, t0, tuple(notes))
    region = _disturbance_pass(prob, K, _finish(K, *sol[:3], H, b, settings, beta), H, b, settings, beta, xi0)
    region, beta_iss = _with_iss(region, K, blocks)
    v_start = float(xi0 @ region.P @ xi0)
    alpha = math.sqrt(region.level / v_start) if v_start > 0 else math.inf
    checks_ok, worst = region_checks(region, K, vertices, beta, env.gravity_m_s2)
    if not (has_level := region.level > 0):
        notes.append("the disturbance's share of the rate limits leaves no sector region: level 0")
    region, refusal = sampled_check(region, K, blocks, settings.dt_s, settings.tau_min_fraction)
    notes, sampled_ok = notes + ([refusal] if refusal is not None else []), refusal is None
    ok = checks_ok and has_level
    status = "optimal" if ok and sampled_ok else _failed_status(checks_ok, has_level)
    return RegionDesign(
        status,
        region,
        vertices,
        beta_star,
        xi0,
        alpha,
        v_start,
        beta_iss,
        _d_bar_scale_max(K, region),
        ok and sampled_ok,
        worst,
        time.perf_counter() - t0,
        tuple(notes),
        _d_bar_scale_max(K, region, split=True),
    )
