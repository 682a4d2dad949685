"""One run as a worker flies it (run_one: a table row, never an exception) and the executors: a local pool, Dask."""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterator
from typing import Any

import numpy as np

from fcbridge.config import apply_overrides, config_from_dict
from sim.closed_loop import fly
from sim.sweep.design_cache import DesignCache
from sim.sweep.plan import RunSpec
from sim.sweep.schedule import scheduled_pid

__all__ = ["EXECUTOR_ERROR", "RunDiverged", "run_one", "run_group", "groups", "local_pool", "dask_client"]


EXECUTOR_ERROR = "executor: "  # a run the executor lost (e.g. a killed worker): retried on resume


class RunDiverged(RuntimeError):
    """The closed loop produced a non-finite state or metric."""


# one design cache per cache folder in each worker process: its memory outlives a task
_CACHES: dict[str, DesignCache] = {}


def _cache(folder: str) -> DesignCache:
    if folder not in _CACHES:
        _CACHES[folder] = DesignCache(folder)
    return _CACHES[folder]


def _fly(run: RunSpec, cache_dir: str | None) -> dict[str, Any]:
    config = config_from_dict(apply_overrides(run.base_data, run.overrides))
    if run.variant.scheduled:
        config = scheduled_pid(config)
    gains = None if cache_dir is None else _cache(cache_dir).gains(config, run.variant.gains)
    flown = fly(config, run.variant, plant=run.plant, gains=gains)
    rec = flown.record
    bad = ~(np.all(np.isfinite(rec.x), axis=1) & np.all(np.isfinite(rec.u), axis=1))
    if np.any(bad):
        raise RunDiverged(f"non-finite state at t = {rec.t[int(np.argmax(bad))]:.2f} s")
    out: dict[str, Any] = {}
    for sig, m in flown.metrics.items():
        unit = "rad_s" if "dot" in sig else "rad"
        out.update(
            {
                f"{sig}_itae": m["itae"],
                f"{sig}_overshoot_pct": m["overshoot_pct"],
                f"{sig}_peak_time_s": m["peak_time_s"],
                f"{sig}_final_abs_{unit}": m["final_abs"],
            }
        )
    nonfinite = [k for k, v in out.items() if not math.isfinite(v)]
    if nonfinite:
        raise RunDiverged(f"non-finite metrics: {', '.join(nonfinite)}")
    out["converged"] = bool(max(out["e_chi_final_abs_rad"], out["e_gamma_final_abs_rad"]) < run.converged_rad)
    for key in ("certified_fraction", "certified_nominal_fraction", "saturated_fraction", "fallback_ticks"):
        out[key] = flown.stats[key]
    out["hold_ticks"] = int(rec.hold_ticks)
    out["alpha_trim_1_s"] = float(flown.gains.alpha)
    applied = flown.gains.K[None, :, :] + rec.delta_k if rec.delta_k.shape[0] else flown.gains.K[None, :, :]
    out["gain_norm_2_max"] = float(np.max(np.linalg.norm(applied, 2, axis=(1, 2))))
    out["k_max"] = float(config.design.k_max)
    # what a calibration of sound_K+mean_dK needs (results.csv has no columns for them)
    out["ticks"] = int(rec.delta_k.shape[0])
    out["has_region"] = flown.gains.region is not None
    mean_dk = rec.delta_k.mean(axis=0) if rec.delta_k.shape[0] else np.zeros(rec.delta_k.shape[1:])
    out.update({f"delta_k_mean_{i}{j}": float(mean_dk[i, j]) for i, j in np.ndindex(*mean_dk.shape)})
    return out


def _base_row(run: RunSpec) -> dict[str, Any]:
    row: dict[str, Any] = {
        "run_index": run.run_index,
        "case_index": run.case_index,
        "run_id": run.run_id,
        "variant": run.variant.name,
        "gains": run.variant.gains,
        "compensation": run.variant.compensation,
        "plant": run.plant,
        "part": run.part,
    }
    row.update(run.inputs)
    return row


def _one_line(text: str, limit: int = 300) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 1] + "…"


