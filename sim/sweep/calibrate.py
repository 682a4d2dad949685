"""Calibration: the runs that tune a sweep's calibrated variants on calibration cases, and the overrides they yield.

Three calibrations, named by Variant.calibration:

- ``mean_dK`` (sound_K+mean_dK, and any variant with Variant.mean_of): its online variant (mean_of) flies
  every calibration case of the part; the constant ΔK is the time-mean of the online ΔK over all the ticks of
  the runs that had a region (a run without one never compensates: its ΔK ≈ 0 would dilute the mean),
  ΔK̄ = Σ_r Σ_k ΔK_r,k / Σ_r N_r : (m, 2n), flown as ``controller.delta_k_fixed`` with compensation "fixed".
- ``tuned_PID`` (tuned_decoupled_PID): scheduled_decoupled_PID flies every calibration case for each (ω_n, ζ)
  of the [calibration] grid and the part's configured pair; the pair with the least Σ_cases (ITAE e_χ + ITAE
  e_γ) is flown as ``baseline.omega_n``, ``baseline.zeta`` (ties go to the earlier candidate, the configured
  pair first). Scheduled over airspeed as the sound K is: at each case's V, ω_n is lowered to the largest that
  keeps ‖K‖₂ ≤ design.k_max there (sim.sweep.schedule), so every candidate keeps the sound K's bound.
- ``tuned_LQR`` (tuned_lqr_PI): lqr_PI flies every calibration case for each ``lqr.error_max_deg`` of
  [calibration] lqr_error_max_deg and the configured one, chosen the same way; its R keeps ‖K‖₂ ≤ k_max at
  each case's V by construction.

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

from fcbridge.config import Config, apply_overrides, config_from_dict
from sim.closed_loop import VARIANTS, Variant
from sim.sweep.plan import PART_COLUMN, Case, RunSpec, plan_cases, run_id
from sim.sweep.plan import table_columns as _table_columns
from sim.sweep.schedule import pid_gain_norm, scheduled_pid
from sim.sweep.seeds import drawn
from sim.sweep.spec import SweepPart, SweepSpec, _toml_literal

__all__ = [
    "flown_variant",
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


def flown_variant(variant: Variant) -> Variant:
    """The variant a calibration flies on the calibration cases: a mean_dK variant's online source
    (Variant.mean_of), decoupled_PID for a tuned PID."""
    if variant.calibration == "mean_dK":
        if variant.mean_of is None:
            raise ValueError(f"{variant.name}: a mean_dK calibration needs Variant.mean_of (its online variant)")
        return VARIANTS[variant.mean_of]
    if variant.calibration == "tuned_LQR":
        return VARIANTS["lqr_PI"]
    return VARIANTS["scheduled_decoupled_PID"]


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
    cols[end:end] = ["ticks", "has_region", *DELTA_K_COLUMNS]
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


def pid_candidates(
    spec: SweepSpec, part: SweepPart, cases: Sequence[Case]
) -> tuple[list[tuple[float, float, float]], list[tuple[float, float, float]]]:
    """(admissible, excluded) (ω_n, ζ, max ‖K‖₂) of the tuned PID in search order: the part's configured
    pair, then the [calibration] grid (ω_n major). The PID is scheduled over airspeed (sim.sweep.schedule), so
    every candidate keeps ‖K‖₂ ≤ design.k_max at each case's V and is admissible; max ‖K‖₂ is over the
    calibration cases and the part's largest airspeed, after scheduling. excluded is empty (kept for the
    calibration.json field)."""
    if spec.calibration is None:
        raise ValueError("pid_candidates: the sweep has no [calibration] table")
    configured = _fixed_config(part).baseline
    pairs = [(configured.omega_n, configured.zeta)]
    pairs += [(w, z) for w in spec.calibration.pid_omega_n for z in spec.calibration.pid_zeta]
    configs = [_case_config(part, c.overrides) for c in cases]
    configs.append(_fixed_config(part, [f"scenario.airspeed_m_s={_airspeed_max(part)!r}"]))
    admissible: list[tuple[float, float, float]] = []
    for w, z in dict.fromkeys(pairs):
        flown = [_scheduled(c, w, z) for c in configs]
        worst = max(pid_gain_norm(c, c.baseline.omega_n, z) for c in flown)
        admissible.append((w, z, worst))
    return admissible, []


def _scheduled(config: Config, omega_n: float, zeta: float) -> Config:
    base = dataclasses.replace(config.baseline, omega_n=omega_n, zeta=zeta)
    return scheduled_pid(dataclasses.replace(config, baseline=base))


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
            flown = flown_variant(variant)
            if variant.calibration == "mean_dK":
                trials: list[tuple[str, ...]] = [()]
            else:
                trials = [t for t, _ in grid_trials(spec, part, variant)]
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


def _mean_dk(rows: Sequence[Mapping[str, str]]) -> tuple[np.ndarray, int, int, int]:
    """(ΔK̄ : (m, 2n), ticks, runs used, runs without a region): the tick-weighted mean of the time-means of the
    runs that flew without an error and had a region (a run without one never compensates)."""
    ok = [r for r in rows if not r["error"]]
    if not ok:
        raise CalibrationError("every online calibration run failed: no mean ΔK (see calibration.csv)")
    used = [r for r in ok if r["has_region"] == "true"]
    if not used:
        raise CalibrationError("no online calibration run had a region: no mean ΔK (see calibration.csv)")
    ticks = np.array([int(r["ticks"]) for r in used], dtype=float)
    means = np.array([[float(r[c]) for c in DELTA_K_COLUMNS] for r in used]).reshape(len(used), _M, _N2)
    return (ticks[:, None, None] * means).sum(axis=0) / ticks.sum(), int(ticks.sum()), len(used), len(ok) - len(used)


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
            entry: dict[str, Any] = {"calibration": variant.calibration, "flown": flown_variant(variant).name}
            if variant.calibration == "mean_dK":
                dk, ticks, used, no_region = _mean_dk([rows[c.run.run_id] for c in mine])
                value = dk.tolist()
                ov: tuple[str, ...] = (f"controller.delta_k_fixed={_toml_literal(value)}",)
                entry.update(
                    runs=len(mine),
                    used=used,
                    without_region=no_region,
                    failed=len(mine) - used - no_region,
                    ticks=ticks,
                    delta_k_fixed=value,
                    delta_k_norm_2=float(np.linalg.norm(dk, 2)),
                )
            else:
                ov = _grid_entry(spec, part, variant, mine, rows, entry)
            entry["overrides"] = list(ov)
            overrides[(part.name, variant.name)] = ov
            doc[variant.name] = entry
        parts[part.name] = doc
    document = {"format": 1, "calibration": dataclasses.asdict(spec.calibration), "parts": parts}
    return Calibration(overrides=overrides, document=document)


def grid_trials(spec: SweepSpec, part: SweepPart, variant: Variant) -> list[tuple[tuple[str, ...], dict[str, Any]]]:
    """(trial overrides, what calibration.json says of the candidate) of a grid calibration in search order,
    the part's configured value first: tuned_PID's (ω_n, ζ) (pid_candidates), tuned_LQR's lqr.error_max_deg."""
    if spec.calibration is None:
        raise ValueError("grid_trials: the sweep has no [calibration] table")
    if variant.calibration == "tuned_LQR":
        values = dict.fromkeys([_fixed_config(part).lqr.error_max_deg, *spec.calibration.lqr_error_max_deg])
        return [((f"lqr.error_max_deg={e!r}",), {"error_max_deg": e}) for e in values]
    cases = [c for c in plan_cases(spec, calibration=True) if c.part.name == part.name]
    admissible, _ = pid_candidates(spec, part, cases)
    return [(_trial(w, z), {"omega_n": w, "zeta": z, "k_norm_2_max": k}) for w, z, k in admissible]


def _grid_entry(
    spec: SweepSpec,
    part: SweepPart,
    variant: Variant,
    mine: Sequence[CalibrationRun],
    rows: Mapping[str, Mapping[str, str]],
    entry: dict[str, Any],
) -> tuple[str, ...]:
    """The chosen trial of a grid calibration (least _OBJECTIVE; min keeps the first of equals), with the scores
    written into entry."""
    scored = []
    trials = grid_trials(spec, part, variant)
    for trial, info in trials:
        scored.append({**info, "itae": _itae([rows[c.run.run_id] for c in mine if c.trial == trial])})
    finite = [i for i, s in enumerate(scored) if s["itae"] is not None]
    if not finite:
        raise CalibrationError(
            f"part {part.name}: no candidate of {variant.name} flew every calibration case (see calibration.csv)"
        )
    best = min(finite, key=lambda i: scored[i]["itae"])
    entry.update(objective=_OBJECTIVE, configured=scored[0], chosen=scored[best], candidates=scored, excluded=[])
    return trials[best][0]


def calibration_json(calibration: Calibration) -> str:
    """calibration.json's text: the same bytes for the same calibration, whichever executor ran it."""
    return json.dumps(calibration.document, indent=2, ensure_ascii=False) + "\n"
