"""Choose the tracking objective's settings on the calibration cases of a sweep file (never its evaluation cases).

Every candidate (CANDIDATES, fixed before any case is flown) flies sound_K with online ΔK (the variant
sound_K+tracking_dK with the candidate's settings) on the first CASES_PER_PART calibration cases of every part
(sim.sweep.plan_cases(spec, calibration=True): the [calibration] seed stream, disjoint from the evaluation
cases'); sound_K alone flies the same cases as the reference. A candidate is admitted when, in every part, its
median certified share over the part's cases, each flag (certified, certified_nominal), is at most
SHARE_TOLERANCE below sound_K's (the evaluation's test, at half its 2 percentage points). Its score is its worst
part: the largest over the parts of the median paired relative difference of ITAE e_χ + ITAE e_γ against
sound_K (the evaluation asks for a win in every study, so the worst study is what a candidate is judged by).
The admitted candidate with the least score is written as the [compensation] table of the settings file, with
every candidate's per-part medians. Run it before the evaluation:

    python tools/calibrate_tracking.py config/evidence.toml config/tracking.toml [--workers N] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
import time
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np

from fcbridge.config import apply_overrides, config_from_dict
from sim.closed_loop import VARIANTS, Variant, fly
from sim.sweep.plan import plan_cases
from sim.sweep.spec import load_sweep

# the candidates, fixed before any case is flown: ρ_e, and the weight of the roll row of ΔK (the kinematic
# model predicts roll as flown at once; an airframe's roll loop lags it), horizon 2 s, τ margin 0.25
CANDIDATES: tuple[tuple[str, ...], ...] = tuple(
    (
        "compensation.objective=horizon",
        f"compensation.tracking_rho_error={rho}",
        f"compensation.tracking_input_weights=[{w}, 1.0]",
        "compensation.tracking_tau_margin=0.25",
    )
    for rho in ("0.01", "0.1", "1.0")
    for w in ("1.0", "10.0", "100.0", "1000.0")
)
# calibration cases per part flown for each candidate (the [calibration] stream: its first cases are the sweep's own)
CASES_PER_PART = 6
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
    spec = replace(spec, calibration=replace(spec.calibration, samples=CASES_PER_PART))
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


def part_medians(rows: list[dict[str, object]], ref_rows: list[dict[str, object]]) -> dict[str, float]:
    """Per part, the median over its cases of ITAE / ITAE(sound_K) − 1 (cases paired by part and seed)."""
    ref = {(r["part"], r["seed"]): float(r["itae"]) for r in ref_rows}
    parts: dict[str, list[float]] = {}
    for r in rows:
        parts.setdefault(str(r["part"]), []).append(float(r["itae"]) / ref[(r["part"], r["seed"])] - 1.0)
    return {p: float(np.median(v)) for p, v in parts.items()}


def _score_one(args: tuple[str, tuple[str, ...], str]) -> dict[str, object]:
    t0 = time.perf_counter()
    out = score(*args)
    out["seconds"] = time.perf_counter() - t0
    return out


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("spec")
    ap.add_argument("out", type=Path)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None, help="also write every candidate's per-case rows here")
    args = ap.parse_args(argv[1:])
    jobs = [(args.spec, (), "sound_K"), *((args.spec, c, "sound_K+tracking_dK") for c in CANDIDATES)]
    with multiprocessing.get_context("spawn").Pool(max(1, args.workers)) as pool:
        ref, *results = pool.map(_score_one, jobs, chunksize=1)
    for r in results:
        r["admitted"] = admitted(r["cases"], ref["cases"])
        r["parts"] = part_medians(r["cases"], ref["cases"])
        r["worst_part"] = max(r["parts"].values())
        medians = " ".join(f"{p} {100 * v:+.1f}%" for p, v in r["parts"].items())
        print(f"{' '.join(r['overrides'])}: {medians} ({r['seconds']:.0f} s)", flush=True)
    chosen = [r for r in results if r["admitted"]]
    if not chosen:
        print("no candidate keeps the certified share: nothing written", file=sys.stderr)
        return 1
    best = min(chosen, key=lambda r: r["worst_part"])
    text = settings_text(args.spec, ref, results, best)
    args.out.write_text(text, encoding="utf-8")
    if args.json is not None:  # every case's row, for a closer look
        args.json.write_text(json.dumps({"sound_K": ref, "candidates": results}, indent=1), encoding="utf-8")
    return 0


def settings_text(
    spec_path: str, ref: dict[str, object], results: list[dict[str, object]], best: dict[str, object]
) -> str:
    """The settings file: every candidate's per-part medians as comments, then the chosen [compensation] table."""
    ref_shares = ", ".join(f"{f} {ref[f'{f}_mean']:.4f}" for f in FLAGS)
    lines = [
        "# The tracking objective's settings, chosen by tools/calibrate_tracking.py on the calibration cases of",
        f"# {spec_path} ({CASES_PER_PART} per part; the evaluation cases were not flown): of the candidates whose",
        f"# median certified share, each flag and part, is within {SHARE_TOLERANCE} of sound_K's (its means:",
        f"# {ref_shares}), the one whose worst part (median paired ITAE e_χ + ITAE e_γ against sound_K) is best.",
        f"# Candidate: median per part ({', '.join(ref_parts(ref))}), admitted",
        *(
            f"# {' '.join(o.split('=', 1)[1] for o in r['overrides'][1:])}: "
            + " ".join(f"{100 * v:+.1f}%" for v in r["parts"].values())
            + f", {'yes' if r['admitted'] else 'no'}"
            for r in results
        ),
        "[compensation]",
        *(f"{o.split('=', 1)[0].split('.', 1)[1]} = {_toml_value(o.split('=', 1)[1])}" for o in best["overrides"]),
        "",
    ]
    return "\n".join(lines)


def _toml_value(text: str) -> str:
    """An override's value as TOML: numbers and arrays as written, anything else a quoted string."""
    try:
        tomllib.loads(f"v = {text}")
    except tomllib.TOMLDecodeError:
        return json.dumps(text)
    return text


def ref_parts(ref: dict[str, object]) -> list[str]:
    """The part names in the order their cases were flown."""
    return list(dict.fromkeys(str(r["part"]) for r in ref["cases"]))


if __name__ == "__main__":
    sys.exit(main(sys.argv))
