"""One run as a worker flies it (run_one: a table row, never an exception) and the executors: a local pool, Dask."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import numpy as np

from fcbridge.config import apply_overrides, config_from_dict
from sim.closed_loop import fly
from sim.sweep.plan import RunSpec

__all__ = ["EXECUTOR_ERROR", "RunDiverged", "run_one", "local_pool", "dask_client"]


EXECUTOR_ERROR = "executor: "  # a run the executor lost (e.g. a killed worker): retried on resume


class RunDiverged(RuntimeError):
    """The closed loop produced a non-finite state or metric."""


def _fly(run: RunSpec) -> dict[str, Any]:
    config = config_from_dict(apply_overrides(run.base_data, run.overrides))
    flown = fly(config, run.variant, plant=run.plant)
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
    for key in ("certified_fraction", "saturated_fraction", "fallback_ticks"):
        out[key] = flown.stats[key]
    out["hold_ticks"] = int(rec.hold_ticks)
    out["alpha_trim_1_s"] = float(flown.gains.alpha)
    # what a calibration of sound_K+mean_dK needs (results.csv has no columns for them)
    out["ticks"] = int(rec.delta_k.shape[0])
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


def run_one(run: RunSpec) -> dict[str, Any]:
    """Fly one run and return its table row; any failure inside the run becomes the row's `error`."""
    row = _base_row(run)
    try:
        row.update(_fly(run))
        row["error"] = ""
    except Exception as exc:  # a failed run is a row, never a crashed sweep
        row["error"] = _one_line(f"{type(exc).__name__}: {exc}")
    return row


def _executor_error_row(run: RunSpec, exc: BaseException) -> dict[str, Any]:
    row = _base_row(run)
    row["error"] = EXECUTOR_ERROR + _one_line(f"{type(exc).__name__}: {exc}")
    return row


def _iter_local(runs: list[RunSpec], workers: int, pool: Any = None) -> Iterator[dict[str, Any]]:
    """Rows of runs as they finish on a process pool (a new one unless `pool`, which is left running)."""
    from concurrent.futures import as_completed

    own = pool is None
    pool = pool if pool is not None else local_pool(workers)
    futures: dict[Any, RunSpec] = {}
    try:
        futures = {pool.submit(run_one, r): r for r in runs}
        for fut in as_completed(futures):
            try:
                yield fut.result()
            except Exception as exc:  # e.g. BrokenProcessPool when a worker is killed
                yield _executor_error_row(futures[fut], exc)
    finally:
        if own:
            pool.shutdown(wait=True, cancel_futures=True)
        else:
            for fut in futures:
                fut.cancel()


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
    runs: list[RunSpec], workers: int, scheduler: str | None, client: Any = None
) -> Iterator[dict[str, Any]]:
    """Rows of runs as they finish on Dask (a new client unless `client`, which is left open)."""
    from distributed import as_completed

    own = client is None
    cluster = None
    if own:
        client, cluster = dask_client(workers, scheduler)
    futures: list[Any] = []
    try:
        # the key is the run id, so resubmitting a run to a long-lived cluster reuses its result
        futures = [client.submit(run_one, r, key=f"fcbridge-sweep-{r.run_id}", pure=False) for r in runs]
        by_key = {f.key: r for f, r in zip(futures, runs)}
        for fut in as_completed(futures):
            try:
                yield fut.result()
            except Exception as exc:  # e.g. KilledWorker
                yield _executor_error_row(by_key[fut.key], exc)
            fut.release()
    finally:
        if own:
            client.close()
            if cluster is not None:
                cluster.close()
        else:
            for fut in futures:
                fut.release()
