"""Run summaries and per-tick records on disk: summary.json fields, the CSV record and the PNG."""

from __future__ import annotations

import collections
import csv
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fcbridge.control.metrics import final_abs_error, itae, overshoot_and_peak_time
from fcbridge.control.region.certificate import SaturationRegion

__all__ = [
    "summarise",
    "response_metrics",
    "tick_statistics",
    "write_record_csv",
    "write_summary",
    "plot_record",
    "print_summary",
    "TickRecorder",
    "RECORD_COLUMNS",
    "BOOL_COLUMNS",
    "read_record_csv",
    "record_row",
    "first_certified_s",
    "CERTIFICATE_SCOPE",
    "DK_COLUMNS",
]

# ΔK applied, row-major (m, 2n) = (2, 4): dk{i}{j} = ΔK[i, j], columns (Kp | Ki)
DK_COLUMNS = tuple(f"dk{i}{j}" for i in range(2) for j in range(4))
# certified: the strict flag (lmi_ok and in_region); tau: stage 2's frozen, unsaturated rate (not a certificate);
# xi0..xi3: ξ̂ = (−f(x̂, u), ê) at the tick; v_lyap = ξ̂ᵀPξ̂ (inf without a region); sat_roll / sat_load_factor:
# a rate or value limit was active on that channel
RECORD_COLUMNS = (
    "t_s",
    "course_rad",
    "flight_path_rad",
    "roll_cmd_rad",
    "load_factor_cmd",
    "e_chi_rad",
    "e_gamma_rad",
    "tau",
    "dk_norm",
    "certified",
    "saturated",
    "fallback",
    "solve_ms",
    "tick_ms",
    "xi0",
    "xi1",
    "xi2",
    "xi3",
    "v_lyap",
    "lmi_ok",
    "in_region",
    "sat_roll",
    "sat_load_factor",
    *DK_COLUMNS,
)

BOOL_COLUMNS = ("certified", "saturated", "fallback", "lmi_ok", "in_region", "sat_roll", "sat_load_factor")
_BOOL_COLUMNS = BOOL_COLUMNS

# what the flags prove, for summaries and plots (docs/certificate.md says it at length)
CERTIFICATE_SCOPE = (
    "certified = the sector LMI with the applied gain holds at the estimated state and ξ̂ lies in E "
    "(kinematic point-mass model, continuous time, estimate taken as exact)"
)


def record_row(
    t_s: float,
    course_rad: float,
    flight_path_rad: float,
    u: Any,
    e_chi_rad: float,
    e_gamma_rad: float,
    tk: Any,
    fallback: bool,
) -> tuple:
    """One RECORD_COLUMNS row from a ControlTick `tk` (the daemon and the offline loop share it)."""
    flags = tk.flags
    xi = flags.xi if flags is not None else np.full(4, math.nan)
    sat = tk.saturated_channels if tk.saturated_channels is not None else np.zeros(2, dtype=bool)
    return (
        t_s,
        course_rad,
        flight_path_rad,
        float(u[0]),
        float(u[1]),
        e_chi_rad,
        e_gamma_rad,
        tk.tau,
        float(np.linalg.norm(tk.delta_k)),
        bool(tk.certified),
        bool(tk.saturated),
        bool(fallback),
        1e3 * tk.solve_time_s,
        1e3 * tk.tick_time_s,
        float(xi[0]),
        float(xi[1]),
        float(xi[2]),
        float(xi[3]),
        flags.v_lyap if flags is not None else math.inf,
        bool(flags is not None and flags.lmi_ok),
        bool(flags is not None and flags.in_region),
        bool(sat[0]),
        bool(sat[1]),
        *(float(v) for v in np.asarray(tk.delta_k, dtype=float).reshape(-1)),
    )


