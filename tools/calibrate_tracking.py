"""Choose the tracking objective's settings on the calibration cases of a sweep file (never its evaluation cases).

Every candidate (objective and tracking_* settings) flies sound_K with online ΔK on every calibration case of
every part (sim.sweep.plan_cases(spec, calibration=True): the [calibration] seed stream, disjoint from the
evaluation cases'); sound_K alone flies the same cases as the reference. A candidate is admitted when, in every
part, its median certified share over the part's cases, each flag (certified, certified_nominal), is at most
SHARE_TOLERANCE below sound_K's (the evaluation's test, at half its 2 percentage points); of the admitted candidates the one with the least Σ_cases (ITAE e_χ + ITAE e_γ) is written as the
[compensation] table of the settings file, with every candidate's score. Run it before the evaluation:

    python tools/calibrate_tracking.py config/evidence.toml config/tracking.toml
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from fcbridge.config import apply_overrides, config_from_dict
from sim.closed_loop import VARIANTS, Variant, fly
from sim.sweep.plan import plan_cases
from sim.sweep.spec import load_sweep

# the candidates, fixed before any case is flown
CANDIDATES: tuple[tuple[str, ...], ...] = (
    *(
        (
            "compensation.objective=horizon",
            "compensation.tracking_trust_region=0.0",
            f"compensation.tracking_tau_margin={m}",
        )
        for m in ("0.0", "0.25", "0.5", "1.0")
    ),
    *(
        (
            "compensation.objective=cost_to_go",
            "compensation.tracking_trust_region=0.0",
            f"compensation.tracking_tau_margin={m}",
        )
        for m in ("0.0", "0.5")
    ),
)
# the certified share (each flag) a candidate may lose against sound_K, as a fraction of ticks
SHARE_TOLERANCE = 0.01
FLAGS = ("certified", "certified_nominal")


def candidate_variant(variant: str, candidate: tuple[str, ...]) -> Variant:
    """The variant flying the candidate's settings: its own overrides (a pinned objective) first, the candidate's
    last, so the candidate's objective is the one flown."""
    base = VARIANTS[variant]
    return replace(base, overrides=(*base.overrides, *candidate))


def score(spec_path: str, candidate: tuple[str, ...], variant: str = "sound_K+tracking_dK") -> dict[str, object]:
    """Σ (ITAE e_χ + ITAE e_γ) and the mean certified shares of the variant with the candidate's settings over the
    calibration cases, and the per-case rows."""
    spec = load_sweep(spec_path)
    flown = candidate_variant(variant, candidate)
    rows = []
    for case in plan_cases(spec, calibration=True):
        cfg = config_from_dict(apply_overrides(case.part.base_data, list(case.overrides)))
        run = fly(cfg, flown, plant=case.part.plant)
        m, rec = run.metrics, run.record
        row = {"part": case.part.name, "seed": case.seed, "itae": m["e_chi"]["itae"] + m["e_gamma"]["itae"]}
        row.update({f: float(np.mean(getattr(rec, f))) for f in FLAGS})
        rows.append(row)
    out: dict[str, object] = {"overrides": list(candidate), "itae_sum": float(sum(r["itae"] for r in rows))}
    out.update({f"{f}_mean": float(np.mean([r[f] for r in rows])) for f in FLAGS})
    out["cases"] = rows
    return out


def _medians(rows: list[dict[str, object]], flag: str) -> dict[str, float]:
    parts = dict.fromkeys(str(r["part"]) for r in rows)
    return {p: float(np.median([r[flag] for r in rows if r["part"] == p])) for p in parts}


def admitted(rows: list[dict[str, object]], ref_rows: list[dict[str, object]]) -> bool:
    """Whether every part's median certified share (each flag) is at most SHARE_TOLERANCE below the reference's."""
    for f in FLAGS:
        mine, ref = _medians(rows, f), _medians(ref_rows, f)
        if any(mine[p] < ref[p] - SHARE_TOLERANCE for p in ref):
            return False
    return True


def main(argv: list[str]) -> int:
    spec_path, out = argv[1], Path(argv[2])
    ref = score(spec_path, (), "sound_K")
    results = []
    for cand in CANDIDATES:
        t0 = time.perf_counter()
        r = score(spec_path, cand)
        r["admitted"] = admitted(r["cases"], ref["cases"])
        results.append(r)
        shares = " ".join(f"{f} {r[f'{f}_mean']:.4f}" for f in FLAGS)
        print(f"{' '.join(cand)}: Σ ITAE {r['itae_sum']:.3f}, {shares} ({time.perf_counter() - t0:.0f} s)", flush=True)
    chosen = [r for r in results if r["admitted"]]
    if not chosen:
        print("no candidate keeps the certified share: nothing written", file=sys.stderr)
        return 1
    best = min(chosen, key=lambda r: r["itae_sum"])
    ref_shares = ", ".join(f"{f} {ref[f'{f}_mean']:.4f}" for f in FLAGS)
    lines = [
        "# The tracking objective's settings, chosen by tools/calibrate_tracking.py on the calibration cases of",
        f"# {spec_path} (the evaluation cases were not flown): the least Σ ITAE e_χ + ITAE e_γ of sound_K with",
        f"# online ΔK among the candidates whose median certified share, each flag and part, is within {SHARE_TOLERANCE}",
        f"# of sound_K's (its means: {ref_shares}). Candidate: Σ ITAE, mean certified, mean certified_nominal, admitted",
        *(
            f"# {' '.join(r['overrides'])}: {r['itae_sum']:.4f}, {r['certified_mean']:.4f}, "
            f"{r['certified_nominal_mean']:.4f}, {'yes' if r['admitted'] else 'no'}"
            for r in results
        ),
        "[compensation]",
        *(f"{o.split('=')[0].split('.')[1]} = {json.dumps(_value(o.split('=')[1]))}" for o in best["overrides"]),
        "",
    ]
    out.write_text("\n".join(lines), encoding="utf-8")
    (out.with_suffix(".json")).write_text(
        json.dumps({"sound_K": ref, "candidates": results}, indent=1), encoding="utf-8"
    )
    return 0


def _value(text: str) -> object:
    try:
        return float(text)
    except ValueError:
        return text


if __name__ == "__main__":
    sys.exit(main(sys.argv))
