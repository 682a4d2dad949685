"""run_sweep: calibration, then the plan's unfinished runs through an executor into results.csv (streamed,
resumable), then the report."""

from __future__ import annotations

import csv
import os
import sys
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sim.sweep.build import build_identity, claim_out_folder
from sim.sweep.calibrate import Calibration, calibrate, calibration_columns, calibration_json, plan_calibration
from sim.sweep.design_cache import CACHE_FOLDER
from sim.sweep.executors import _iter_dask, _iter_local, dask_client, local_pool
from sim.sweep.plan import RunSpec, plan_runs, table_columns
from sim.sweep.report import SweepOutcome, write_report
from sim.sweep.spec_types import SweepSpec
from sim.sweep.table import _cell, _read_table, _write_table

__all__ = ["CalibrationOutcome", "run_calibration", "run_sweep"]


@dataclass(frozen=True, slots=True)
class CalibrationOutcome:
    """What one calibration did: its runs, run now, found done in --out, error rows, wall time, and the result."""

    total_runs: int
    ran: int
    resumed: int
    errors: int
    wall_s: float
    calibration: Calibration | None


class _Executor:
    """The executor a sweep's calibration and evaluation share: the pool (or Dask client) starts on the first
    run that needs it and closes with the sweep."""

    def __init__(self, kind: str, workers: int, scheduler: str | None, cache_dir: str | None = None) -> None:
        self.kind, self.workers, self.scheduler, self.cache_dir = kind, workers, scheduler, cache_dir
        self._pool: Any = None
        self._client: Any = None
        self._cluster: Any = None

    def rows(self, runs: list[RunSpec]) -> Iterator[dict[str, Any]]:
        if self.kind == "local":
            if self._pool is None:
                self._pool = local_pool(self.workers)
            return _iter_local(runs, self.workers, self._pool, self.cache_dir)
        if self._client is None:
            self._client, self._cluster = dask_client(self.workers, self.scheduler)
        return _iter_dask(runs, self.workers, self.scheduler, self._client, self.cache_dir)

    def __enter__(self) -> _Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()


def _execute(
    runs: list[RunSpec],
    header: list[str],
    table: Path,
    executor: _Executor,
    progress: bool,
    desc: str,
    extra: Mapping[str, Mapping[str, Any]] | None = None,
) -> tuple[list[dict[str, str]], int, float]:
    """Run every run not already in `table`, streaming rows as they finish (extra: more cells per run id);
    then rewrite the table in plan order. Returns (rows in plan order, runs run now, wall time)."""
    from tqdm import tqdm

    done = _read_table(table, header, {r.run_id for r in runs})
    _write_table(table, header, sorted(done.values(), key=lambda r: int(r["run_index"])))
    todo = [r for r in runs if r.run_id not in done]
    t0 = time.perf_counter()
    if todo:
        rows = executor.rows(todo)
        with (
            table.open("a", newline="", encoding="utf-8") as fh,
            tqdm(
                total=len(runs),
                initial=len(runs) - len(todo),
                desc=desc,
                unit="run",
                file=sys.stderr,
                disable=not progress,
                dynamic_ncols=True,
            ) as bar,
        ):
            w = csv.writer(fh, lineterminator="\n")
            n_err = 0
            try:
                for row in rows:
                    row.update(extra.get(row["run_id"], {}) if extra else {})
                    cells = {c: _cell(row.get(c)) for c in header}
                    w.writerow([cells[c] for c in header])
                    fh.flush()  # streamed: a killed sweep keeps every finished row
                    done[cells["run_id"]] = cells
                    n_err += bool(cells["error"])
                    bar.set_postfix(errors=n_err, refresh=False)
                    bar.update(1)
            finally:
                rows.close()  # stop waiting for the rest now, also on Ctrl-C
    wall = time.perf_counter() - t0
    ordered = [done[r.run_id] for r in runs]
    _write_table(table, header, ordered)  # plan order: identical bytes whichever executor ran it
    return ordered, len(todo), wall


def run_calibration(
    spec: SweepSpec,
    out_dir: str | Path,
    *,
    executor: str = "local",
    workers: int = 2,
    scheduler: str | None = None,
    progress: bool = True,
    design_cache: bool = True,
) -> CalibrationOutcome:
    """Fly the calibration runs not already in out_dir/calibration.csv and write calibration.json (the
    calibrated overrides per part and variant). A sweep without calibrated variants writes nothing.
    Raises SweepConfigError for a foreign table or a folder another build wrote (sim.sweep.build), and
    CalibrationError when a calibration has no value.
    design_cache: remember each design in out_dir/design-cache (sim.sweep.design_cache), else design every run."""
    claim_out_folder(Path(out_dir), build_identity())
    with _Executor(executor, workers, scheduler, _cache_dir(Path(out_dir), design_cache)) as ex:
        return _calibrate(spec, Path(out_dir), ex, progress)


def _cache_dir(out: Path, design_cache: bool) -> str | None:
    return str((out / CACHE_FOLDER).resolve()) if design_cache else None


def _calibrate(spec: SweepSpec, out: Path, ex: _Executor, progress: bool) -> CalibrationOutcome:
    plan = plan_calibration(spec)
    if not plan:
        return CalibrationOutcome(0, 0, 0, 0, 0.0, None)
    out.mkdir(parents=True, exist_ok=True)
    extra = {c.run.run_id: {"calibrates": c.calibrates, "trial": " ".join(c.trial)} for c in plan}
    runs = [c.run for c in plan]
    header = calibration_columns(spec)
    ordered, ran, wall = _execute(runs, header, out / "calibration.csv", ex, progress, "calibration", extra)
    result = calibrate(spec, plan, {r["run_id"]: r for r in ordered})
    tmp = out / "calibration.json.tmp"
    tmp.write_text(calibration_json(result), encoding="utf-8")
    os.replace(tmp, out / "calibration.json")
    errors = sum(1 for r in ordered if r["error"])
    return CalibrationOutcome(len(runs), ran, len(runs) - ran, errors, wall, result)


def run_sweep(
    spec: SweepSpec,
    out_dir: str | Path,
    *,
    executor: str = "local",
    workers: int = 2,
    scheduler: str | None = None,
    progress: bool = True,
    plots: bool = True,
    design_cache: bool = True,
) -> SweepOutcome:
    """Calibrate the calibrated variants (calibration.csv, calibration.json), then run every planned run not
    already in out_dir/results.csv, streaming rows as they finish; then rewrite the table in plan order and
    write the report (plots=False: summary.md without its PNGs). design_cache: as run_calibration's (the same
    results either way: a design is reused only for identical design inputs). Raises SweepConfigError for a
    foreign table or a folder another build of fcbridge wrote (sim.sweep.build: never a resume across builds)."""
    out = Path(out_dir)
    claim_out_folder(out, build_identity())
    with _Executor(executor, workers, scheduler, _cache_dir(out, design_cache)) as ex:
        cal = _calibrate(spec, out, ex, progress)
        runs = plan_runs(spec, cal.calibration.overrides if cal.calibration is not None else None)
        ordered, ran, wall = _execute(runs, table_columns(spec), out / "results.csv", ex, progress, "sweep")
    outcome = SweepOutcome(
        out_dir=out,
        total_runs=len(runs),
        ran=ran,
        resumed=len(runs) - ran,
        errors=sum(1 for r in ordered if r["error"]),
        wall_s=wall,
    )
    write_report(out, spec, ordered, outcome, executor=executor, workers=workers, scheduler=scheduler, plots=plots)
    return outcome
