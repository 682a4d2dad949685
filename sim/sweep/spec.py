"""The sweep file: sim/sweep TOML read and checked against the scenario config's own validation into a SweepSpec
(the types are sim.sweep.spec_types'; the base digest the run ids hash is sim.sweep.digest's)."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import typing
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from fcbridge.config import Config, apply_overrides, config_from_dict, read_toml
from fcbridge.validation import Bound, ConfigError, bound_of, need, need_choice, need_in_range, need_int
from sim.closed_loop import VARIANTS, Variant
from sim.plants.registry import plant_names
from sim.sweep.digest import base_digest
from sim.sweep.seeds import case_seed, drawn
from sim.sweep.spec_types import SINGLE_PART, CalibrationSpec, SweepConfigError, SweepPart, SweepSpec

__all__ = ["DEFAULT_VARIANTS", "DEFAULT_PID_OMEGA_N", "DEFAULT_PID_ZETA", "load_sweep"]


# the paper's gains and fixed ΔK; the sound K alone, with online ΔK under the paper's objective and the daemon's; a PID
DEFAULT_VARIANTS = (
    "paper_K",
    "paper_K+paper_dK_fixed",
    "sound_K",
    "sound_K+online_dK",
    "sound_K+tracking_dK",
    "decoupled_PID",
)
# the (ω_n, ζ) grid tuned_decoupled_PID searches unless [calibration] names its own (the configured
# baseline's own pair is always a candidate too, so the tuned PID is never worse on the calibration cases)
DEFAULT_PID_OMEGA_N = (0.4, 0.6, 0.8, 1.0, 1.2, 1.5)
DEFAULT_PID_ZETA = (0.6, 0.75, 0.9, 1.1)
_LQR = CalibrationSpec.__dataclass_fields__["lqr_error_max_deg"].default

_SWEEP_KEYS = ("base", "seed", "samples", "plant", "variants", "converged_deg")
_CALIBRATION_KEYS = ("seed", "samples", "pid_omega_n", "pid_zeta", "lqr_error_max_deg")
_PART_KEYS = ("name", "base", "plant", "samples", "same_cases_as", "set", "grid", "random")
_TABLES = ("sweep", "set", "grid", "random", "calibration", "part")
_CASE_TABLES = ("set", "grid", "random")
_MAX_RUNS = 1_000_000


def _toml_literal(v: Any) -> str:
    """A value as the right-hand side of a `--set key=value` override (parsed back by tomllib)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, float):
        return repr(v)  # round-trips exactly
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_literal(x) for x in v) + "]"
    return str(v)


def _config_fields() -> dict[str, dict[str, Any]]:
    """{section: {key: type}} of Config."""
    return {f.name: typing.get_type_hints(typing.get_type_hints(Config)[f.name]) for f in dataclasses.fields(Config)}


def _keyed(doc: dict[str, Any], table: str, where: str, prefix: str = "") -> list[tuple[str, Any]]:
    """[(section.key, value)] of a [set]/[grid]/[random] table of config sections (prefix: "part.NAME." in a part)."""
    data = doc.get(table, {})
    label = f"{prefix}{table}"
    if not isinstance(data, dict):
        raise SweepConfigError(f"{where}: [{label}] must be a table of config sections, got {data!r}")
    fields = _config_fields()
    out: list[tuple[str, Any]] = []
    for section, keys in data.items():
        if section not in fields:
            raise SweepConfigError(f"{where}: {label}.{section} is not a config section (known: {', '.join(fields)})")
        if not isinstance(keys, dict):
            raise SweepConfigError(f"{where}: {label}.{section} must be a table of keys, got {keys!r}")
        for key, value in keys.items():
            if key not in fields[section]:
                raise SweepConfigError(
                    f"{where}: {label}.{section}.{key} is not a known key (known: {', '.join(fields[section])})"
                )
            if (section, key) == ("scenario", "seed"):
                raise SweepConfigError(
                    f"{where}: {label}.scenario.seed cannot be set: every case's disturbance "
                    "seed is derived from sweep.seed (change that, or sweep.samples)"
                )
            out.append((f"{section}.{key}", value))
    return out


