"""The plan: every (case, variant) of a sweep as a RunSpec, each case's draws from its own seed stream."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from fcbridge.config import ScenarioConfig, config_from_dict
from sim.closed_loop import Variant
from sim.sweep.seeds import case_values, part_stream
from sim.sweep.spec import _toml_literal
from sim.sweep.spec_types import SINGLE_PART, SweepPart, SweepSpec

__all__ = [
    "SIGNALS",
    "SCENARIO_INPUTS",
    "METRIC_COLUMNS",
    "RUN_COLUMNS",
    "PART_COLUMN",
    "Case",
    "RunSpec",
    "table_columns",
    "plan_cases",
    "plan_runs",
    "run_id",
]


SIGNALS = ("e_chi", "e_gamma", "e_dot_chi", "e_dot_gamma")
SCENARIO_INPUTS = tuple(f.name for f in dataclasses.fields(ScenarioConfig))
METRIC_COLUMNS = tuple(
    f"{sig}_{m}"
    for sig in SIGNALS
    for m in ("itae", "overshoot_pct", "peak_time_s", "final_abs_rad_s" if "dot" in sig else "final_abs_rad")
) + (
    "converged",
    "certified_fraction",  # share of ticks certified under the disturbance bound d̄
    "certified_nominal_fraction",  # share certified with d = 0 (rate, sampled rate, inside E; no ISS test)
    "saturated_fraction",
    "fallback_ticks",
    "hold_ticks",
    "alpha_trim_1_s",
    "gain_norm_2_max",  # max over the ticks of ‖K + ΔK‖₂
    "k_max",  # design.k_max, the bound every applied gain must keep
)
RUN_COLUMNS = ("run_index", "case_index", "run_id", "variant", "gains", "compensation", "plant")
PART_COLUMN = "part"  # after run_id, only in the tables of a file with [[part]]


@dataclass(frozen=True, slots=True)
class RunSpec:
    """One (case, variant): everything a worker needs, with the base scenario as data so that a remote
    worker needs no access to the sweep's files. inputs : the row's input columns, in table order;
    part : the sweep part the case belongs to ("main" in a file without [[part]])."""

    run_index: int
    case_index: int
    run_id: str
    variant: Variant
    plant: str
    base_data: dict[str, Any]
    overrides: tuple[str, ...]
    inputs: tuple[tuple[str, Any], ...]
    converged_rad: float
    part: str = SINGLE_PART


@dataclass(frozen=True, slots=True)
class Case:
    """One case of a part: its overrides (fixed, then drawn; scenario.seed among them), its input columns,
    and its disturbance seed. case_index counts over the whole file (evaluation and calibration apart)."""

    part: SweepPart
    case_index: int
    overrides: tuple[str, ...]
    inputs: tuple[tuple[str, Any], ...]
    seed: int


def _run_columns(spec: SweepSpec) -> list[str]:
    cols = list(RUN_COLUMNS)
    if spec.multipart:
        cols.insert(cols.index("run_id") + 1, PART_COLUMN)
    return cols


def _extra_keys(spec: SweepSpec) -> list[str]:
    """Non-scenario keys a part fixes or sweeps: each gets a column (scenario keys have theirs already)."""
    if not spec.multipart:
        extra = [k for k, _ in spec.fixed if not k.startswith("scenario.")]
        return extra + [k for k in spec.swept_keys if not k.startswith("scenario.")]
    keys = [k for part in spec.parts for k in (*(k for k, _ in part.fixed), *part.swept_keys)]
    return [k for k in dict.fromkeys(keys) if not k.startswith("scenario.")]


def table_columns(spec: SweepSpec) -> list[str]:
    """results.csv columns: run keys (and the part, with [[part]]), the scenario inputs, other swept/fixed keys,
    metrics, error."""
    return [*_run_columns(spec), *SCENARIO_INPUTS, *_extra_keys(spec), *METRIC_COLUMNS, "error"]


def run_id(
    spec: SweepSpec, part: SweepPart, variant: Variant, overrides: Iterable[str], *, calibration: bool = False
) -> str:
    """The run's key: a hash of everything that determines it. A single-part evaluation run hashes what it
    always has; the part (with [[part]]), the calibration stage and a calibrated variant's [calibration]
    enter only where they exist, so a sweep that had none keeps its run ids."""
    doc: dict[str, Any] = {
        "format": 1,
        "base": part.base_digest,
        "plant": part.plant,
        "variant": variant.name,
        "gains": variant.gains,
        "compensation": variant.compensation,
        "converged_deg": spec.converged_deg,
        "overrides": sorted(overrides),
    }
    if spec.multipart:
        doc["part"] = part.name
    if calibration:
        doc["stage"] = "calibration"
    if variant.calibration is not None and spec.calibration is not None:
        doc["calibration"] = dataclasses.asdict(spec.calibration)
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


def _plain(v: Any) -> Any:
    """A config value as a TOML file would hold it (tuples as lists), for a table cell."""
    return [_plain(x) for x in v] if isinstance(v, tuple) else v


def plan_cases(spec: SweepSpec, *, calibration: bool = False) -> list[Case]:
    """Every case of every part in a fixed order: parts, grid points (last key fastest), samples.

    calibration: the calibration cases instead ([calibration] samples per grid point, drawn from the same
    grid and ranges on the calibration seed stream); evaluation and calibration cases are numbered apart.
    """
    if calibration and spec.calibration is None:
        raise ValueError("plan_cases: this sweep has no [calibration] table")
    seed = spec.calibration.seed if calibration and spec.calibration is not None else spec.seed
    cols = table_columns(spec)
    extra = set(_extra_keys(spec))
    cases: list[Case] = []
    for part in spec.parts:
        base = config_from_dict(part.base_data)
        samples = spec.calibration.samples if calibration and spec.calibration is not None else part.samples
        grid_keys = [k for k, _ in part.grid]
        points = list(np.ndindex(*[len(v) for _, v in part.grid])) if part.grid else [()]
        for gi, idx in enumerate(points):
            point = tuple(part.grid[j][1][i] for j, i in enumerate(idx))
            for sample in range(samples):
                values = dict(part.fixed)
                values.update(_draws(spec, part, seed, grid_keys, gi, point, sample, calibration))
                overrides = tuple(f"{k}={_toml_literal(v)}" for k, v in values.items())
                scenario = {n: values.get(f"scenario.{n}", getattr(base.scenario, n)) for n in SCENARIO_INPUTS}
                # with [[part]] a key another part sweeps shows this part's own (base) value
                cell = {
                    k: values.get(k, _plain(getattr(getattr(base, k.split(".")[0]), k.split(".")[1]))) for k in extra
                }
                inputs = tuple(
                    (c, scenario[c] if c in scenario else cell[c]) for c in cols if c in scenario or c in cell
                )
                cases.append(Case(part, len(cases), overrides, inputs, int(values["scenario.seed"])))
    return cases


def _draws(
    spec: SweepSpec,
    part: SweepPart,
    seed: int,
    grid_keys: list[str],
    gi: int,
    point: tuple[Any, ...],
    sample: int,
    calibration: bool,
) -> dict[str, Any]:
    """A case's drawn values: from its part's own stream, or (same_cases_as) the owner's draws of the owner's
    keys with the part's other random keys drawn from its own stream (its own scenario.seed draw discarded)."""
    stream = part.stream
    if part.owns_cases:
        return case_values(seed, grid_keys, part.random, gi, point, sample, calibration=calibration, stream=stream)
    owner = next(q for q in spec.parts if q.name == part.cases_of)
    values = case_values(seed, grid_keys, owner.random, gi, point, sample, calibration=calibration, stream=stream)
    more = [r for r in part.random if r not in owner.random]
    own = case_values(seed, [], more, gi, (), sample, calibration=calibration, stream=part_stream(part.name))
    own.pop("scenario.seed")
    values.update(own)
    return values


def plan_runs(spec: SweepSpec, calibrated: Mapping[tuple[str, str], tuple[str, ...]] | None = None) -> list[RunSpec]:
    """Every (case, variant) in a fixed order: parts, grid points (last key fastest), samples, variants.

    calibrated: {(part name, variant name): overrides} for the variants tuned on calibration cases
    (sim.sweep.calibrate), appended to each case's overrides (so they also enter its run id).
    """
    runs: list[RunSpec] = []
    for case in plan_cases(spec):
        for variant in spec.variants:
            overrides = case.overrides + variant.overrides
            if variant.calibration is not None:
                key = (case.part.name, variant.name)
                if calibrated is None or key not in calibrated:
                    raise ValueError(f"plan_runs: {variant.name} in part {case.part.name} needs its calibration")
                overrides = overrides + tuple(calibrated[key])
            runs.append(
                RunSpec(
                    run_index=len(runs),
                    case_index=case.case_index,
                    run_id=run_id(spec, case.part, variant, overrides),
                    variant=variant,
                    plant=case.part.plant,
                    base_data=case.part.base_data,
                    overrides=overrides,
                    inputs=case.inputs,
                    converged_rad=math.radians(spec.converged_deg),
                    part=case.part.name,
                )
            )
    return runs
