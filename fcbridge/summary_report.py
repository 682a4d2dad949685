"""The human side of a run: the PNG of its record and the short table of its summary (fcbridge.summary's data)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from fcbridge.summary import CERTIFICATE_SCOPE

__all__ = ["plot_record", "print_summary"]


def plot_record(path: Path, rec: dict[str, np.ndarray], title: str) -> None:
    """States, targets, τ and ‖ΔK‖ against time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = rec["t_s"]
    fig, ax = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
    ax[0].plot(t, np.degrees(rec["course_rad"]), label="χ")
    ax[0].plot(t, np.degrees(rec["flight_path_rad"]), label="γ")
    ax[0].set_ylabel("state (deg)")
    ax[1].plot(t, np.degrees(rec["roll_cmd_rad"]), label="φ target (deg)")
    ax[1].plot(t, 10 * rec["load_factor_cmd"], label="n_z target ×10")
    ax[1].set_ylabel("targets")
    ax[2].plot(t, np.where(np.isfinite(rec["tau"]), rec["tau"], np.nan), label="stage-2 τ (frozen, unsaturated)")
    # shade the certified ticks: with the disturbance bound (dark) and with d = 0 (light); the title says more
    for key, alpha, label in (
        ("certified_nominal", 0.12, "certified with d = 0 (sector LMIs ∧ ξ̂ ∈ E)"),
        ("certified", 0.3, "certified with |d|, |d̂| ≤ d̄ (also ISS level ≤ c)"),
    ):
        if key in rec and rec[key].size and rec[key].any():
            ax[2].fill_between(t, 0, 1, where=rec[key], transform=ax[2].get_xaxis_transform(), alpha=alpha, label=label)
    ax[2].set_ylabel("τ (1/s)")
    ax[3].plot(t, rec["dk_norm"], label="‖ΔK‖_F")
    ax[3].set_ylabel("‖ΔK‖_F")
    ax[3].set_xlabel("t (s)")
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle(title + "\n" + CERTIFICATE_SCOPE, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _since(t: float | None) -> str:
    """Where the certified ticks run unbroken to the end of the run: from t on, or not at the last tick."""
    return "the last tick not certified" if t is None else f"all from {t:.2f} s on"


def _iss_outside(summary: dict[str, Any]) -> str:
    """The text "; μ‖d̄‖² = … > c = …" when summary.json's region says the design's disturbance bound d̄ (not this run's
    disturbance) can push the loop out of E, else "" (`fcbridge design` reports both ISS tests)."""
    iss, c = summary.get("iss_level"), summary.get("region_level")
    if summary.get("iss_inside") is not False or not isinstance(iss, float) or not isinstance(c, float):
        return ""
    return f"; μ‖d̄‖² = {iss:.3g} > c = {c:.3g}: the design's d̄ can push the loop out of E"


def _not_covered(cert: dict[str, Any]) -> str:
    """What stands between the command and the airframe that the kinematic certificate does not model."""
    plant, path = str(cert.get("plant_flown", "")), cert.get("command_path", "direct")
    parts = [] if plant.startswith("kinematic") else [f"the {plant or 'plant'} airframe and its inner loops"]
    if path != "direct":
        parts.append(f"the {path}")
    return " nor ".join(parts) or "the loop flown"


def _latency(ms: dict[str, float | None], none: str) -> str:
    """ "p50 / p99 ms", or what was not measured (summary.json holds null there)."""
    if ms["p50"] is None or ms["p99"] is None:
        return f"none ({none})"
    return f"{ms['p50']:.3f} / {ms['p99']:.3f} ms"


def print_summary(summary: dict[str, Any]) -> str:
    """A short human table of the summary."""
    rows = [
        ("plant / mode", f"{summary['plant']} / {summary['mode']}"),
        (
            "simulated / wall",
            f"{summary['duration_s']:.2f} s / {summary['wall_s']:.2f} s (×{summary['real_time_factor'] or 0:.1f})",
        ),
        ("ticks", str(summary["ticks"])),
    ]
    for key, fmt in (
        ("itae", "{:.3f}"),
        ("overshoot_pct", "{:.1f} %"),
        ("peak_time_s", "{:.2f} s"),
        ("final_abs_error_rad", "{:.4f} rad"),
    ):
        v = summary[key]
        if v:
            rows.append((key, "χ " + fmt.format(v["chi"]) + "   γ " + fmt.format(v["gamma"])))
    fc, fn = summary.get("first_certified_s"), summary.get("first_certified_nominal_s")
    rows.append(
        (
            "certified (with d)",
            f"{100 * summary['certified_fraction']:.1f} % ({_since(fc)}{_iss_outside(summary)})",
        )
    )
    rows.append(
        (
            "certified (d = 0)",
            (
                f"{100 * summary.get('certified_nominal_fraction', 0.0):.1f} % (lmi_ok "
                f"{100 * summary.get('lmi_ok_fraction', 0.0):.1f} %, sampled "
                f"{100 * summary.get('sampled_ok_fraction', 0.0):.1f} %, in E "
                f"{100 * summary.get('in_region_fraction', 0.0):.1f} %; {_since(fn)})"
            ),
        )
    )
    cert = summary.get("certificate") or {}
    if cert and not cert.get("covers_plant_flown", True):
        rows.append(("certificate", f"of the kinematic model only: it does not cover {_not_covered(cert)}"))
    rows.append(("fallback ticks", str(summary["fallback_ticks"])))
    guard = (summary.get("faults") or {}).get("stall_guard_ticks", 0)
    if guard:  # the daemon's stall guard flew these, not the controller: none of them is certified
        rows.append(("stall guard ticks", f"{guard} (wings level, not K + ΔK: uncertified)"))
    rows.append(("solve p50 / p99", _latency(summary["solve_ms"], "no stage-2 solve in this run")))
    if "stage2_ms" in summary:  # objective, solve, verification and fallback: the online step as flown
        rows.append(("stage 2 p50 / p99", _latency(summary["stage2_ms"], "no online stage-2 step in this run")))
    rows.append(("tick p50 / p99", _latency(summary["tick_ms"], "no tick in this run")))
    rows.append(("dropped packets", str(summary["dropped_packets"])))
    w = max(len(r[0]) for r in rows)
    return "\n".join(f"{k:<{w}}  {v}" for k, v in rows)
