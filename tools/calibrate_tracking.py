"""Choose the tracking objective's settings on the calibration cases of a sweep file (never its evaluation cases).

Every candidate (objective and tracking_* settings) flies sound_K with online ΔK on every calibration case of
every part (sim.sweep.plan_cases(spec, calibration=True): the [calibration] seed stream, disjoint from the
evaluation cases'); the candidate with the least Σ_cases (ITAE e_χ + ITAE e_γ) is written as the [compensation]
table of the settings file, with every candidate's score. Run it before the evaluation:

    python tools/calibrate_tracking.py config/evidence.toml config/tracking.toml
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from fcbridge.config import apply_overrides, config_from_dict
from sim.closed_loop import VARIANTS, fly
from sim.sweep import load_sweep
from sim.sweep.plan import plan_cases

# the candidates, fixed before any case is flown
CANDIDATES: tuple[tuple[str, ...], ...] = (
    ("compensation.objective=horizon", "compensation.tracking_trust_region=0.0"),
    ("compensation.objective=horizon", "compensation.tracking_trust_region=0.5"),
    ("compensation.objective=cost_to_go", "compensation.tracking_trust_region=0.0"),
)


def score(spec_path: str, candidate: tuple[str, ...]) -> tuple[float, list[dict[str, object]]]:
    """Σ (ITAE e_χ + ITAE e_γ) of the candidate over the calibration cases, and the per-case rows."""
    spec = load_sweep(spec_path)
    rows = []
    for case in plan_cases(spec, calibration=True):
        cfg = config_from_dict(apply_overrides(case.part.base_data, [*case.overrides, *candidate]))
        m = fly(cfg, VARIANTS["sound_K+online_dK"], plant=case.part.plant).metrics
        rows.append({"part": case.part.name, "seed": case.seed, "itae": m["e_chi"]["itae"] + m["e_gamma"]["itae"]})
    return float(sum(r["itae"] for r in rows)), rows


def main(argv: list[str]) -> int:
    spec_path, out = argv[1], Path(argv[2])
    results = []
    for cand in CANDIDATES:
        t0 = time.perf_counter()
        total, rows = score(spec_path, cand)
        results.append({"overrides": list(cand), "itae_sum": total, "cases": rows})
        print(f"{' '.join(cand)}: Σ ITAE {total:.3f} ({len(rows)} cases, {time.perf_counter() - t0:.0f} s)", flush=True)
    best = min(results, key=lambda r: r["itae_sum"])
    lines = [
        "# The tracking objective's settings, chosen by tools/calibrate_tracking.py on the calibration cases of",
        f"# {spec_path} (Σ ITAE e_χ + ITAE e_γ of sound_K with online ΔK; the evaluation cases were not flown).",
        *(f"# {' '.join(r['overrides'])}: {r['itae_sum']:.4f}" for r in results),
        "[compensation]",
        *(f"{o.split('=')[0].split('.')[1]} = {json.dumps(_value(o.split('=')[1]))}" for o in best["overrides"]),
        "",
    ]
    out.write_text("\n".join(lines), encoding="utf-8")
    (out.with_suffix(".json")).write_text(json.dumps(results, indent=1), encoding="utf-8")
    return 0


def _value(text: str) -> object:
    try:
        return float(text)
    except ValueError:
        return text


if __name__ == "__main__":
    sys.exit(main(sys.argv))
