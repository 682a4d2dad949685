"""`fcbridge verify`, the design half: recheck design.json's region from the envelope and the plant equations.

Every claim of the region is rechecked with fcbridge.verify_math, never with fcbridge.control: the vertices are
the envelope's corners (recomputed from design.json's envelope), the sector LMI holds at each at rate β, E lies
inside the sector region of each rate limit and inside the value limits (whose bounds are recomputed from the
envelope), τ_min is the configured fraction of β, the two-channel ISS LMI holds at each corner with the stated
(β', μ_s) and the stated level and verdict follow from them, and the sampled-data rate at dt is ≥ τ_min.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fcbridge import verify_math as vm

__all__ = ["DesignData", "design_data", "design_failures"]

_VERTEX_KEYS = ("sin_gamma", "sec2_phi", "nz_sin_phi", "cos_phi", "airspeed_m_s")
# tolerances: an LMI holds if λ_max ≤ _EIG_TOL; a row or a bound holds within a relative _REL_TOL
_EIG_TOL = 1e-9
_REL_TOL = 1e-9


@dataclass(frozen=True, slots=True)
class DesignData:
    """design.json's region as arrays (P : (4, 4), T : (2,), G, K : (2, 4), ...), and the recheck's corners."""

    K: np.ndarray
    P: np.ndarray
    T: np.ndarray
    G: np.ndarray
    c: float
    beta: float
    tau_min: float
    rate_limits: np.ndarray
    d_bar: np.ndarray
    k_max: float
    mu_split: float
    iss_beta: float
    iss_inside: bool
    dt_s: float
    V: float
    g: float
    reference: np.ndarray
    corners: np.ndarray


def design_data(doc: dict) -> DesignData | None:
    """The region of a design.json as DesignData (None when the run had no region); raises KeyError,
    TypeError or ValueError on a malformed document."""
    R = doc["region"]
    if R is None:
        return None
    env = doc["envelope"]
    iss = R["iss"]
    return DesignData(
        K=np.array(doc["K"], dtype=float),
        P=np.array(R["P"], dtype=float),
        T=np.array(R["T"], dtype=float),
        G=np.array(R["G"], dtype=float),
        c=float(R["level"]),
        beta=float(R["beta"]),
        tau_min=float(doc["tau_min"]),
        rate_limits=np.array(R["rate_limits"], dtype=float),
        d_bar=np.array(iss["d_bar"], dtype=float),
        k_max=float(R["k_max"]),
        mu_split=float(iss["mu_split"]),
        iss_beta=float(iss["beta_split"]),
        iss_inside=bool(iss["inside_split"]),
        dt_s=float(doc["dt_s"]),
        V=float(doc["plant"]["airspeed_m_s"]),
        g=float(doc["plant"]["gravity_m_s2"]),
        reference=np.array(doc["reference"], dtype=float),
        corners=vm.envelope_corners(env),
    )


def _vertex_failures(doc: dict, d: DesignData) -> list[str]:
    stored = np.array([[float(v[k]) for k in _VERTEX_KEYS] for v in doc["region"]["vertices"]])
    own = d.corners
    missing = [c for c in own if not np.any(np.all(np.isclose(stored, c, rtol=1e-12, atol=1e-12), axis=1))]
    extra = [s for s in stored if not np.any(np.all(np.isclose(own, s, rtol=1e-12, atol=1e-12), axis=1))]
    if missing or extra:
        return [f"vertices: {len(missing)} envelope corners missing from design.json, {len(extra)} stored not corners"]
    return []


def _value_bounds(env: dict, g: float) -> np.ndarray:
    """|ξ₀| ≤ (g/V_max) tan φ_max, |ξ₁| ≤ (g/V_max) min(n_max cos φ_max − 1, cos γ_max − max(n_min, 0)),
    |ξ₃| ≤ γ_max − |γ_ref| (the rows of E inside the envelope)."""
    k = g / env["airspeed_max_m_s"]
    nz = min(
        env["load_factor_max"] * math.cos(env["roll_max_rad"]) - 1.0,
        math.cos(env["flight_path_max_rad"]) - max(env["load_factor_min"], 0.0),
    )
    return np.array([k * math.tan(env["roll_max_rad"]), k * nz, env["flight_path_max_rad"] - abs(env["gamma_ref_rad"])])


def _row_failures(doc: dict, d: DesignData) -> list[str]:
    out = []
    KG = d.K - d.G
    lhs = math.sqrt(d.c) * vm.p_norm_rows(KG, d.P) + np.abs(KG[:, :2]) @ d.d_bar
    for i in np.flatnonzero(lhs > d.rate_limits * (1 + _REL_TOL)):
        out.append(f"inclusion row {i}: √c‖(K − G)_i‖ + d̄ share = {lhs[i]:.6g} > r_i = {d.rate_limits[i]:.6g}")
    H = np.zeros((3, 4))
    H[0, 0] = H[1, 1] = H[2, 3] = 1.0
    b = _value_bounds(doc["envelope"], d.g)
    vc = doc["region"]["value_constraints"]
    if not (np.allclose(vc["rows"], H) and np.allclose(vc["bounds"], b, rtol=1e-12, atol=0)):
        out.append("value rows: design.json's rows or bounds are not the envelope's")
    lhs_v = math.sqrt(d.c) * vm.p_norm_rows(H, d.P)
    for j in np.flatnonzero(lhs_v > b * (1 + _REL_TOL)):
        out.append(f"value row {j}: √c‖h_j‖ = {lhs_v[j]:.6g} > b_j = {b[j]:.6g}")
    return out


def _lmi_failures(d: DesignData) -> list[str]:
    out = []
    worst = max(
        float(np.linalg.eigvalsh(vm.sector_matrix(*vm.corner_blocks(c, d.g), d.K, d.P, d.T, d.G, d.beta))[-1])
        for c in d.corners
    )
    if worst > _EIG_TOL:
        out.append(f"sector LMI: λ_max = {worst:.3e} > 0 at an envelope corner (rate β = {d.beta:.6g})")
    return out


def _iss_failures(doc: dict, d: DesignData) -> list[str]:
    out = []
    level = 2.0 * d.mu_split * float(d.d_bar @ d.d_bar) if float(d.d_bar @ d.d_bar) > 0 else 0.0
    inside = bool(level <= d.c)
    if inside != d.iss_inside:
        out.append(f"ISS: design.json says inside = {d.iss_inside}, 2μ_s‖d̄‖² = {level:.6g} against c = {d.c:.6g}")
    if inside and math.isfinite(d.mu_split) and d.iss_beta > 0:
        worst = max(
            float(
                np.linalg.eigvalsh(
                    vm.iss_matrix(*vm.corner_blocks(c, d.g), d.K, d.P, d.T, d.G, d.iss_beta, d.mu_split)
                )[-1]
            )
            for c in d.corners
        )
        if worst > _EIG_TOL:
            out.append(f"ISS LMI: λ_max = {worst:.3e} > 0 at an envelope corner (β' = {d.iss_beta:.6g})")
    return out


def design_failures(doc: dict, d: DesignData) -> list[str]:
    """What in design.json does not recheck (empty: the region holds as stated)."""
    out = _vertex_failures(doc, d) + _lmi_failures(d) + _row_failures(doc, d) + _iss_failures(doc, d)
    if not np.all(d.T > 0) or np.linalg.eigvalsh(d.P)[0] <= 0:
        out.append("region: T is not positive or P is not positive definite")
    frac = float(doc["config"]["certificate"]["tau_min_fraction"])
    if not math.isclose(d.tau_min, frac * d.beta, rel_tol=1e-12):
        out.append(f"τ_min = {d.tau_min:.6g} is not certificate.tau_min_fraction × β = {frac * d.beta:.6g}")
    rate = vm.sampled_corner_rate(d.corners, d.K, d.P, d.T, d.G, d.dt_s, d.g)
    if not rate >= d.tau_min:
        out.append(f"sampled data: rate {rate:.6g}/s at dt = {d.dt_s:g} s is below τ_min = {d.tau_min:.6g}/s")
    stored = float(doc["region"].get("sampled", {}).get("rate", math.nan))
    if not math.isclose(rate, stored, rel_tol=1e-6, abs_tol=1e-9):
        out.append(f"sampled data: design.json's rate {stored:.6g} differs from the recomputed {rate:.6g}")
    return out
