"""`fcbridge verify RUN_DIR`: recheck a run's design and every tick's certificate flags from the folder alone.

Reads design.json and record.csv (and design-N.json for the ticks whose ``design`` column says N: the designs a
ground station's changes flew), rechecks each design (fcbridge.verify_design) and, per tick k, against its own
design, rebuilds from x̂_k, u_k, K + ΔK and the references (fcbridge.verify_math, the plant equations, numpy and
scipy only):
ξ̂_k = (−f(x̂_k, u_k), ê_k), V = ξ̂ᵀPξ̂, the continuous sector rate, the inclusion rows and ‖K + ΔK‖₂ (lmi_ok),
the sampled-data rate (sampled_ok), ξ̂ ∈ E (in_region), the two-channel ISS test with |d̂_k| ≤ d̄ (iss_ok, d̂_k
as recorded), and the flags
certified_nominal = lmi_ok ∧ sampled_ok ∧ in_region and certified = certified_nominal ∧ iss_ok. A recorded
flag that disagrees with its recomputation is a disagreement, unless the recomputed quantity lies within a
relative 1e-9 of its threshold (then it is counted as borderline). Where the folder has summary.json, what it
claims (the tick count, each flag's share, the first-certified times) must be what record.csv's flags give.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fcbridge import verify_math as vm
from fcbridge.summary import first_certified_s, read_record_csv
from fcbridge.text_input import read_json_bounded
from fcbridge.verify_design import DesignData, design_data, design_failures, design_file_name

__all__ = ["FLAGS", "VerifyReport", "report_lines", "summary_failures", "verify_run"]

FLAGS = ("lmi_ok", "sampled_ok", "in_region", "iss_ok", "certified_nominal", "certified")
_BORDER = 1e-9


@dataclass(frozen=True, slots=True)
class VerifyReport:
    """ticks checked; per flag: recorded true, recomputed true, disagreements, borderline; what failed."""

    ticks: int
    recorded: dict[str, int]
    recomputed: dict[str, int]
    disagreements: dict[str, int]
    borderline: dict[str, int]
    failures: tuple[str, ...] = field(default_factory=tuple)
    summary_compared: bool = False  # summary.json was there and its claims were compared with record.csv
    design_files: tuple[str, ...] = ("design.json",)  # the designs the ticks were rechecked against

    @property
    def ok(self) -> bool:
        return not self.failures and not any(self.disagreements.values())


def _wrap(a: float) -> float:
    """a in (−π, π]."""
    w = math.remainder(a, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


@dataclass(slots=True)
class _Tick:
    """One tick's recomputed flags and how close each verdict is to its threshold (relative)."""

    flags: dict[str, bool]
    closeness: dict[str, float]
    v: float


def _tick(d: DesignData, xhat: np.ndarray, u: np.ndarray, Ka: np.ndarray, d_hat: np.ndarray) -> _Tick:
    xi = _xi(d, xhat, u)
    L1, L2 = vm.plant_blocks(xhat, u, d.V, d.g)
    v = float(xi @ d.P @ xi)
    tau = vm.continuous_rate(L1, L2, Ka, d.P, d.T, d.G)
    KG = Ka - d.G
    rows = math.sqrt(d.c) * vm.p_norm_rows(KG, d.P) + np.abs(KG[:, :2]) @ d.d_bar
    row_margin = float(np.min(1.0 - rows / d.rate_limits))
    norm_margin = 1.0 - float(np.linalg.norm(Ka, 2)) / d.k_max
    tau_margin = (tau - d.tau_min) / max(abs(d.tau_min), 1e-300)
    rate = vm.sampled_rate(L1, L2, Ka, d.P, d.T, d.G, d.dt_s)
    s_margin = (rate - d.tau_min) / max(abs(d.tau_min), 1e-300)
    iss_margin = -math.inf
    if d.iss_inside and d.iss_beta > 0 and np.all(np.abs(d_hat) <= d.d_bar):
        M = vm.iss_matrix(L1, L2, Ka, d.P, d.T, d.G, d.iss_beta, d.mu_split)
        iss_margin = -float(np.linalg.eigvalsh(M)[-1]) / max(float(np.abs(M).max()), 1e-300)
    lmi_margin = min(tau_margin, row_margin, norm_margin + 1e-9)
    flags = {
        "lmi_ok": lmi_margin >= 0,
        "sampled_ok": s_margin >= 0,
        "in_region": v <= d.c,
        "iss_ok": iss_margin >= 0,
    }
    flags["certified_nominal"] = flags["lmi_ok"] and flags["sampled_ok"] and flags["in_region"]
    flags["certified"] = flags["certified_nominal"] and flags["iss_ok"]
    close = {"lmi_ok": abs(lmi_margin), "sampled_ok": abs(s_margin), "in_region": abs(v - d.c) / d.c}
    close["iss_ok"] = abs(iss_margin)
    close["certified_nominal"] = min(close["lmi_ok"], close["sampled_ok"], close["in_region"])
    close["certified"] = min(close["certified_nominal"], close["iss_ok"])
    return _Tick(flags, close, v)