class TickRecorder:
    """The per-tick record (RECORD_COLUMNS), streamed to a CSV file so memory stays flat however long
    the run; without a file every tick is kept in memory (keep_last bounds it, and then a truncated
    record refuses to be read back rather than summarise part of a run)."""

    def __init__(self, path: Path | None = None, keep_last: int | None = None, flush_every: int = 500) -> None:
        self.path = Path(path) if path is not None else None
        self.count = 0
        self._flush_every = flush_every
        self._pending: list[tuple] = []
        self._recent: collections.deque[tuple] = collections.deque(maxlen=keep_last)
        self._fh = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.path, "w", newline="", encoding="utf-8")  # noqa: SIM115 - closed in close()
            self._writer = csv.writer(self._fh)
            self._writer.writerow(RECORD_COLUMNS)

    def append(self, row: tuple) -> None:
        """One tick, values in RECORD_COLUMNS order."""
        self.count += 1
        if self._fh is None:
            self._recent.append(row)
            return
        self._pending.append(row)
        if len(self._pending) >= self._flush_every:
            self.flush()

    def flush(self) -> None:
        if self._fh is not None and self._pending:
            self._writer.writerows(
                [[int(v) if isinstance(v, (bool, np.bool_)) else repr(float(v)) for v in r] for r in self._pending]
            )
            self._fh.flush()
            self._pending.clear()

    def close(self) -> None:
        self.flush()
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def arrays(self) -> dict[str, np.ndarray]:
        """The record as arrays: read back from the file, or the kept tail."""
        if self.path is not None:
            self.flush()
            return read_record_csv(self.path)
        rows = list(self._recent)
        if len(rows) < self.count:
            raise ValueError(
                f"record truncated: {self.count} ticks recorded, only the last {len(rows)} kept; "
                "record to a file to summarise the whole run"
            )
        cols = list(zip(*rows)) if rows else [()] * len(RECORD_COLUMNS)
        return {c: np.array(v, dtype=bool if c in _BOOL_COLUMNS else float) for c, v in zip(RECORD_COLUMNS, cols)}


def read_record_csv(path: Path) -> dict[str, np.ndarray]:
    """A record.csv back as arrays (empty arrays for a record with no rows)."""
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))[1:]
    cols = list(zip(*rows)) if rows else [()] * len(RECORD_COLUMNS)
    return {
        c: (np.array([int(x) for x in v], dtype=bool) if c in _BOOL_COLUMNS else np.array(v, dtype=float))
        for c, v in zip(RECORD_COLUMNS, cols)
    }


def first_certified_s(t: np.ndarray, certified: np.ndarray) -> float | None:
    """The time from which on every tick is certified (None if the last tick is not)."""
    if not certified.size or not certified[-1]:
        return None
    bad = np.flatnonzero(~certified)
    return float(t[0] if bad.size == 0 else t[bad[-1] + 1])


def _pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else 0.0


def response_metrics(
    t_s: np.ndarray, signals: Mapping[str, np.ndarray], final_window_s: float = 2.0
) -> dict[str, dict[str, float]]:
    """ITAE, max overshoot (%), peak time (s) and final |e| (mean over the last final_window_s) of each
    signal, with time measured from the record's first sample. t_s : (N,), each signal : (N,), N ≥ 2."""
    t = t_s - t_s[0]
    out: dict[str, dict[str, float]] = {}
    for name, sig in signals.items():
        os_pct, tp = overshoot_and_peak_time(t, sig)
        out[name] = {
            "itae": itae(t, sig),
            "overshoot_pct": os_pct,
            "peak_time_s": tp,
            "final_abs": final_abs_error(t, sig, final_window_s),
        }
    return out


