"""Run summaries and per-tick records on disk: summary.json fields, the CSV record and the PNG.

Module length: the record's columns, its row builder, its streaming writer and its bounded reader are one format
and stay together, beside the summary computed from it."""

from __future__ import annotations

import collections
import csv
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fcbridge.control.metrics import response_metrics
from fcbridge.control.region.certificate import SaturationRegion

__all__ = [
    "summarise",
    "tick_statistics",
    "write_record_csv",
    "write_summary",
    "TickRecorder",
    "RECORD_COLUMNS",
    "BOOL_COLUMNS",
    "TIMING_COLUMNS",
    "read_record_csv",
    "record_row",
    "first_certified_s",
    "CERTIFICATE_SCOPE",
    "certificate_scope",
    "DK_COLUMNS",
    "KA_COLUMNS",
]

# ΔK applied, row-major (m, 2n) = (2, 4): dk{i}{j} = ΔK[i, j], columns (Kp | Ki)
DK_COLUMNS = tuple(f"dk{i}{j}" for i in range(2) for j in range(4))
# K + ΔK applied at tick k, row-major: ka_k{i}{j} = (K + ΔK)[i, j] (the gain the flags are checked for)
KA_COLUMNS = tuple(f"ka_k{i}{j}" for i in range(2) for j in range(4))
# Row k is tick k. Its inputs: x̂_k (xhat_chi_rad, xhat_gamma_rad; also course_rad, flight_path_rad) and u_k, the
# command held while x̂_k was measured (u_k_roll_rad, u_k_load_factor); ξ̂_k = (−f(x̂_k, u_k), ê_k) (xi0..xi3).
# Its output: u_{k+1} = roll_cmd_rad, load_factor_cmd, the command tick k sends.
# certified: the certificate with the disturbance bound (certified_nominal, and the design's ISS level with d and
# d̂ as separate channels ≤ c, and the ISS LMI at this tick's J); certified_nominal: with d = 0 (lmi_ok, sampled_ok
# and in_region); dhat_*: the estimate's disturbance d̂_k = ẋ̂_k − f(x̂_k, u_k), which certified needs ≤ d̄; sector_tau: the continuous sector rate of K + ΔK at (x̂_k, u_k); sampled_rate: the rate of the
# sampled-data (zero-order-hold) sector LMI at dt; tau: stage 2's frozen, unsaturated rate (not a certificate);
# v_lyap = ξ̂ᵀPξ̂ (inf without a region); sat_roll / sat_load_factor: a rate or value limit was active on that
# channel; solve_ms: stage 2's solver call, stage2_ms: its whole step (objective, solve, verification, fallback;
# 0 where nothing was timed), tick_ms: the whole tick; design: which of the run folder's designs the flags were
# checked against (0: design.json, n: design-n.json; a ground station's change flies a new one). Floats are
# written with repr (exact round trip).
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
    "stage2_ms",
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
    "certified_nominal",
    "sampled_ok",
    "iss_ok",
    "sector_tau",
    "sampled_rate",
    "xhat_chi_rad",
    "xhat_gamma_rad",
    "u_k_roll_rad",
    "u_k_load_factor",
    *KA_COLUMNS,
    "dhat_chi_rad_s",
    "dhat_gamma_rad_s",
    "design",
)

BOOL_COLUMNS = (
    "certified",
    "saturated",
    "fallback",
    "lmi_ok",
    "in_region",
    "sat_roll",
    "sat_load_factor",
    "certified_nominal",
    "sampled_ok",
    "iss_ok",
)
TIMING_COLUMNS = ("solve_ms", "stage2_ms", "tick_ms")  # wall clock: they vary with load, the rest follows the seed