def _row(rec: dict[str, np.ndarray], k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    d_hat = np.array([rec["dhat_chi_rad_s"][k], rec["dhat_gamma_rad_s"][k]])
    xhat = np.array([rec["xhat_chi_rad"][k], rec["xhat_gamma_rad"][k]])
    u = np.array([rec["u_k_roll_rad"][k], rec["u_k_load_factor"][k]])
    Ka = np.array([[rec[f"ka_k{i}{j}"][k] for j in range(4)] for i in range(2)])
    return xhat, u, Ka, d_hat


def _check_ticks(
    designs: dict[int, DesignData | None], rec: dict[str, np.ndarray]
) -> tuple[dict, dict, dict, dict, list[str]]:
    """Every tick against the design its ``design`` column names (``designs``: number → its region's data)."""
    n = rec["t_s"].size
    recorded = {f: int(np.sum(rec[f])) for f in FLAGS}
    recomputed = dict.fromkeys(FLAGS, 0)
    dis, border = dict.fromkeys(FLAGS, 0), dict.fromkeys(FLAGS, 0)
    failures: list[str] = []
    xi_bad = v_bad = 0
    for k in range(n):
        xhat, u, Ka, d_hat = _row(rec, k)
        d = designs[int(rec["design"][k])]
        if d is None or not (np.all(np.isfinite(xhat)) and np.all(np.isfinite(u)) and np.all(np.isfinite(Ka))):
            got = dict.fromkeys(FLAGS, False)  # no region, or a held tick: nothing may be flagged
            close = dict.fromkeys(FLAGS, math.inf)
        else:
            t = _tick(d, xhat, u, Ka, d_hat)
            got, close = t.flags, t.closeness
            xi_rec = np.array([rec[f"xi{i}"][k] for i in range(4)])
            xi_own = _xi(d, xhat, u)
            xi_bad += int(not np.allclose(xi_rec, xi_own, rtol=1e-9, atol=1e-12))
            v_bad += int(not math.isclose(float(rec["v_lyap"][k]), t.v, rel_tol=1e-9, abs_tol=1e-15))
        for f in FLAGS:
            recomputed[f] += int(got[f])
            if bool(rec[f][k]) != got[f]:
                if close[f] <= _BORDER:
                    border[f] += 1
                else:
                    dis[f] += 1
    if xi_bad:
        failures.append(f"xi: {xi_bad} ticks' ξ̂ in record.csv differ from (−f(x̂, u_k), ê) rebuilt from x̂ and u_k")
    if v_bad:
        failures.append(f"v_lyap: {v_bad} ticks' V in record.csv differ from ξ̂ᵀPξ̂ with their design's P")
    return recorded, recomputed, dis, border, failures


def _xi(d: DesignData, xhat: np.ndarray, u: np.ndarray) -> np.ndarray:
    e = d.reference - xhat
    e[0] = _wrap(float(e[0]))
    return np.concatenate([-vm.plant_rates(xhat, u, d.V, d.g), e])


def verify_run(folder: Path) -> VerifyReport:
    """Recheck a run folder (design.json, record.csv, and summary.json's claims when it is there); raises OSError or
    ValueError when they cannot be read."""
    folder = Path(folder)
    rec = read_record_csv(folder / "record.csv")
    needed = ("xhat_chi_rad", "u_k_roll_rad", "ka_k00", "dhat_chi_rad_s", "design", *FLAGS)
    missing = [c for c in needed if c not in rec]
    if missing:
        raise ValueError(f"record.csv lacks the columns {missing}: written by an fcbridge without them")
    numbers = rec["design"]
    if not np.all((numbers == np.round(numbers)) & (numbers >= -1) & (numbers < 1e6)):
        raise ValueError("record.csv's design column holds something other than design numbers")
    designs, failures = _designs(folder, {0, *(int(v) for v in np.unique(numbers))})
    kept = numbers >= 0
    if not np.all(kept):
        failures.append(f"design: {int(np.sum(~kept))} ticks flown with a design the run did not keep: not rechecked")
    recorded, recomputed, dis, border, tick_failures = _check_ticks(designs, {c: v[kept] for c, v in rec.items()})
    failures += tick_failures
    failures += [f"{f}: {dis[f]} ticks disagree with the recheck" for f in FLAGS if dis[f]]
    summary = _read_json_object(folder / "summary.json") if (folder / "summary.json").is_file() else None
    if summary is not None:
        failures += summary_failures(summary, rec)
    ticks = int(rec["t_s"].size)
    files = tuple(design_file_name(n) for n in sorted(designs))
    return VerifyReport(ticks, recorded, recomputed, dis, border, tuple(failures), summary is not None, files)


def _designs(folder: Path, numbers: set[int]) -> tuple[dict[int, DesignData | None], list[str]]:
    """Each design number's region data from its file (design_file_name), and what in those files fails its
    own recheck; raises OSError or ValueError when a file is missing or malformed."""
    designs: dict[int, DesignData | None] = {}
    failures: list[str] = []
    for n in sorted(v for v in numbers if v >= 0):
        name = design_file_name(n)
        doc = _read_json_object(folder / name)
        try:
            d = designs[n] = design_data(doc)
            own = design_failures(doc, d) if d is not None else []
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise ValueError(f"{name} malformed: {type(exc).__name__}: {exc}") from exc
        failures += own if n == 0 else [f"{name}: {m}" for m in own]
    return designs, failures


def _read_json_object(path: Path) -> dict:
    doc = read_json_bounded(path)
    if not isinstance(doc, dict):
        raise ValueError(f"{path.name} is not a JSON object")
    return doc


def _same_number(claimed: object, value: float | None) -> bool:
    if value is None or claimed is None:
        return claimed is None and value is None
    ok_type = isinstance(claimed, (int, float)) and not isinstance(claimed, bool)
    return ok_type and math.isclose(float(claimed), value, rel_tol=1e-9, abs_tol=1e-9)


def summary_failures(summary: dict, rec: dict[str, np.ndarray]) -> list[str]:
    """What summary.json claims that record.csv does not bear out: the tick count, each flag's share of the ticks
    (``<flag>_fraction``) and the times from which on every tick is certified (first_certified_s and
    first_certified_nominal_s, from the record's first tick). The flags themselves are rechecked tick by tick,
    so a claim that matches the record matches the recheck."""
    n = int(rec["t_s"].size)
    if summary.get("ticks") != n:
        return [f"summary.json claims {summary.get('ticks')!r} ticks, record.csv has {n}"]
    out = []
    for f in FLAGS:
        key, share = f"{f}_fraction", float(np.mean(rec[f])) if n else 0.0
        if key in summary and not _same_number(summary[key], share):
            out.append(f"summary.json claims {key} {summary[key]!r}, record.csv's flags give {share:.6g}")
    t = rec["t_s"] - rec["t_s"][0] if n else rec["t_s"]
    for f, key in (("certified", "first_certified_s"), ("certified_nominal", "first_certified_nominal_s")):
        if key in summary and not _same_number(summary[key], first := first_certified_s(t, rec[f])):
            out.append(f"summary.json claims {key} {summary[key]!r}, record.csv's flags give {first!r}")
    return out


def report_lines(rep: VerifyReport) -> list[str]:
    """The human report: per flag, recorded / recomputed / disagreements; then what failed."""
    lines = [
        f"ticks: {rep.ticks}, against {', '.join(rep.design_files)}",
        f"{'flag':<18} {'recorded':>9} {'recheck':>9} {'disagree':>9} {'border':>7}",
    ]
    for f in FLAGS:
        lines.append(
            f"{f:<18} {rep.recorded[f]:>9} {rep.recomputed[f]:>9} {rep.disagreements[f]:>9} {rep.borderline[f]:>7}"
        )
    lines.append(
        "summary.json: its ticks, flag shares and first-certified times compared with record.csv"
        if rep.summary_compared
        else "summary.json: absent, its claims not compared"
    )
    lines += [f"FAILED: {m}" for m in rep.failures]
    lines.append("verify: OK" if rep.ok else "verify: FAILED")
    return lines