def _need(ok: bool, where: str, key: str, what: str, value: Any) -> None:
    """fcbridge.validation.need, as a SweepConfigError naming the sweep file."""
    _checked(where, need, ok, key, what, value)


def _checked(where: str, check: Any, *args: Any) -> Any:
    """check(*args) (a fcbridge.validation helper), its ConfigError re-raised naming the sweep file."""
    try:
        return check(*args)
    except SweepConfigError:
        raise
    except ConfigError as exc:
        raise SweepConfigError(f"{where}: {exc}") from None


def _check_values(
    base_data: dict[str, Any], fixed: list[str], key: str, values: Iterable[tuple[str, Any]], where: str
) -> None:
    """Each value must pass the scenario config's own validation (on top of the fixed overrides)."""
    for label, v in values:
        try:
            config_from_dict(apply_overrides(base_data, fixed + [f"{key}={_toml_literal(v)}"]))
        except ConfigError as exc:
            raise SweepConfigError(f"{where}: {label} = {v!r} is not a valid {key}: {exc}") from exc


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and validate a sweep file; every error names the file, the key and the value."""
    p = Path(path)
    where = str(p)
    try:
        doc = read_toml(p, "sweep file")
    except ConfigError as exc:
        raise SweepConfigError(str(exc)) from None
    for table in doc:
        if table not in _TABLES:
            raise SweepConfigError(f"{where}: [{table}] is not a sweep table (known: {', '.join(_TABLES)})")
    sw = doc.get("sweep", {})
    _need(isinstance(sw, dict), where, "[sweep]", "a table", sw)
    for key in sw:
        if key not in _SWEEP_KEYS:
            raise SweepConfigError(f"{where}: sweep.{key} is not a known key (known: {', '.join(_SWEEP_KEYS)})")
    base_path, base_data, base_config = _load_base(p, sw.get("base", ""), "sweep.base", where)
    seed, samples, plant, names, conv = _sweep_keys(sw, where)
    variants = tuple(VARIANTS[n] for n in names)
    calibration = _calibration(doc, seed, variants, where)
    shared = _entries(doc, "", where)
    # with [[part]] the shared tables are each part's defaults, and must also hold on sweep.base
    fixed, grid_out, rand_out = _validated(base_data, shared, where)
    if "part" in doc:
        parts = _parts(p, doc["part"], sw, shared, samples, plant, where)
    else:
        digest = base_digest(base_config)
        parts = (SweepPart(SINGLE_PART, base_path, base_data, digest, samples, plant, fixed, grid_out, rand_out),)
    n_runs = sum(part.n_cases for part in parts) * len(variants)
    _need(n_runs <= _MAX_RUNS, where, "the number of runs (grid points × samples × variants)", f"≤ {_MAX_RUNS}", n_runs)
    if calibration is not None:
        _check_calibration(calibration, seed, parts, variants, where)
    return SweepSpec(
        path=p,
        base_path=base_path,
        base_data=base_data,
        base_digest=base_digest(base_config),
        seed=seed,
        samples=samples,
        plant=plant,
        variants=variants,
        converged_deg=float(conv),
        fixed=tuple(fixed),
        grid=tuple(grid_out),
        random=tuple(rand_out),
        parts=parts,
        multipart="part" in doc,
        calibration=calibration,
    )


def _load_base(p: Path, base: Any, key: str, where: str) -> tuple[Path | None, dict[str, Any], Config]:
    """A base scenario (sweep.base or part.NAME.base): its path, its TOML data and its validated Config."""
    _need(isinstance(base, str), where, key, 'a path string ("" = the embedded paper scenario)', base)
    # normpath: a base beside the file ("../sim/plants/jsbsim.toml") is named without its ".." in the report
    base_path = Path(os.path.normpath(p.parent / base)) if base else None
    base_data: dict[str, Any] = {}
    if base_path is not None:
        try:
            base_data = read_toml(base_path, "scenario")
        except ConfigError as exc:
            raise SweepConfigError(f"{where}: {key} = {base!r}: {exc}") from None
    try:
        base_config = config_from_dict(base_data)
    except ConfigError as exc:
        raise SweepConfigError(f"{where}: {key} = {base!r}: {exc}") from exc
    return base_path, base_data, base_config


def _sweep_keys(sw: dict[str, Any], where: str) -> tuple[int, int, str, list[str], float]:
    """sweep.seed, samples, plant, variants and converged_deg, validated."""
    # sweep.seed is the entropy of every case's seed stream, so it has the range of scenario.seed
    seed = _checked(where, need_int, "sweep.seed", sw.get("seed", 0), bound_of("scenario.seed"))
    samples = _checked(where, need_int, "sweep.samples", sw.get("samples", 1), Bound(1, _MAX_RUNS))
    plant = _checked(where, need_choice, "sweep.plant", sw.get("plant", "kinematic"), plant_names())
    names = sw.get("variants", list(DEFAULT_VARIANTS))
    _need(
        isinstance(names, list) and len(names) > 0 and all(isinstance(n, str) for n in names),
        where,
        "sweep.variants",
        "a non-empty list of variant names",
        names,
    )
    for n in names:
        _checked(where, need_choice, "sweep.variants", n, VARIANTS)
    _need(len(set(names)) == len(names), where, "sweep.variants", "a list without repeats", names)
    conv = _checked(
        where,
        need_in_range,
        "sweep.converged_deg",
        sw.get("converged_deg", 2.0),
        Bound(0.0, math.inf, lo_open=True, unit="deg"),
    )
    return seed, samples, plant, names, conv


def _calibration(doc: dict[str, Any], seed: int, variants: tuple[Variant, ...], where: str) -> CalibrationSpec | None:
    """[calibration], validated; a sweep with a calibrated variant must have one."""
    tuned = [v.name for v in variants if v.calibration is not None]
    if "calibration" not in doc:
        if tuned:
            raise SweepConfigError(
                f"{where}: sweep.variants includes {', '.join(tuned)}, tuned on calibration cases: the sweep "
                "needs a [calibration] table (calibration.samples, calibration.seed)"
            )
        return None
    cal = doc["calibration"]
    _need(isinstance(cal, dict), where, "[calibration]", "a table", cal)
    for key in cal:
        if key not in _CALIBRATION_KEYS:
            raise SweepConfigError(
                f"{where}: calibration.{key} is not a known key (known: {', '.join(_CALIBRATION_KEYS)})"
            )
    cseed = _checked(where, need_int, "calibration.seed", cal.get("seed", seed), bound_of("scenario.seed"))
    samples = _checked(where, need_int, "calibration.samples", cal.get("samples", 1), Bound(1, _MAX_RUNS))
    grids: list[tuple[float, ...]] = []
    keyed = (("pid_omega_n", DEFAULT_PID_OMEGA_N), ("pid_zeta", DEFAULT_PID_ZETA), ("lqr_error_max_deg", _LQR))
    for key, default in keyed:
        vs = cal.get(key, list(default))
        _need(isinstance(vs, list) and len(vs) > 0, where, f"calibration.{key}", "a non-empty list of numbers", vs)
        bound = bound_of(f"baseline.{key.removeprefix('pid_')}" if key.startswith("pid_") else "lqr.error_max_deg")
        grids.append(
            tuple(_checked(where, need_in_range, f"calibration.{key}[{i}]", v, bound) for i, v in enumerate(vs))
        )
    return CalibrationSpec(cseed, samples, grids[0], grids[1], grids[2])


def _check_calibration(
    cal: CalibrationSpec, seed: int, parts: tuple[SweepPart, ...], variants: tuple[Variant, ...], where: str
) -> None:
    """Calibration and evaluation cases never share a disturbance seed, in any part; the runs stay capped."""
    # every (stream, grid index, sample) a part draws from, so every seed the file flies
    evaluation = {(p.stream, gi, s) for p in parts for gi in range(p.n_grid) for s in range(p.samples)}
    calibration = {(p.stream, gi, s) for p in parts for gi in range(p.n_grid) for s in range(cal.samples)}
    ev = {case_seed(seed, gi, s, stream=st) for st, gi, s in evaluation}
    shared = ev & {case_seed(cal.seed, gi, s, calibration=True, stream=st) for st, gi, s in calibration}
    if shared:
        raise SweepConfigError(
            f"{where}: calibration.seed = {cal.seed} draws calibration cases whose scenario.seed equals an "
            f"evaluation case's ({len(shared)} shared, e.g. {min(shared)}): the calibration and evaluation "
            "seeds must be disjoint; choose another calibration.seed"
        )
    trials = {"mean_dK": 1, "tuned_PID": len(cal.pid_omega_n) * len(cal.pid_zeta) + 1}
    trials["tuned_LQR"] = len(cal.lqr_error_max_deg) + 1
    per_case = sum(trials[v.calibration] for v in variants if v.calibration is not None)
    n_cal = sum(part.n_grid for part in parts) * cal.samples * per_case
    _need(n_cal <= _MAX_RUNS, where, "the number of calibration runs", f"≤ {_MAX_RUNS}", n_cal)


_Entry = tuple[str, str, Any, str]  # (table, key, value, label prefix)


def _entries(doc: dict[str, Any], prefix: str, where: str) -> list[_Entry]:
    """The [set], [grid] and [random] entries of a file (or of a part), a key in one table at most."""
    out: list[_Entry] = []
    seen: dict[str, str] = {}
    for table in _CASE_TABLES:
        for key, value in _keyed(doc, table, where, prefix):
            if key in seen:
                raise SweepConfigError(f"{where}: {key} appears in both [{prefix}{seen[key]}] and [{prefix}{table}]")
            seen[key] = table
            out.append((table, key, value, prefix))
    return out


def _parts(
    p: Path,
    docs: Any,
    sw: dict[str, Any],
    shared: list[_Entry],
    samples: int,
    plant: str,
    where: str,
) -> tuple[SweepPart, ...]:
    """[[part]]: each part's base, plant, samples and tables on top of the file's shared ones."""
    _need(
        isinstance(docs, list) and len(docs) > 0 and all(isinstance(d, dict) for d in docs),
        where,
        "[[part]]",
        "an array of tables",
        docs,
    )
    parts: list[SweepPart] = []
    for i, pd in enumerate(docs):
        name = pd.get("name")
        _need(
            isinstance(name, str) and re.fullmatch(r"[A-Za-z0-9_.+-]+", name) is not None,
            where,
            f"part[{i}].name",
            "a name of letters, digits and _ . + -",
            name,
        )
        _need(name not in {q.name for q in parts}, where, f"part[{i}].name", "unique among the parts", name)
        prefix = f"part.{name}."
        for key in pd:
            if key not in _PART_KEYS:
                raise SweepConfigError(f"{where}: {prefix}{key} is not a known key (known: {', '.join(_PART_KEYS)})")
        base_key = f"{prefix}base" if "base" in pd else "sweep.base"
        base_path, base_data, base_config = _load_base(p, pd.get("base", sw.get("base", "")), base_key, where)
        part_samples = _checked(where, need_int, f"{prefix}samples", pd.get("samples", samples), Bound(1, _MAX_RUNS))
        part_plant = _checked(where, need_choice, f"{prefix}plant", pd.get("plant", plant), plant_names())
        # a part's entry replaces the file's entry of the same key, whichever table either is in
        own = _entries(pd, prefix, where)
        mine = {k for _, k, _, _ in own}
        entries = [e for e in shared if e[1] not in mine] + own
        fixed, grid, rand = _validated(base_data, entries, where)
        part = SweepPart(
            name, base_path, base_data, base_digest(base_config), part_samples, part_plant, fixed, grid, rand, name
        )
        parts.append(_sharing(part, pd.get("same_cases_as"), parts, f"{prefix}same_cases_as", where))
    return tuple(parts)


def _sharing(part: SweepPart, owner_name: Any, parts: list[SweepPart], key: str, where: str) -> SweepPart:
    """The part with cases_of set to the earlier part it flies the cases of (same_cases_as): that part must
    draw its own cases and have the same grid, samples and random ranges (the sharer may draw more keys)."""
    if owner_name is None:
        return part
    owners = {q.name: q for q in parts if q.owns_cases}
    _need(owner_name in owners, where, key, "the name of an earlier part that draws its own cases", owner_name)
    owner = owners[owner_name]
    same = owner.grid == part.grid and owner.samples == part.samples and set(owner.random) <= set(part.random)
    _need(same, where, key, f"a part with the same grid, samples and random ranges as {owner_name}", owner_name)
    return dataclasses.replace(part, cases_of=owner.name)


def _validated(
    base_data: dict[str, Any], entries: list[_Entry], where: str
) -> tuple[list[tuple[str, Any]], list[tuple[str, tuple[Any, ...]]], list[tuple[str, float, float]]]:
    """[set], [grid] and [random], each value checked by the scenario config's own validation."""
    fixed = [(k, v, pre) for t, k, v, pre in entries if t == "set"]
    grid = [(k, v, pre) for t, k, v, pre in entries if t == "grid"]
    rand = [(k, v, pre) for t, k, v, pre in entries if t == "random"]

    fixed_ov: list[str] = []
    for key, v, pre in fixed:
        _check_values(base_data, fixed_ov, key, [(f"{pre}set.{key}", v)], where)
        fixed_ov.append(f"{key}={_toml_literal(v)}")
    grid_out: list[tuple[str, tuple[Any, ...]]] = []
    for key, vs, pre in grid:
        _need(isinstance(vs, list) and len(vs) > 0, where, f"{pre}grid.{key}", "a non-empty list of values", vs)
        _check_values(base_data, fixed_ov, key, [(f"{pre}grid.{key}[{i}]", v) for i, v in enumerate(vs)], where)
        grid_out.append((key, tuple(vs)))
    fields = _config_fields()
    rand_out: list[tuple[str, float, float]] = []
    for key, rng, pre in rand:
        section, name = key.split(".")
        label = f"{pre}random.{key}"
        _need(
            fields[section][name] is float,
            where,
            label,
            "a real-valued key (use [grid] for integer, string and boolean keys)",
            rng,
        )
        ok = (
            isinstance(rng, list)
            and len(rng) == 2
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in rng)
        )
        _need(ok, where, label, "[low, high], two finite numbers", rng)
        lo, hi = float(rng[0]), float(rng[1])
        _need(lo <= hi, where, label, "[low, high] with low ≤ high", rng)
        # a draw is uniform in [lo, hi], then rounded: the rounded ends bound every value a run flies
        # (rounding is monotone), and each key's valid set is an interval, except dt_s's whole-ms grid
        _need(
            key != "scenario.dt_s" or lo == hi,
            where,
            label,
            "[low, high] with low = high (a drawn period is not a whole number of ms: use [grid])",
            rng,
        )
        _check_values(base_data, fixed_ov, key, [(f"{label}[0]", drawn(lo)), (f"{label}[1]", drawn(hi))], where)
        rand_out.append((key, lo, hi))
    return [(k, v) for k, v, _ in fixed], grid_out, rand_out