# what the flags prove, for summaries and plots (docs/certificate.md says it at length)
CERTIFICATE_SCOPE = (
    "certified_nominal = with d = 0, the sector LMI (continuous and sampled at dt) with the applied gain holds at "
    "the estimated state and ξ̂ lies in E; certified = also under |d|, |d̂| ≤ d̄ (the ISS level ≤ c) "
    "(kinematic point-mass model, estimate taken as exact)"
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
    design: int,
) -> tuple:
    """One RECORD_COLUMNS row from a ControlTick `tk`, its flags checked against the run's design number `design`."""
    flags = tk.flags
    xi = flags.xi if flags is not None else np.full(4, math.nan)
    sat = tk.saturated_channels if tk.saturated_channels is not None else np.zeros(2, dtype=bool)
    u_k = tk.u_held if tk.u_held is not None else np.full(2, math.nan)
    ka = tk.k_applied if tk.k_applied is not None else np.full((2, 4), math.nan)
    d_hat = flags.d_hat if flags is not None and flags.d_hat is not None else np.full(2, math.nan)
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
        1e3 * tk.stage2_time_s,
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
        bool(flags is not None and flags.certified_nominal),
        bool(flags is not None and flags.sampled_ok),
        bool(flags is not None and flags.iss_ok),
        flags.sector_tau if flags is not None else -math.inf,
        flags.sampled_rate if flags is not None else -math.inf,
        course_rad,
        flight_path_rad,
        float(u_k[0]),
        float(u_k[1]),
        *(float(v) for v in np.asarray(ka, dtype=float).reshape(-1)),
        *(float(v) for v in d_hat),
        float(design),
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
        return {c: np.array(v, dtype=bool if c in BOOL_COLUMNS else float) for c, v in zip(RECORD_COLUMNS, cols)}


#: rows of record.csv converted to arrays at a time (the strings of one chunk: ≈ 35 MB)
_RECORD_CHUNK = 8192


def read_record_csv(path: Path) -> dict[str, np.ndarray]:
    """A record.csv back as arrays, one per column its header names (empty arrays for a record with no rows).

    A run folder is outside input: ValueError for a file without a header or with a repeated column name, a
    row whose field count is not the header's (a torn or edited file: reading it by position would shift
    every later column), a value that is not a number, or a flag column holding anything but 0 and 1; and for a
    path that is not a regular file (a device such as /dev/zero would be read without end).

    Rows are converted _RECORD_CHUNK at a time, so reading needs about the arrays' own memory (≈ 330 bytes a tick)
    and not the text's as Python strings (≈ 4 kB a tick: a day's flight at 100 Hz would need ≈ 36 GB).
    """
    if path.exists() and not path.is_file():
        raise ValueError(f"{path.name} is not a regular file")
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if not header:
                raise ValueError(f"{path.name} is empty: no header row")
            if len(set(header)) != len(header):
                raise ValueError(f"{path.name}: the header repeats a column name")
            chunks: list[dict[str, np.ndarray]] = []
            rows: list[list[str]] = []
            for line, row in enumerate(reader, start=2):
                if len(row) != len(header):
                    raise ValueError(f"{path.name} line {line}: {len(row)} fields, the header has {len(header)}")
                rows.append(row)
                if len(rows) == _RECORD_CHUNK:
                    chunks.append(_record_columns(path, header, rows))
                    rows = []
            if rows or not chunks:
                chunks.append(_record_columns(path, header, rows))
    except (csv.Error, UnicodeDecodeError) as exc:
        raise ValueError(f"{path.name}: not a CSV text file ({exc})") from None
    if len(chunks) == 1:
        return chunks[0]
    return {c: np.concatenate([ch[c] for ch in chunks]) for c in header}


def _record_columns(path: Path, header: list[str], rows: list[list[str]]) -> dict[str, np.ndarray]:
    """Rows of record.csv (each of the header's length) as one array per column."""
    cols = list(zip(*rows)) if rows else [()] * len(header)
    out: dict[str, np.ndarray] = {}
    for c, v in zip(header, cols):
        try:
            out[c] = _flag_column(v) if c in BOOL_COLUMNS else np.array(v, dtype=float)
        except ValueError as exc:
            raise ValueError(f"{path.name} column {c}: {exc}") from None
    return out


def _flag_column(values: tuple[str, ...]) -> np.ndarray:
    bad = [x for x in values if x not in ("0", "1")]
    if bad:
        raise ValueError(f"a flag must be 0 or 1, got {bad[0]!r}")
    return np.array([x == "1" for x in values], dtype=bool)


def first_certified_s(t: np.ndarray, certified: np.ndarray) -> float | None:
    """The time from which on every tick is certified (None if the last tick is not)."""
    if not certified.size or not certified[-1]:
        return None
    bad = np.flatnonzero(~certified)
    return float(t[0] if bad.size == 0 else t[bad[-1] + 1])


def _pct(a: np.ndarray, q: float) -> float | None:
    """The q-th percentile of a, None when a is empty (no value was measured: not 0)."""
    return float(np.percentile(a, q)) if a.size else None


