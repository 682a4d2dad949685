"""`fcbridge verify`, the design half: recheck design.json's region from the envelope and the plant equations.

Every claim of the region is rechecked with fcbridge.verify_math, never with fcbridge.control: the vertices are
the envelope's corners (recomputed from design.json's envelope), the sector LMI holds at each at rate β, E lies
inside the sector region of each rate limit and inside the value limits (the roll and γ rows recomputed from
the envelope, the load-factor rows shown to lie under the exact n_z bounds), τ_min is the configured fraction
of β, the two-channel ISS LMI holds at each corner with the stated (β', μ_s) and the stated level and verdict follow from them, and the sampled-data rate at dt is ≥ τ_min.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fcbridge import verify_math as vm

__all__ = ["DesignData", "design_data", "design_failures", "design_file_name"]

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


def design_file_name(number: int) -> str:
    """The run folder's file of design `number` (record.csv's ``design`` column): design.json for the first."""
    return "design.json" if number == 0 else f"design-{number}.json"


def design_data(doc: dict) -> DesignData | None:
    """The region of a design.json as DesignData (None when the run had no region); raises KeyError,
    TypeError or ValueError on a malformed document."""
    R = doc["region"]
    if R is None:
        return None
    env = doc["envelope"]
    iss = R["iss"]
    return _checked(
        DesignData(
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
    )


# the values every recheck uses: one NaN or a wrong shape would otherwise surface as a LAPACK error far away
_FINITE_FIELDS = {
    "K": "K",
    "P": "region.P",
    "T": "region.T",
    "G": "region.G",
    "c": "region.level",
    "beta": "region.beta",
    "tau_min": "tau_min",
    "rate_limits": "region.rate_limits",
    "d_bar": "region.iss.d_bar",
    "k_max": "region.k_max",
    "dt_s": "dt_s",
    "V": "plant.airspeed_m_s",
    "g": "plant.gravity_m_s2",
}


def _checked(d: DesignData) -> DesignData:
    """d itself if its numbers are finite and its shapes agree (K : (m, N), P : (N, N), T : (m,), G : (m, N),
    rate_limits : (m,)); else ValueError naming the design.json key."""
    for name, key in _FINITE_FIELDS.items():
        if not np.all(np.isfinite(getattr(d, name))):
            raise ValueError(f"{key} is not finite")
    if d.K.ndim != 2:
        raise ValueError(f"K must be a matrix, got shape {d.K.shape}")
    m, N = d.K.shape
    shapes = {"P": (N, N), "T": (m,), "G": (m, N), "rate_limits": (m,)}
    for name, shape in shapes.items():
        if getattr(d, name).shape != shape:
            key = _FINITE_FIELDS[name]
            raise ValueError(f"{key} has shape {getattr(d, name).shape}, K's shape {d.K.shape} needs {shape}")
    return d


def _vertex_failures(doc: dict, d: DesignData) -> list[str]:
    stored = np.array([[float(v[k]) for k in _VERTEX_KEYS] for v in doc["region"]["vertices"]])
    own = d.corners
    missing = [c for c in own if not np.any(np.all(np.isclose(stored, c, rtol=1e-12, atol=1e-12), axis=1))]
    extra = [s for s in stored if not np.any(np.all(np.isclose(own, s, rtol=1e-12, atol=1e-12), axis=1))]
    if missing or extra:
        return [f"vertices: {len(missing)} envelope corners missing from design.json, {len(extra)} stored not corners"]
    return []


def _box_rows(env: dict, g: float) -> tuple[np.ndarray, np.ndarray]:
    """The first two rows: |ξ₀| ≤ (g/V_max) tan φ_max (the roll limit), |ξ₃| ≤ γ_max − |γ_ref| (the γ range)."""
    H = np.zeros((2, 4))
    H[0, 0] = H[1, 3] = 1.0
    b = np.array([g / env["airspeed_max_m_s"] * math.tan(env["roll_max_rad"])])
    return H, np.append(b, env["flight_path_max_rad"] - abs(env["gamma_ref_rad"]))


def _below(lines: list[tuple[float, float]], h, lip: float, t_max: float) -> bool:
    """min_j (a_j − s_j t) ≤ h(t) on all of [0, t_max]: on a grid of spacing Δ with the Lipschitz margin L Δ/2."""
    if not lines:
        return False
    a, s = np.array(lines).T
    t = np.linspace(0.0, t_max, 40001)
    d = np.min(a[:, None] - s[:, None] * t, axis=0) - h(t)
    return bool(np.all(s >= 0) and float(np.max(d)) + (lip + float(np.max(s))) * t[1] / 2 <= 0)


def _load_factor_failures(H: np.ndarray, b: np.ndarray, env: dict, g: float) -> list[str]:
    """Rows past the first two keep n_z ∈ [n_min, n_max]: with t = tan φ, q = Vγ̇/g, n_z cos φ = cos γ + q, each
    row is (±s, −1, 0, 0) ≤ k a, both signs present (q + s|t| ≤ a), or (0, 1, 0, ±s k) ≤ k(a − s|γ_ref|) (−q +
    s|γ| ≤ a), k = g/V_max, a > 0, and the lines lie under n_max/√(1 + t²) − 1 on |t| ≤ tan φ_max resp.
    cos γ − max(n_min, 0) on |γ| ≤ γ_max."""
    k, gr = g / env["airspeed_max_m_s"], abs(env["gamma_ref_rad"])
    up, lo, bad = [], [], []
    pairs = {(round(float(r[0]), 12), round(float(r[3]), 12), round(float(bj), 12)) for r, bj in zip(H, b)}
    for j, (r, bj) in enumerate(zip(H, b)):
        mirror = (round(-float(r[0]), 12), round(-float(r[3]), 12), round(float(bj), 12)) in pairs
        if r[1] == -1.0 and r[2] == r[3] == 0.0 and bj > 0 and mirror:
            up.append((bj / k, abs(float(r[0]))))
        elif r[1] == 1.0 and r[0] == r[2] == 0.0 and bj > 0 and mirror:
            s = abs(float(r[3])) / k
            lo.append((bj / k + s * gr, s))
        else:
            bad.append(j + 2)
    out = [f"value row {j}: not an envelope row" for j in bad]
    n_hi, n_lo = env["load_factor_max"], max(env["load_factor_min"], 0.0)
    if not _below(up, lambda t: n_hi / np.sqrt(1 + t * t) - 1, 0.385 * n_hi, math.tan(env["roll_max_rad"])):
        out.append("value rows: the upper load-factor rows do not keep n_z ≤ n_max")
    if not _below(lo, lambda y: np.cos(y) - n_lo, 1.0, env["flight_path_max_rad"]):
        out.append("value rows: the lower load-factor rows do not keep n_z ≥ n_min")
    return out


def _row_failures(doc: dict, d: DesignData) -> list[str]:
    out = []
    KG = d.K - d.G
    lhs = math.sqrt(d.c) * vm.p_norm_rows(KG, d.P) + np.abs(KG[:, :2]) @ d.d_bar
    for i in np.flatnonzero(lhs > d.rate_limits * (1 + _REL_TOL)):
        out.append(f"inclusion row {i}: √c‖(K − G)_i‖ + d̄ share = {lhs[i]:.6g} > r_i = {d.rate_limits[i]:.6g}")
    vc = doc["region"]["value_constraints"]
    H = np.array(vc["rows"], dtype=float).reshape(-1, 4)
    b = np.array(vc["bounds"], dtype=float).reshape(-1)
    H_box, b_box = _box_rows(doc["envelope"], d.g)
    if (
        H.shape[0] != b.shape[0]
        or H.shape[0] < 3
        or not (np.allclose(H[:2], H_box) and np.allclose(b[:2], b_box, rtol=1e-12, atol=0))
    ):
        return out + ["value rows: design.json's roll and γ rows are not the envelope's"]
    out += _load_factor_failures(H[2:], b[2:], doc["envelope"], d.g)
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
