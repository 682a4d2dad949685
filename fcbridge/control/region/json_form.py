"""The saturation region as JSON (the gains file's "region" entry), parsed back only after a numpy re-check.

The document holds P, c, β, T, G, r, the value rows |h ξ| ≤ b, the envelope vertices the LMIs were checked at,
the ISS data (d̄, μ) and k_max: enough to re-check every LMI with numpy and the plant equations alone, so a
region read from a file is never trusted, only re-verified for the gain it is flown with.
"""

from __future__ import annotations

import numpy as np

from fcbridge.control.certificate import is_positive_definite
from fcbridge.control.region import design as region_design
from fcbridge.control.region.certificate import SaturationRegion
from fcbridge.validation import ConfigError

__all__ = ["VERTEX_KEYS", "region_from_json", "region_to_json"]

#: the names of a vertex row (sin γ, sec²φ, n_z sin φ, cos φ, V) in the JSON
VERTEX_KEYS = ("sin_gamma", "sec2_phi", "nz_sin_phi", "cos_phi", "airspeed_m_s")


def region_to_json(region: SaturationRegion, vertices: np.ndarray) -> dict:
    """The region as JSON: enough to re-check every LMI with numpy and the plant equations alone."""
    return {
        "P": region.P.tolist(),
        "level": region.level,
        "beta": region.beta,
        "T": region.T.tolist(),
        "G": region.G.tolist(),
        "rate_limits": region.rate_limits.tolist(),
        "value_constraints": {"rows": region.value_rows.tolist(), "bounds": region.value_bounds.tolist()},
        "vertices": [dict(zip(VERTEX_KEYS, map(float, v))) for v in vertices],
        "iss": {
            "d_bar": region.d_bar.tolist(),
            "mu": region.mu,
            "level": region.iss_level,
            "inside": region.iss_inside,
            "mu_split": region.mu_split,
            "beta_split": region.iss_beta,
            "level_split": region.iss_split_level,
            "inside_split": region.iss_split_inside,
        },
        "sampled": {"dt_s": region.dt_s, "rate": region.sampled_rate},
        "k_max": region.k_max,
    }


def region_from_json(doc: dict, K: np.ndarray, where: str) -> tuple[SaturationRegion, np.ndarray]:
    """Parse a region written by region_to_json and re-check it for K at every stored vertex (never trust it)."""
    try:
        vc, iss = doc["value_constraints"], doc["iss"]
        region = SaturationRegion(
            P=np.array(doc["P"], dtype=float),
            level=float(doc["level"]),
            beta=float(doc["beta"]),
            T=np.array(doc["T"], dtype=float),
            G=np.array(doc["G"], dtype=float),
            rate_limits=np.array(doc["rate_limits"], dtype=float),
            value_rows=np.array(vc["rows"], dtype=float).reshape(-1, K.shape[1]),
            value_bounds=np.array(vc["bounds"], dtype=float),
            d_bar=np.array(iss["d_bar"], dtype=float),
            mu=float(iss["mu"]),
            k_max=float(doc["k_max"]),
            # absent in a file written without them: no two-channel ISS and no sampled-data check claimed
            mu_split=float(iss.get("mu_split", float("inf"))),
            iss_beta=float(iss.get("beta_split", 0.0)),
            dt_s=float(doc.get("sampled", {}).get("dt_s", 0.0)),
            sampled_rate=float(doc.get("sampled", {}).get("rate", float("-inf"))),
        )
        vertices = np.array([[float(v[k]) for k in VERTEX_KEYS] for v in doc["vertices"]], dtype=float)
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: region malformed: {exc}") from exc
    m, N = K.shape
    shapes_ok = (
        region.P.shape == (N, N)
        and region.T.shape == (m,)
        and region.G.shape == (m, N)
        and region.rate_limits.shape == (m,)
        and vertices.ndim == 2
        and vertices.shape[0] > 0
        and region.value_bounds.shape == (region.value_rows.shape[0],)
        and region.level > 0
    )
    if not shapes_ok or not is_positive_definite(region.P):
        raise ConfigError(f"{where}: region has the wrong shapes or a P that is not positive definite")
    ok, worst = region_design.region_checks(region, K, vertices, region.beta)
    if not ok:
        raise ConfigError(
            f"{where}: the stored region does not re-check for K (worst vertex eigenvalue {worst:.3e}, "
            "or an inclusion/value margin < 0)"
        )
    return region, vertices