def tick_statistics(rec: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Per-run shares and latencies of a record with the certified, saturated, fallback, solve_ms and tick_ms
    columns: certified and saturated fractions, fallback ticks, solve (when solved), stage-2 step (if recorded)
    and tick p50/p99 (None where nothing was measured: no solve with stage 2 off, no tick in a run this short)."""
    solve = rec["solve_ms"][rec["solve_ms"] > 0]
    stage2 = rec["stage2_ms"][rec["stage2_ms"] > 0] if "stage2_ms" in rec else None
    return {
        "certified_fraction": float(np.mean(rec["certified"])) if rec["certified"].size else 0.0,
        # with d = 0 (absent from a record without the column)
        **(
            {"certified_nominal_fraction": float(np.mean(nominal)) if nominal.size else 0.0}
            if (nominal := rec.get("certified_nominal")) is not None
            else {}
        ),
        "saturated_fraction": float(np.mean(rec["saturated"])) if rec["saturated"].size else 0.0,
        "fallback_ticks": int(np.sum(rec["fallback"])),
        "solve_ms": {"p50": _pct(solve, 50), "p99": _pct(solve, 99)},
        **({} if stage2 is None else {"stage2_ms": {"p50": _pct(stage2, 50), "p99": _pct(stage2, 99)}}),
        "tick_ms": {"p50": _pct(rec["tick_ms"], 50), "p99": _pct(rec["tick_ms"], 99)},
    }


def certificate_scope(plant: str, command_path: str) -> dict[str, Any]:
    """summary.json's "certificate": the kinematic model's, whatever plant flew, so it covers the loop flown only
    for the kinematic plant flown directly (JSBSim's airframe and inner loops, an autopilot's pitch loop: not)."""
    return {
        "model": "kinematic point-mass (fcbridge.plant.FixedWingKinematic)",
        "scope": CERTIFICATE_SCOPE,
        "plant_flown": plant,
        "command_path": command_path,
        "covers_plant_flown": plant.startswith("kinematic") and command_path == "direct",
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
    command_path: str = "direct",
) -> dict[str, Any]:
    """summary.json content from a record with the RECORD_COLUMNS arrays (one row per tick).

    command_path: what stands between the command and the plant: "direct" (flown as commanded, the model's
    assumption), else a name such as "ardupilot pitch loop"; the certificate covers the loop flown only for
    the kinematic plant flown directly.

    certified_fraction is the share certified under the disturbance bound, certified_nominal_fraction the share
    certified with d = 0 (lmi_ok, sampled_ok and in_region); region_level c and iss_level μ‖d̄‖² come from the
    region the flags were checked against (None without one).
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
    metrics = (
        response_metrics(rec["t_s"], {"chi": rec["e_chi_rad"], "gamma": rec["e_gamma_rad"]}) if t.size >= 2 else {}
    )
    for key in ("itae", "overshoot_pct", "peak_time_s", "final_abs_error_rad"):
        field = "final_abs" if key == "final_abs_error_rad" else key  # response_metrics' name for it
        out[key] = {name: m[field] for name, m in metrics.items()}
    out.update(tick_statistics(rec))
    for key in ("certified_nominal", "sampled_ok", "iss_ok", "lmi_ok", "in_region"):
        col = rec.get(key, np.zeros(0, dtype=bool))
        out[f"{key}_fraction"] = float(np.mean(col)) if col.size else 0.0
    out["first_certified_s"] = first_certified_s(t, rec["certified"])
    nominal = rec.get("certified_nominal", np.zeros(0, dtype=bool))
    out["first_certified_nominal_s"] = first_certified_s(t, nominal) if nominal.size else None
    out["region_level"] = region.level if region is not None else None
    out["iss_level"] = region.iss_level if region is not None and math.isfinite(region.iss_level) else None
    out["iss_inside"] = bool(region.iss_inside) if region is not None else None
    out["certificate"] = certificate_scope(plant, command_path)
    out["dropped_packets"] = int(dropped_packets)
    if extra:
        out.update(extra)
    return out


def write_record_csv(path: Path, rec: dict[str, np.ndarray]) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(RECORD_COLUMNS)
        for i in range(rec["t_s"].size):
            w.writerow([repr(float(rec[c][i])) if rec[c].dtype.kind == "f" else int(rec[c][i]) for c in RECORD_COLUMNS])


def write_summary(path: Path, summary: dict[str, Any]) -> None:
    path.write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n", encoding="utf-8")
