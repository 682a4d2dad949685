"""Calibration: the runs that tune a sweep's calibrated variants on calibration cases, and the overrides they yield.

Three calibrations, named by Variant.calibration:

- ``mean_dK`` (sound_K+mean_dK): sound_K+online_dK flies every calibration case of the part; the constant
  ΔK is the time-mean of the online ΔK over all their ticks, ΔK̄ = Σ_r Σ_k ΔK_r,k / Σ_r N_r : (m, 2n),
  flown as ``controller.delta_k_fixed`` with compensation "fixed";
- ``mean_tracking_dK`` (sound_K+mean_tracking_dK): the same with sound_K+tracking_dK flown (the online ΔK of
  the error-dependent stage-2 objective);
- ``tuned_PID`` (tuned_decoupled_PID): decoupled_PID flies every calibration case for each (ω_n, ζ) of the
  [calibration] grid and the part's configured pair; the pair with the least Σ_cases (ITAE e_χ + ITAE e_γ)
  is flown as ``baseline.omega_n``, ``baseline.zeta`` (ties go to the earlier candidate, the configured
  pair first). A candidate is admissible only under the sound K's own bound ‖K‖₂ ≤ design.k_max, on every
  calibration case and at the largest airspeed the part declares (K = (V/g)(2ζω_n I | ω_n² I) grows with V).

The calibration cases come from the calibration seed stream (sim.sweep.seeds), never an evaluation case's.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fcbridge.config import BaselineConfig, Config, apply_overrides, config_from_dict
from fcbridge.gains import decoupled_gains, plant_from_config
from sim.closed_loop import VARIANTS
from sim.sweep.plan import PART_COLUMN, Case, RunSpec, plan_cases, run_id
from sim.sweep.plan import table_columns as _table_columns
from sim.sweep.seeds import drawn
from sim.sweep.spec import SweepPart, SweepSpec, _toml_literal

__all__ = [
    "FLOWN",
    "DELTA_K_COLUMNS",
    "CalibrationError",
    "CalibrationRun",
    "Calibration",
    "calibration_columns",
    "pid_candidates",
    "plan_calibration",
    "calibrate",
    "calibration_json",
]

# the variant each calibration flies on the calibration cases
FLOWN = {"mean_dK": "sound_K+online_dK", "mean_tracking_dK": "sound_K+tracking_dK", "tuned_PID": "decoupled_PID"}
#: the methods that hold a flown variant's time-mean ΔK fixed
MEAN_DK_METHODS = ("mean_dK", "mean_tracking_dK")
_M, _N2 = 2, 4  # ΔK : (m, 2n)
DELTA_K_COLUMNS = tuple(f"delta_k_mean_{i}{j}" for i in range(_M) for j in range(_N2))
_OBJECTIVE = "sum over the calibration cases of ITAE e_chi + ITAE e_gamma"


class CalibrationError(RuntimeError):
    """No calibrated value exists: every run (or every admissible candidate) of a calibration failed."""


@dataclass(frozen=True, slots=True)
class CalibrationRun:
    """One calibration run: the RunSpec a worker flies, the variant it calibrates, and the trial overrides
    (a tuned PID's candidate (ω_n, ζ); empty for mean_dK)."""

    run: RunSpec
    calibrates: str
    trial: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class Calibration:
    """The result: overrides : {(part, variant): overrides appended to its evaluation runs}, and
    document: calibration.json (the overrides with what produced them)."""

    overrides: dict[tuple[str, str], tuple[str, ...]]
    document: dict[str, Any]


def calibration_columns(spec: SweepSpec) -> list[str]:
    """calibration.csv columns: results.csv's run keys, then what the run calibrates and its trial overrides,
    the inputs, the metrics, and the ticks and time-mean ΔK a mean_dK calibration uses."""
    cols = _table_columns(spec)
    at = cols.index(PART_COLUMN) + 1 if spec.multipart else cols.index("run_id") + 1
    cols[at:at] = ["calibrates", "trial"]
    end = cols.index("error")
    cols[end:end] = ["ticks", *DELTA_K_COLUMNS]
    return cols


def _case_config(part: SweepPart, overrides: Sequence[str]) -> Config:
    return config_from_dict(apply_overrides(part.base_data, overrides))


def _fixed_config(part: SweepPart, extra: Sequence[str] = ()) -> Config:
    """The part's base with its [set] overrides (and extra)."""
    return _case_config(part, [f"{k}={_toml_literal(v)}" for k, v in part.fixed] + list(extra))


def _airspeed_max(part: SweepPart) -> float:
    """The largest airspeed a case of the part can fly (its grid, its range's rounded upper end, or fixed)."""
    key = "scenario.airspeed_m_s"
    for k, values in part.grid:
        if k == key:
            return float(max(values))
    for k, _, hi in part.random:
        if k == key:
            return drawn(hi)
    return _fixed_config(part).scenario.airspeed_m_s


def _k_norm(config: Config, omega_n: float, zeta: float) -> float:
    """‖K‖₂ of the decoupled PID (ω_n, ζ) at the config's trim."""
    K = decoupled_gains(BaselineConfig(zeta=zeta, omega_n=omega_n), plant_from_config(config))
    return float(np.linalg.norm(K, 2))


def pid_candidates(
    spec: SweepSpec, part: SweepPart, cases: Sequence[Case]
) -> tuple[list[tuple[float, float, float]], list[tuple[float, float, float]]]:
    """(admissible, excluded) (ω_n, ζ, max ‖K‖₂) of the tuned PID in search order: the part's configured
    pair, then the [calibration] grid (ω_n major); admissible: ‖K‖₂ ≤ design.k_max on every calibration case
    and at the part's largest airspeed."""
    if spec.calibration is None:
        raise ValueError("pid_candidates: the sweep has no [calibration] table")
    configured = _fixed_config(part).baseline
    pairs = [(configured.omega_n, configured.zeta)]
    pairs += [(w, z) for w in spec.calibration.pid_omega_n for z in spec.calibration.pid_zeta]
    configs = [_case_config(part, c.overrides) for c in cases]
    configs.append(_fixed_config(part, [f"scenario.airspeed_m_s={_airspeed_max(part)!r}"]))
    admissible: list[tuple[float, float, float]] = []
    excluded: list[tuple[float, float, float]] = []
    for w, z in dict.fromkeys(pairs):
        norms = [(_k_norm(c, w, z), c.design.k_max) for c in configs]
        worst = max(n for n, _ in norms)
        (admissible if all(n <= k_max for n, k_max in norms) else excluded).append((w, z, worst))
    return admissible, excluded


def _trial(omega_n: float, zeta: float) -> tuple[str, ...]:
    return (f"baseline.omega_n={omega_n!r}", f"baseline.zeta={zeta!r}")


def plan_calibration(spec: SweepSpec) -> list[CalibrationRun]:
    """Every calibration run in a fixed order: parts, calibrated variants, candidates, cases."""
    if not spec.calibrated_variants:
        return []
    cases = plan_cases(spec, calibration=True)
    runs: list[CalibrationRun] = []
    for part in spec.parts:
        mine = [c for c in cases if c.part.name == part.name]
        for variant in spec.calibrated_variants:
            flown = VARIANTS[FLOWN[variant.calibration or ""]]
            if variant.calibration in MEAN_DK_METHODS:
                trials: list[tuple[str, ...]] = [()]
            else:
                trials = [_trial(w, z) for w, z, _ in pid_candidates(spec, part, mine)[0]]
            for trial in trials:
                for case in mine:
                    overrides = case.overrides + flown.overrides + trial
                    run = RunSpec(
                        run_index=len(runs),
                        case_index=case.case_index,
                        run_id=run_id(spec, part, flown, overrides, calibration=True),
                        variant=flown,
                        plant=part.plant,
                        base_data=part.base_data,
                        overrides=overrides,
                        inputs=case.inputs,
                        converged_rad=math.radians(spec.converged_deg),
                        part=part.name,
                    )
                    runs.append(CalibrationRun(run, variant.name, trial))
    return runs


def _mean_dk(rows: Sequence[Mapping[str, str]]) -> tuple[np.ndarray, int, int]:
    """(ΔK̄ : (m, 2n), ticks, runs used): the tick-weighted mean of the runs' time-means, runs with errors left out."""
    ok = [r for r in rows if not r["error"]]
    if not ok:
        raise CalibrationError("every sound_K+online_dK calibration run failed: no mean ΔK (see calibration.csv)")
    ticks = np.array([int(r["ticks"]) for r in ok], dtype=float)
    means = np.array([[float(r[c]) for c in DELTA_K_COLUMNS] for r in ok]).reshape(len(ok), _M, _N2)
    return (ticks[:, None, None] * means).sum(axis=0) / ticks.sum(), int(ticks.sum()), len(ok)


def _itae(rows: Sequence[Mapping[str, str]]) -> float | None:
    """Σ (ITAE e_χ + ITAE e_γ) over the rows; None if any run failed (a candidate must fly every case)."""
    if any(r["error"] for r in rows):
        return None
    return float(sum(float(r["e_chi_itae"]) + float(r["e_gamma_itae"]) for r in rows))


def calibrate(spec: SweepSpec, plan: Sequence[CalibrationRun], rows: Mapping[str, Mapping[str, str]]) -> Calibration:
    """The calibrated overrides of every (part, calibrated variant) from the calibration rows (by run id,
    as results.csv cells: a fresh and a resumed sweep compute the same values from the same text)."""
    if spec.calibration is None:
        raise ValueError("calibrate: the sweep has no [calibration] table")
    overrides: dict[tuple[str, str], tuple[str, ...]] = {}
    parts: dict[str, dict[str, Any]] = {}
    for part in spec.parts:
        doc: dict[str, Any] = {}
        for variant in spec.calibrated_variants:
            mine = [c for c in plan if c.run.part == part.name and c.calibrates == variant.name]
            entry: dict[str, Any] = {"calibration": variant.calibration, "flown": FLOWN[variant.calibration or ""]}
            if variant.calibration in MEAN_DK_METHODS:
                dk, ticks, used = _mean_dk([rows[c.run.run_id] for c in mine])
                value = dk.tolist()
                ov: tuple[str, ...] = (f"controller.delta_k_fixed={_toml_literal(value)}",)
                entry.update(
                    runs=len(mine),
                    failed=len(mine) - used,
                    ticks=ticks,
                    delta_k_fixed=value,
                    delta_k_norm_2=float(np.linalg.norm(dk, 2)),
                )
            else:
                cases = plan_cases(spec, calibration=True)
                admissible, excluded = pid_candidates(spec, part, [c for c in cases if c.part.name == part.name])
                scored = []
                for w, z, k in admissible:
                    trial = _trial(w, z)
                    cost = _itae([rows[c.run.run_id] for c in mine if c.trial == trial])
                    scored.append({"omega_n": w, "zeta": z, "k_norm_2_max": k, "itae": cost})
                finite = [s for s in scored if s["itae"] is not None]
                if not finite:
                    raise CalibrationError(
                        f"part {part.name}: no (omega_n, zeta) candidate of tuned_decoupled_PID flew every "
                        "calibration case (see calibration.csv)"
                    )
                best = min(finite, key=lambda s: s["itae"])  # min keeps the first of equals
                ov = _trial(best["omega_n"], best["zeta"])
                base = _fixed_config(part).baseline
                configured = [s for s in scored if (s["omega_n"], s["zeta"]) == (base.omega_n, base.zeta)]
                entry.update(
                    objective=_OBJECTIVE,
                    # the configured pair's score (None if it breaks the ‖K‖₂ bound: then it was not flown)
                    configured=configured[0] if configured else None,
                    chosen=best,
                    candidates=scored,
                    excluded=[{"omega_n": w, "zeta": z, "k_norm_2_max": k} for w, z, k in excluded],
                )
            entry["overrides"] = list(ov)
            overrides[(part.name, variant.name)] = ov
            doc[variant.name] = entry
        parts[part.name] = doc
    document = {"format": 1, "calibration": dataclasses.asdict(spec.calibration), "parts": parts}
    return Calibration(overrides=overrides, document=document)


def calibration_json(calibration: Calibration) -> str:
    """calibration.json's text: the same bytes for the same calibration, whichever executor ran it."""
    return json.dumps(calibration.document, indent=2, ensure_ascii=False) + "\n"