def run_one(run: RunSpec, cache_dir: str | None = None) -> dict[str, Any]:
    """Fly one run and return its table row; any failure inside the run becomes the row's `error`.
    cache_dir : the design cache's folder (DesignCache; None: no cache, every run designs its own gains)."""
    row = _base_row(run)
    try:
        row.update(_fly(run, cache_dir))
        row["error"] = ""
    except Exception as exc:  # a failed run is a row, never a crashed sweep
        row["error"] = _one_line(f"{type(exc).__name__}: {exc}")
    return row


def run_group(runs: list[RunSpec], cache_dir: str | None = None) -> list[dict[str, Any]]:
    """run_one of each run, in order, in one worker: the runs of one case share its designs in memory."""
    return [run_one(r, cache_dir) for r in runs]


def groups(runs: list[RunSpec]) -> list[list[RunSpec]]:
    """The runs by (part, case), in plan order: a case's variants share their design inputs."""
    by: dict[tuple[str, int], list[RunSpec]] = {}
    for r in runs:
        by.setdefault((r.part, r.case_index), []).append(r)
    return list(by.values())


def _executor_error_row(run: RunSpec, exc: BaseException) -> dict[str, Any]:
    row = _base_row(run)
    row["error"] = EXECUTOR_ERROR + _one_line(f"{type(exc).__name__}: {exc}")
    return row


def _iter_local(
    runs: list[RunSpec], workers: int, pool: Any = None, cache_dir: str | None = None
) -> Iterator[dict[str, Any]]:
    """Rows of runs as their case finishes on a process pool (a new one unless `pool`, which is left running)."""
    from concurrent.futures import as_completed

    own = pool is None
    pool = pool if pool is not None else local_pool(workers)
    futures: dict[Any, list[RunSpec]] = {}
    try:
        futures = {pool.submit(run_group, g, cache_dir): g for g in groups(runs)}
        for fut in as_completed(futures):
            try:
                yield from fut.result()
            except Exception as exc:  # e.g. BrokenProcessPool when a worker is killed
                yield from (_executor_error_row(r, exc) for r in futures[fut])
    finally:
        if own:
            pool.shutdown(wait=True, cancel_futures=True)
        else:
            for fut in futures:
                fut.cancel()


def _group_key(runs: list[RunSpec]) -> str:
    return hashlib.sha256(" ".join(r.run_id for r in runs).encode()).hexdigest()[:16]


def local_pool(workers: int) -> Any:
    """A process pool for _iter_local: spawn, not fork, since the parent already runs threads (the progress
    bar's monitor), and a forked child can inherit one of their locks held."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))


def dask_client(workers: int, scheduler: str | None) -> tuple[Any, Any]:
    """(client, cluster) for _iter_dask: the scheduler's, or a LocalCluster's (cluster None for a scheduler)."""
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError) as exc:
            raise ConnectionError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from exc
    # one thread per worker process: the runs are GIL-bound numpy/solver code
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
    return Client(cluster), cluster


def _iter_dask(
    runs: list[RunSpec], workers: int, scheduler: str | None, client: Any = None, cache_dir: str | None = None
) -> Iterator[dict[str, Any]]:
    """Rows of runs as they finish on Dask (a new client unless `client`, which is left open)."""
    from distributed import as_completed

    own = client is None
    cluster = None
    if own:
        client, cluster = dask_client(workers, scheduler)
    futures: list[Any] = []
    try:
        # the key names the case's run ids, so resubmitting a case to a long-lived cluster reuses its result
        cases = groups(runs)
        futures = [
            client.submit(run_group, g, cache_dir, key=f"fcbridge-sweep-{_group_key(g)}", pure=False) for g in cases
        ]
        by_key = {f.key: g for f, g in zip(futures, cases)}
        for fut in as_completed(futures):
            try:
                yield from fut.result()
            except Exception as exc:  # e.g. KilledWorker
                yield from (_executor_error_row(r, exc) for r in by_key[fut.key])
            fut.release()
    finally:
        if own:
            client.close()
            if cluster is not None:
                cluster.close()
        else:
            for fut in futures:
                fut.release()