def tick_statistics(rec: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Per-run shares and latencies of a record with the certified, saturated, fallback, solve_ms and
    tick_ms columns: certified and saturated fractions, fallback ticks, solve (when solved) and tick p50/p99."""
    solve = rec["solve_ms"][rec["solve_ms"] > 0]
    return {
        "certified_fraction": float(np.mean(rec["certified"])) if rec["certified"].size else 0.0,
        "saturated_fraction": float(np.mean(rec["saturated"])) if rec["saturated"].size else 0.0,
        "fallback_ticks": int(np.sum(rec["fallback"])),
        "solve_ms": {"p50": _pct(solve, 50), "p99": _pct(solve, 99)},
        "tick_ms": {"p50": _pct(rec["tick_ms"], 50), "p99": _pct(rec["tick_ms"], 99)},
    }


def summarise(
    rec: dict[str, np.ndarray],
    *,
    plant: str,
    mode: str,
    seed: int,
    wall_s: float,
    dropped_packets: int = 0,
    extra: dict[str, Any] | None = None,
    region: SaturationRegion | None = None,
) -> dict[str, Any]:
    """summary.json content from a record with the RECORD_COLUMNS arrays (one row per tick).

    certified_fraction is the strict share (lmi_ok and in_region); region_level c and iss_level μ‖d̄‖²
    come from the region the flags were checked against (None without one).
    """
    t = rec["t_s"] - rec["t_s"][0] if rec["t_s"].size else rec["t_s"]
    duration = float(t[-1]) if t.size else 0.0
    out: dict[str, Any] = {
        "plant": plant,
        "mode": mode,
        "seed": seed,
        "duration_s": duration,
        "ticks": int(t.size),
        "wall_s": wall_s,
        "real_time_factor": duration / wall_s if wall_s > 0 else None,
    }
    for key in ("itae", "overshoot_pct", "peak_time_s", "final_abs_error_rad"):
        out[key] = {}
    if t.size >= 2:
        metrics = response_metrics(rec["t_s"], {"chi": rec["e_chi_rad"], "gamma": rec["e_gamma_rad"]})
        for name, m in metrics.items():
            out["itae"][name] = m["itae"]
            out["overshoot_pct"][name] = m["overshoot_pct"]
            out["peak_time_s"][name] = m["peak_time_s"]
            out["final_abs_error_rad"][name] = m["final_abs"]
    out.update(tick_statistics(rec))
    for key in ("lmi_ok", "in_region"):
        col = rec.get(key, np.zeros(0, dtype=bool))
        out[f"{key}_fraction"] = float(np.mean(col)) if col.size else 0.0
    out["first_certified_s"] = first_certified_s(t, rec["certified"])
    out["region_level"] = region.level if region is not None else None
    out["iss_level"] = region.iss_level if region is not None and math.isfinite(region.iss_level) else None
    out["iss_inside"] = bool(region.iss_inside) if region is not None else None
    # the certificate is the kinematic model's, whatever plant flew (JSBSim: inner loops and airframe not covered)
    out["certificate"] = {
        "model": "kinematic point-mass (fcbridge.plant.FixedWingKinematic)",
        "scope": CERTIFICATE_SCOPE,
        "plant_flown": plant,
        "covers_plant_flown": plant.startswith("kinematic"),
    }
    out["dropped_packets"] = int(dropped_packets)
    if extra:
        out.update(extra)
    return out


def write_record_csv(path: Path, rec: dict[str, np.ndarray]) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(RECORD_COLUMNS)
        n = rec["t_s"].size
        for i in range(n):
            w.writerow([repr(float(rec[c][i])) if rec[c].dtype.kind == "f" else int(rec[c][i]) for c in RECORD_COLUMNS])


def write_summary(path: Path, summary: dict[str, Any]) -> None:
    path.write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n", encoding="utf-8")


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
    if "certified" in rec and rec["certified"].size:
        # shade the strictly certified ticks; the title says what that means
        ax[2].fill_between(
            t,
            0,
            1,
            where=rec["certified"],
            transform=ax[2].get_xaxis_transform(),
            alpha=0.15,
            label="certified (sector LMI ∧ ξ̂ ∈ E)",
        )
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
    fc = summary.get("first_certified_s")
    since = "never" if fc is None else f"{fc:.2f} s"
    rows.append(
        (
            "certified ticks",
            (
                f"{100 * summary['certified_fraction']:.1f} % (lmi_ok "
                f"{100 * summary.get('lmi_ok_fraction', 0.0):.1f} %, in E "
                f"{100 * summary.get('in_region_fraction', 0.0):.1f} %; all certified from "
                f"{since} on)"
            ),
        )
    )
    cert = summary.get("certificate") or {}
    if cert and not cert.get("covers_plant_flown", True):
        rows.append(("certificate", "of the kinematic model only: it does not cover this plant's inner loops"))
    rows.append(("fallback ticks", str(summary["fallback_ticks"])))
    rows.append(("solve p50 / p99", f"{summary['solve_ms']['p50']:.3f} / {summary['solve_ms']['p99']:.3f} ms"))
    rows.append(("tick p50 / p99", f"{summary['tick_ms']['p50']:.3f} / {summary['tick_ms']['p99']:.3f} ms"))
    rows.append(("dropped packets", str(summary["dropped_packets"])))
    w = max(len(r[0]) for r in rows)
    return "\n".join(f"{k:<{w}}  {v}" for k, v in rows)
