"""The report of `fcbridge design`: its JSON object (`--json`) and its human-readable text.

Formatting of a stage-1 result and its region design, no design work: `fcbridge.cli` runs the design.
"""

from __future__ import annotations

import numpy as np

__all__ = ["design_json", "region_json", "region_lines", "design_lines"]


def design_json(res, gains_path: str | None) -> dict:
    """The JSON object of `fcbridge design --json` without its `region` (stage 1 and its check)."""

    ev = [] if res.eigenvalues is None else [[float(z.real), float(z.imag)] for z in res.eigenvalues]
    doc = {
        "mode": res.mode,
        "method": res.method,
        "status": res.status,
        "K": None if res.K is None else res.K.tolist(),
        "K_columns": "(Kp | Ki)",
        "P": None if res.P is None else res.P.tolist(),
        "certificate_ok": bool(res.certificate_ok),
        "certificate_max_eig": res.certificate_max_eig,
        "eigenvalues": ev,
        "hinf_bound": res.hinf_bound,
        "solve_time_s": res.solve_time_s,
        "notes": list(res.notes),
        "gains_file": gains_path,
    }
    if res.mode == "sound":
        doc["alpha"] = res.alpha
    else:
        doc["lambda"] = res.lam
        doc["negative_lambda_exists"] = bool(res.lam is not None and res.lam < -1e-6)
        doc["zero_block_reason"] = next((n for n in res.notes if "identically zero" in n), None)
    return doc


def region_json(rd, config) -> dict:
    """The `region` object of `fcbridge design --json` (sound mode): the certificate and what it reaches."""
    from fcbridge.control.region.json_form import region_to_json

    doc: dict = {
        "status": rd.status,
        "exists": rd.region is not None and rd.check_ok,
        "beta_star": rd.beta_star,
        "check_ok": bool(rd.check_ok),
        "max_vertex_eig": rd.max_vertex_eig,
        "vertex_coordinates": "(sin γ, sec²φ, n_z sin φ, cos φ, V): corners of the envelope box",
        "start": {"xi0": rd.xi0.tolist(), "v0": rd.v_start, "scale": rd.start_scale, "inside": bool(rd.start_inside)},
        "notes": list(rd.notes),
    }
    if rd.region is not None:
        doc.update(region_to_json(rd.region, rd.vertices))
        doc["tau_min"] = config.certificate.tau_min_fraction * rd.region.beta
        doc["iss"].update(
            {
                "beta": rd.iss_beta,
                "d_bar_scale_max": rd.d_bar_scale_max,
                "d_bar_max": (rd.d_bar_scale_max * rd.region.d_bar).tolist(),
                "d_bar_max_split": (rd.d_bar_scale_max_split * rd.region.d_bar).tolist(),
            }
        )
        doc["sampled"]["tau_min"] = doc["tau_min"]
        doc["sampled"]["ok"] = bool(rd.region.sampled_rate >= doc["tau_min"])
    return doc


def region_lines(rd) -> list[str]:
    """Plain-language statement of what the region design proves and where it stops."""
    if rd.region is None or not rd.check_ok:
        reasons = [f" - {n}" for n in rd.notes if not n.startswith("β*")]  # the bisection's note is no reason
        return [f"region: NONE ({rd.status}) - no tick can be certified with this K and envelope", *reasons]
    r = rd.region
    lines = [
        (
            f"region: E = {{ξᵀPξ ≤ c}}, c = {r.level:.4g}, decay β = {r.beta:.4f} (β* = {rd.beta_star:.4f}), "
            f"checked by numpy at {len(rd.vertices)} vertices"
        )
    ]
    if rd.start_inside:
        lines.append(f"the scenario's start lies inside E (V(ξ₀) = {rd.v_start:.4g} ≤ c)")
    else:
        lines.append(
            f"NO region containing the scenario's start was found: the largest one designed reaches "
            f"{100 * rd.start_scale:.1f} % of the way to ξ₀ (V(ξ₀) = {rd.v_start:.4g} vs c = {r.level:.4g})"
        )
    if r.iss_inside:
        lines.append(
            f"ISS: limsup V ≤ μ‖d̄‖² = {r.iss_level:.4g} ≤ c for |d| ≤ d̄ = {r.d_bar.tolist()}: the loop never leaves E"
        )
    else:
        lines.append(
            f"ISS: μ‖d̄‖² = {r.iss_level:.4g} > c for d̄ = {r.d_bar.tolist()}: the disturbance can push "
            f"the loop out of E; it would stay inside for d̄ ≤ {(rd.d_bar_scale_max * r.d_bar).tolist()}"
        )
    split = (rd.d_bar_scale_max_split * r.d_bar).tolist()
    if r.iss_split_inside:
        lines.append(
            f"ISS with d and the estimate d̂ as two channels: 2μ_s‖d̄‖² = {r.iss_split_level:.4g} ≤ c: "
            "ticks can be `certified` (with the disturbance bound)"
        )
    else:
        lines.append(
            f"ISS with d and the estimate d̂ as two channels: 2μ_s‖d̄‖² = {r.iss_split_level:.4g} > c: no tick is "
            f"`certified` (only `certified_nominal`, d = 0); it would hold for d̄ ≤ {split}"
        )
    if r.dt_s > 0:
        lines.append(
            f"sampled data: the staircase loop at dt = {r.dt_s:g} s decays at β_d = {r.sampled_rate:.4f}/s over the "
            f"envelope (continuous β = {r.beta:.4f}; the flags need ≥ τ_min)"
        )
    return lines


def design_lines(res, rd, no_region: str | None, gains_path: str | None) -> list[str]:
    """The human-readable report of `fcbridge design` (stage 1, its check, the region), one line per entry."""
    with np.printoptions(precision=4, suppress=True):
        lines = [f"stage 1: {res.mode} {res.method}  status: {res.status}  ({res.solve_time_s:.2f} s)"]
        if res.K is not None:
            n = res.K.shape[1] // 2
            lines.append(f"Kp =\n{res.K[:, :n]}\nKi =\n{res.K[:, n:]}")
        if res.P is not None:
            lines.append(f"P =\n{res.P}")
    lines.append(f"certified decay rate α = {res.alpha:.6f}" if res.mode == "sound" else f"λ = {res.lam}")
    if res.hinf_bound is not None:
        lines.append(f"H∞ bound = {res.hinf_bound:.6f}")
    lines.append(
        f"independent certificate check: {'OK' if res.certificate_ok else 'FAILED'} "
        f"(max eigenvalue {res.certificate_max_eig})"
    )
    if res.eigenvalues is not None:
        lines.append("eig J_K(trim): " + ", ".join(f"{z.real:.4f}{z.imag:+.4f}j" for z in res.eigenvalues))
    lines += [f" - {note}" for note in res.notes]
    if rd is not None:
        lines += region_lines(rd)
    elif no_region is not None:
        lines.append(no_region)
    lines.append(f"gains written to {gains_path}" if gains_path else "no gains file written")
    return lines
