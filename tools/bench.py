"""Benchmark: stage-2 backends, the whole control tick, stage 1, lockstep and real-time runs.

    python tools/bench.py [--quick | --long] [--json PATH]

Everything is measured in one process run, methods interleaved state by state, so that the
ratios are comparable on a noisy machine (this one varies about 2× between passes). Methods:

* stage2.<method>: ``CompensationPolicy.step`` per call, i.e. H = JᵀP + PJ and G = PL2, the
  backend's solve, and the independent numpy verification (``verified_rate``), over states
  (x, u) of a simulated closed-loop trajectory of the scenario (sim.closed_loop). rebuild = a
  fresh cvxpy problem per call, dpp = cvxpy with Parameters, clarabel_direct = Clarabel with
  in-place data updates, fast = the compiled interior-point method, default = the backend the
  config names (what the daemon runs).
* stage2_region.<method>: ``RegionCompensationPolicy.step`` per call on the same states: the
  per-tick problem inside the stage-1 saturation region (sector LMI with T and G, the inclusion
  rows as second-order cones, ‖K + ΔK‖₂ ≤ k_max, the box) and its numpy verification with
  fcbridge.control.region. Until stage 1 designs the region, the bench builds one by hand from the
  sound P and K (T = 0.3 I, G = 0.2 K, c half the largest level K's rows allow, d̄ = 0.25, k_max =
  7.5); the region's source is in the JSON. Same methods but "default"; --quick uses every fifth
  state here (cvxpy rebuilt per call costs ≈ 50 ms). Besides the wall-clock percentiles, cpu_*_ms: the
  thread's CPU time of the same calls (what a loaded machine's waiting leaves out), and for fast
  state_p99_ms: the p99 over the states of each state's best of 3 more calls (the solver's cost per state
  without the scheduler's).
* stage2_tracking_<objective>.<method>: ``TrackingCompensationPolicy.step`` (the tick's objective from ξ̂, the
  solve, the region verification; solve_only_*: the backend's solve time within it; state_p99_ms as above) per call over ticks of the same trajectory, for the tracking objectives
  cost_to_go and horizon: cvxpy (the reference), clarabel_direct and fast (the compiled barrier method); decay_fast
  is the region policy with the compiled solver on the same states, interleaved, for the ratio in one run;
  fast and decay_fast ``sequential``: each alone over the states in trajectory order (the controller's order).
* tick: estimator update + Controller.tick (stage 2 + PID) + encoding of the SET_ATTITUDE_TARGET
  and NZ_TGT frames with fcbridge.link's MavCodec, replaying the same trajectory's measurements; tick_fast
  the same with compensation.backend = "fast", tick_decay_fast and tick_tracking_horizon with the fast backend
  and the objective "decay" and "horizon".
* stage1_s: the sound stage-1 design (bisection) of the config.
* lockstep: ``fcbridge --sim kinematic|jsbsim`` as a subprocess, real_time_factor from summary.json; then
  the run's received frames replayed into a fresh DaemonCore (``*_daemon_replay``): the daemon's own CPU
  per tick, best of 5, and whether the replay sends byte-identical targets (a lockstep run is deterministic);
  ``kinematic_flown``: that run's own tick_ms, stage2_ms (the stage-2 step: objective, solve, verification) and
  solve_ms (p50, p99), as the daemon flew them.
* realtime.<rate>: the vehicle (``python -m sim.serve --realtime``) and the daemon
  (``fcbridge daemon --engage``) as subprocesses with a UDP relay between them in this process.
  Latency = target received from the daemon − last message of its telemetry set (ATTITUDE,
  GLOBAL_POSITION_INT, SCALED_IMU with that time_boot_ms) forwarded to the daemon, both stamped
  at the relay's sockets; a deadline miss is an engaged telemetry set whose target did not come
  back within one control period (or never). realtime_fast: the same with compensation.backend=fast.
* sweep (--sweep-baseline DIR, or alone with --sweep-only): runs/s of ``python -m sim.sweep`` (one worker, process
  start-up included) on a small kinematic study (--sweep-cases cases × 4 variants), this checkout and DIR (another
  checkout, e.g. the code before a change) alternating; ratio_new_over_baseline and how far the tables are apart.
  --sweep-set KEY=VALUE sets a key in this checkout's runs only (a baseline older than the key flies its one
  behaviour: compensation.objective=decay compares online ΔK like for like with code before the tracking objectives).
  compiled_solvers_loaded per side, with a note naming each library a side could not load: a checkout whose
  compiled stage-2 libraries were never built (a fresh worktree) flies stage 2 as Clarabel and looks slow.
* memory (--long only): the daemon's resident set (/proc/PID/status) over a 10-minute real-time run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from fcbridge.compensation import tracking_settings  # noqa: E402
from fcbridge.config import Config, ConfigError, apply_overrides, load_config  # noqa: E402
from fcbridge.control.jacobian import closed_loop_blocks, closed_loop_jacobian  # noqa: E402
from fcbridge.control.region.certificate import SaturationRegion  # noqa: E402
from fcbridge.control.stage2.backends import make_solver
from fcbridge.control.stage2.backends.clarabel_backend import ClarabelStage2Solver  # noqa: E402
from fcbridge.control.stage2.backends.clarabel_region import ClarabelRegionStage2Solver  # noqa: E402
from fcbridge.control.stage2.backends.cvxpy_backend import (
    CvxpyRegionStage2Solver,
    CvxpyStage2Solver,
    RebuiltRegionStage2Solver,
    RebuiltStage2Solver,
)
from fcbridge.control.stage2.backends.native_frozen_time import FastStage2Solver, make_fast_stage2_solver
from fcbridge.control.stage2.backends.native_region import FastRegionStage2Solver, make_fast_region_solver  # noqa: E402
from fcbridge.control.stage2.backends.native_tracking import FastTrackingSolver, make_fast_tracking_solver
from fcbridge.control.stage2.backends.tracking_clarabel import ClarabelTrackingSolver
from fcbridge.control.stage2.backends.tracking_cvxpy import CvxpyTrackingSolver
from fcbridge.control.stage2.policy import CompensationPolicy, RegionCompensationPolicy
from fcbridge.control.stage2.problems.frozen_time import frozen_time_problem
from fcbridge.control.stage2.problems.region import region_stage2_problem
from fcbridge.control.stage2.problems.tracking import tracking_problem
from fcbridge.control.stage2.tracking_policy import TrackingCompensationPolicy
from fcbridge.controller import build_controller  # noqa: E402
from fcbridge.estimate.flight_path.config import EstimatorConfig
from fcbridge.estimate.flight_path.estimator import FlightPathEstimator
from fcbridge.estimate.flight_path.measurement import measurement_from_velocity
from fcbridge.gains import design_from_config, lqr_design, plant_from_config, resolve_gains  # noqa: E402
from fcbridge.link.constants import (  # noqa: E402
    AUTOPILOT_COMPONENT_ID,
    COMPANION_COMPONENT_ID,
    MSG_ID_HEARTBEAT,
    MSG_ID_SET_ATTITUDE_TARGET,
    NZ_TARGET_NAME,
    TELEMETRY_SET_IDS,
    PlaneMode,
)
from fcbridge.link.framing import MavCodec, MAVLinkMessage  # noqa: E402
from fcbridge.link.messages.housekeeping import NamedValueFloat, heartbeat_from_wire, named_value_float_to_wire  # noqa: E402
from fcbridge.link.messages.targets import attitude_target_to_wire  # noqa: E402
from fcbridge.orchestrate.defaults import companion_connect_url, companion_listen_url  # noqa: E402
from fcbridge.orchestrate.vehicle_process import VehicleArgs, VehicleProcess, VehicleStartError  # noqa: E402
from sim.closed_loop import run_closed_loop  # noqa: E402

METHODS = ("rebuild", "dpp", "clarabel_direct", "fast", "default")
REGION_METHODS = ("rebuild", "dpp", "clarabel_direct", "fast")
TRACKING_METHODS = ("cvxpy", "clarabel_direct", "fast")


def _pcts(ms: np.ndarray) -> dict[str, float]:
    return {"p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(np.max(ms))}


# ------------------------------------------------------------------------------------------ stage 1/2


def bench_stage1(config: Config) -> float:
    t0 = time.perf_counter()
    res = design_from_config(config, "sound")
    dt = time.perf_counter() - t0
    if res.K is None or not res.certificate_ok:
        raise RuntimeError(f"stage-1 design failed: {res.status}")
    return dt


def trajectory_states(config: Config, count: int) -> tuple[np.ndarray, np.ndarray, Any]:
    """(x_k, u_k) at `count` ticks spread evenly over one closed-loop run of the scenario."""
    gains = resolve_gains(config)
    plant = plant_from_config(config)
    rec = run_closed_loop(config, build_controller(config, gains, plant))
    idx = np.linspace(0, rec.x.shape[0] - 2, count).round().astype(int)
    return rec.x[idx], rec.u[idx], rec


def bench_stage2_tracking(config: Config, rec: Any, count: int) -> dict[str, Any]:
    """TrackingCompensationPolicy.step (objective + solve + verify) per method for each tracking objective over
    `count` ticks of the trajectory (x, u, ξ̂), interleaved with the decay fast solver (RegionCompensationPolicy
    with the compiled region solver) on the same states, so that their ratio comes from one run."""
    gains, plant, c = resolve_gains(config), plant_from_config(config), config.compensation
    region, tau_min, _ = design_region(config)
    base = region_stage2_problem(region, gains.K, c.delta, c.rho)
    lqr = lqr_design(config, plant)
    idx = np.linspace(0, rec.xi.shape[0] - 1, count).round().astype(int)
    data = []
    for k in idx:
        L1, L2 = closed_loop_blocks(plant.A(rec.x[k], rec.u[k]), plant.B(rec.x[k], rec.u[k]))
        data.append((closed_loop_jacobian(L1, L2, gains.K), L2, np.asarray(rec.xi[k], dtype=float)))
    decay = RegionCompensationPolicy(make_fast_region_solver(base), base, tau_min)
    out: dict[str, Any] = {"tracking_states": len(data)}
    for objective in ("cost_to_go", "horizon"):
        pr = tracking_problem(base, tracking_settings(c, objective), lqr.S, lqr.Q, tau_min)
        fast = make_fast_tracking_solver(pr)
        solvers = {"cvxpy": CvxpyTrackingSolver(pr), "clarabel_direct": ClarabelTrackingSolver(pr), "fast": fast}
        pols = {k: TrackingCompensationPolicy(s, pr, tau_min) for k, s in solvers.items()}
        M = (*TRACKING_METHODS, "decay_fast")
        times = {k: np.zeros(len(data)) for k in M}
        solve_ms = {k: np.zeros(len(data)) for k in M}
        values = {k: np.zeros(len(data)) for k in TRACKING_METHODS}
        verified = {k: 0 for k in M}
        for i, (J, L2, xi) in enumerate(data):
            for k in M[i % len(M) :] + M[: i % len(M)]:
                t0 = time.perf_counter()
                res = decay.step(J, L2) if k == "decay_fast" else pols[k].step(J, L2, xi)
                times[k][i] = 1e3 * (time.perf_counter() - t0)
                solve_ms[k][i] = 1e3 * res.solve_time_s
                verified[k] += bool(res.verified)
                if k != "decay_fast":
                    x = np.zeros(pr.n_vars)
                    x[: res.delta_k.size] = res.delta_k.ravel()
                    values[k][i] = pols[k].last_objective.value(x)
        r = {k: {**_pcts(times[k]), "verified_fraction": verified[k] / len(data)} for k in M}
        decay_data = [(J, L2) for J, L2, _ in data]
        r["fast"]["state_p99_ms"] = _best_of_p99(pols["fast"], data)
        r["decay_fast"]["state_p99_ms"] = _best_of_p99(decay, decay_data)
        # each alone, in trajectory order (the controller's order), one after the other
        r["fast"]["sequential"] = _sequential_pcts(pols["fast"], data)
        r["decay_fast"]["sequential"] = _sequential_pcts(decay, decay_data)
        for k in M:  # the backend's solve alone (the policy's solve_time_s), inside the step above
            r[k]["solve_only_p50_ms"] = float(np.percentile(solve_ms[k], 50))
            r[k]["solve_only_p99_ms"] = float(np.percentile(solve_ms[k], 99))
        ref = values["cvxpy"]
        r["objective_agreement_rel_vs_cvxpy"] = {
            k: float(np.max(np.abs(values[k] - ref) / np.maximum(np.abs(ref), 1e-12)))
            for k in ("clarabel_direct", "fast")
        }
        p50 = {k: r[k]["p50_ms"] for k in M}
        r["ratios"] = {
            "cvxpy_over_fast": p50["cvxpy"] / p50["fast"],
            "clarabel_direct_over_fast": p50["clarabel_direct"] / p50["fast"],
            "fast_over_decay_fast": p50["fast"] / p50["decay_fast"],
        }
        r["fast_native"] = isinstance(fast, FastTrackingSolver)
        r["fast_native_failures"] = int(getattr(fast, "native_failures", 0))
        out[f"stage2_tracking_{objective}"] = r
    return out


def _solvers(config: Config, P: np.ndarray, m: int) -> tuple[dict[str, Any], list[str]]:
    c = config.compensation
    notes = []
    fast = make_fast_stage2_solver(P, m, c.delta, c.rho)
    if not isinstance(fast, FastStage2Solver):
        notes.append("fast: compiled solver unavailable, the 'fast' line is Clarabel direct")
    solvers = {
        "rebuild": RebuiltStage2Solver(P, m, c.delta, c.rho),
        "dpp": CvxpyStage2Solver(P, m, c.delta, c.rho),
        "clarabel_direct": ClarabelStage2Solver(P, m, c.delta, c.rho),
        "fast": fast,
        "default": make_solver(frozen_time_problem(P, m, c.delta, c.rho), c.backend),
    }
    return solvers, notes


def bench_stage2(config: Config, xs: np.ndarray, us: np.ndarray) -> dict[str, Any]:
    gains = resolve_gains(config)
    plant = plant_from_config(config)
    c = config.compensation
    solvers, notes = _solvers(config, gains.P, plant.n_inputs)
    problem = frozen_time_problem(gains.P, plant.n_inputs, c.delta, c.rho)
    policies = {k: CompensationPolicy(s, problem, c.tau_min) for k, s in solvers.items()}
    data = []
    for x, u in zip(xs, us):
        L1, L2 = closed_loop_blocks(plant.A(x, u), plant.B(x, u))
        data.append((closed_loop_jacobian(L1, L2, gains.K), L2))
    for J, L2 in data[:5]:  # warm-up: cvxpy's caches, first-call allocations
        for pol in policies.values():
            pol.step(J, L2)
    for pol in policies.values():
        pol.reset()
    times = {k: np.zeros(len(data)) for k in METHODS}
    taus = {k: np.zeros(len(data)) for k in METHODS}
    verified = {k: 0 for k in METHODS}
    from_solver = {k: 0 for k in METHODS}
    clock = time.perf_counter
    for i, (J, L2) in enumerate(data):
        # interleaved, in an order rotated per state: every method sees the same machine state
        # and none always runs right after the cache-thrashing cvxpy calls
        for k in METHODS[i % len(METHODS) :] + METHODS[: i % len(METHODS)]:
            pol = policies[k]
            t0 = clock()
            res = pol.step(J, L2)
            times[k][i] = 1e3 * (clock() - t0)
            taus[k][i] = res.tau_solver
            verified[k] += bool(res.verified)
            from_solver[k] += res.source == "solver"
    out: dict[str, Any] = {k: _pcts(times[k]) for k in METHODS}
    for k in METHODS:
        out[k]["verified_fraction"] = verified[k] / len(data)
        out[k]["solver_fraction"] = from_solver[k] / len(data)
    ref = taus["clarabel_direct"]
    by = {k: float(np.nanmax(np.abs(taus[k] - ref))) for k in METHODS if k != "clarabel_direct"}
    fast = solvers["fast"]
    return {
        "stage2": out,
        "tau_agreement": max(by.values()),
        "tau_agreement_vs_clarabel_direct": by,
        "states": len(data),
        "backend_default": c.backend,
        "fast_native_failures": int(getattr(fast, "native_failures", 0)),
        "notes": notes,
    }


def design_region(config: Config) -> tuple[SaturationRegion, float, str]:
    """The stage-1 region the controller flies with (the design's own P, T, G, c) and its τ_min."""
    gains = resolve_gains(config)
    if gains.region is None:
        raise RuntimeError("the scenario's design has no saturation region to benchmark")
    tau_min = config.certificate.tau_min_fraction * gains.region.beta
    return (
        gains.region,
        tau_min,
        f"stage-1 region of the scenario (c = {gains.region.level:.3g}, β = {gains.region.beta:.3g})",
    )


def _best_of_p99(policy: Any, data: list, repeats: int = 3) -> float:
    """p99 over the states of each state's fastest of `repeats` calls (ms): the per-state cost, scheduler aside.

    data: (J, L2) per state for a region policy, (J, L2, ξ̂) for a tracking policy (the arguments of its step)."""
    clock = time.perf_counter
    best = np.full(len(data), np.inf)
    for _ in range(repeats):
        for i, args in enumerate(data):
            t0 = clock()
            policy.step(*args)
            best[i] = min(best[i], 1e3 * (clock() - t0))
    return float(np.percentile(best, 99))


def _sequential_pcts(policy: Any, data: list, passes: int = 3) -> dict[str, float]:
    """p50/p99 (ms) of policy.step over the states in trajectory order, nothing else in between, ``passes`` times:
    the controller's order of calls (the interleaved figures put the reference backends' work between two calls).

    data: the arguments of each state's step, as for _best_of_p99."""
    policy.reset()
    ms = []
    clock = time.perf_counter
    for _ in range(passes):
        for args in data:
            t0 = clock()
            policy.step(*args)
            ms.append(1e3 * (clock() - t0))
    return _pcts(np.asarray(ms))


def bench_stage2_region(config: Config, xs: np.ndarray, us: np.ndarray) -> dict[str, Any]:
    """RegionCompensationPolicy.step (solve + verify) per method over the same states, interleaved."""
    gains = resolve_gains(config)
    plant = plant_from_config(config)
    c = config.compensation
    region, tau_min, source = design_region(config)
    pr = region_stage2_problem(region, gains.K, c.delta, c.rho)
    notes = []
    fast = make_fast_region_solver(pr)
    if not isinstance(fast, FastRegionStage2Solver):
        notes.append("region fast: compiled solver unavailable, the 'fast' line is Clarabel direct")
    solvers = {
        "rebuild": RebuiltRegionStage2Solver(pr),
        "dpp": CvxpyRegionStage2Solver(pr),
        "clarabel_direct": ClarabelRegionStage2Solver(pr),
        "fast": fast,
    }
    policies = {k: RegionCompensationPolicy(s, pr, tau_min) for k, s in solvers.items()}
    data = []
    for x, u in zip(xs, us):
        L1, L2 = closed_loop_blocks(plant.A(x, u), plant.B(x, u))
        data.append((closed_loop_jacobian(L1, L2, gains.K), L2))
    for J, L2 in data[:5]:
        for pol in policies.values():
            pol.step(J, L2)
    for pol in policies.values():
        pol.reset()
    M = REGION_METHODS
    times = {k: np.zeros(len(data)) for k in M}
    cpu_times = {k: np.zeros(len(data)) for k in M}
    taus = {k: np.zeros(len(data)) for k in M}
    verified = {k: 0 for k in M}
    from_solver = {k: 0 for k in M}
    clock, cpu = time.perf_counter, time.thread_time
    for i, (J, L2) in enumerate(data):
        for k in M[i % len(M) :] + M[: i % len(M)]:
            c0 = cpu()
            t0 = clock()
            res = policies[k].step(J, L2)
            times[k][i] = 1e3 * (clock() - t0)
            cpu_times[k][i] = 1e3 * (cpu() - c0)
            taus[k][i] = res.tau_solver
            verified[k] += bool(res.verified)
            from_solver[k] += res.source == "solver"
    out: dict[str, Any] = {k: _pcts(times[k]) for k in M}
    for k in M:
        out[k].update({f"cpu_{q}": v for q, v in _pcts(cpu_times[k]).items()})
        out[k]["verified_fraction"] = verified[k] / len(data)
        out[k]["solver_fraction"] = from_solver[k] / len(data)
    out["fast"]["state_p99_ms"] = _best_of_p99(policies["fast"], data)
    out["fast"]["sequential"] = _sequential_pcts(policies["fast"], data)
    ref = taus["dpp"]
    by = {k: float(np.nanmax(np.abs(taus[k] - ref) / np.maximum(1.0, np.abs(ref)))) for k in M if k != "dpp"}
    p50 = {k: out[k]["p50_ms"] for k in M}
    ratios = {
        "rebuild_over_fast": p50["rebuild"] / p50["fast"],
        "dpp_over_fast": p50["dpp"] / p50["fast"],
        "clarabel_direct_over_fast": p50["clarabel_direct"] / p50["fast"],
    }
    return {
        "stage2_region": out,
        "ratios_region": ratios,
        "tau_agreement_region_rel_vs_dpp": by,
        "tau_agreement_region": max(by.values()),
        "region_states": len(data),
        "region_source": source,
        "region_fast_native_failures": int(getattr(fast, "native_failures", 0)),
        "notes": notes,
    }


# ------------------------------------------------------------------------------------------ tick


def bench_tick(config: Config, rec: Any, backend: str) -> dict[str, float]:
    """Replay the trajectory's measurements through estimator → controller → codec, per tick."""
    cfg = config.replace(compensation=dataclasses.replace(config.compensation, backend=backend))
    gains = resolve_gains(cfg)
    plant = plant_from_config(cfg)
    ctrl = build_controller(cfg, gains, plant)
    est = FlightPathEstimator(plant, EstimatorConfig())
    codec = MavCodec(1, COMPANION_COMPONENT_ID)
    V = cfg.scenario.airspeed_m_s
    dt = cfg.scenario.dt_s
    n = rec.x.shape[0] - 1

    def meas(k: int):
        chi, gam = rec.x[k]
        return measurement_from_velocity(
            k * dt,
            V * math.cos(gam) * math.cos(chi),
            V * math.cos(gam) * math.sin(chi),
            -V * math.sin(gam),
            float(rec.u[k, 0]),
            float(rec.u[k, 1]),
        )

    est.reset(meas(0))
    ctrl.reset(rec.u[0])
    out = np.zeros(n)
    clock = time.perf_counter
    for k in range(1, n + 1):
        m = meas(k)
        t0 = clock()
        e = est.update(m)
        tk = ctrl.tick(e.state, e.rate, dt)
        boot_ms = int(round(1000 * k * dt))
        frames = codec.encode(named_value_float_to_wire(NamedValueFloat(boot_ms, NZ_TARGET_NAME, float(tk.u[1]))))
        frames += codec.encode(
            attitude_target_to_wire(
                time_boot_ms=boot_ms,
                roll_rad=float(tk.u[0]),
                pitch_rad=float(e.state[1]),
                yaw_rad=0.0,
                load_factor=float(tk.u[1]),
                flight_path_rad=float(e.state[1]),
                airspeed_m_s=V,
            )
        )
        out[k - 1] = 1e3 * (clock() - t0)
    return {
        "p50_ms": float(np.percentile(out, 50)),
        "p99_ms": float(np.percentile(out, 99)),
        "max_ms": float(np.max(out)),
        "ticks": int(n),
    }


# ------------------------------------------------------------------------------------------ subprocesses


def _py() -> list[str]:
    return [sys.executable]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def bench_lockstep(
    plant: str,
    duration_s: float | None,
    cfg_args: list[str],
    timeout_s: float,
    replay: dict[str, Any] | None = None,
    latency: dict[str, Any] | None = None,
) -> tuple[float | None, str]:
    """real_time_factor of `fcbridge --sim PLANT` over UDP in lockstep, or (None, why). With ``replay`` (a
    dict), the run's daemon.tlog is also replayed into a fresh DaemonCore (bench_daemon_replay) into it; with
    ``latency`` (a dict), the run's own tick_ms, stage2_ms and solve_ms percentiles (summary.json) go into it: the
    tick and its stage-2 step as the daemon flew them, the vehicle's process running between two ticks."""
    with tempfile.TemporaryDirectory(prefix=f"bench-{plant}-") as d:
        cmd = _py() + [
            "-m",
            "fcbridge.cli",
            "--sim",
            plant,
            "--out",
            d,
            "--companion-port",
            "0",
            "--gcs",
            "none",
            "--no-plot",
        ]
        if duration_s is not None:
            cmd += ["--duration", str(duration_s)]
        cmd += cfg_args
        try:
            proc = subprocess.run(cmd, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return None, f"fcbridge --sim {plant} did not finish within {timeout_s:g} s"
        summary = Path(d) / "summary.json"
        if proc.returncode != 0 or not summary.is_file():
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
            return None, f"fcbridge --sim {plant} failed (exit {proc.returncode}): {tail[0][:200]}"
        doc = json.loads(summary.read_text())
        rtf = doc.get("real_time_factor")
        if latency is not None:
            latency.update({k: doc.get(k) for k in ("tick_ms", "stage2_ms", "solve_ms")})
        if replay is not None:
            replay.update(bench_daemon_replay(Path(d), plant, cfg_args))
        return (float(rtf) if rtf is not None else None), ""


def bench_daemon_replay(run_dir: Path, plant: str, cfg_args: list[str], repeats: int = 5) -> dict[str, Any]:
    """The daemon's CPU per lockstep tick, without the vehicle or the sockets: the run's received frames
    (daemon.tlog) fed to a fresh DaemonCore on the recorded times, best of ``repeats``.

    A lockstep run is deterministic, so the replayed core must send byte-identical targets to the
    recorded ones (``targets_identical``); that makes this a noise-free measure of the daemon's own work
    (decode, estimator, controller, encode) per tick, apart from the two processes' interplay.
    """
    from fcbridge.daemon.core import DaemonCore
    from fcbridge.daemon.options import DaemonOptions
    from fcbridge.link.tlog import read_tlog
    from fcbridge.orchestrate.sim_entry import default_scenario

    reader = MavCodec(255, 190)
    received: list[tuple[float, bytes]] = []
    recorded: list[bytes] = []
    for ts, frame in read_tlog((run_dir / "daemon.tlog").read_bytes()):
        for m in reader.decode(frame):
            if m.get_srcComponent() != COMPANION_COMPONENT_ID:
                received.append((ts, frame))
            elif m.get_msgId() == MSG_ID_SET_ATTITUDE_TARGET:
                recorded.append(bytes(m.get_payload()))
    if not received or not recorded:
        return {"daemon_replay_note": "no frames in the run's tlog"}
    # the run's own configuration: the plant's scenario unless --config was given, and the overrides
    cfg_path = cfg_args[cfg_args.index("--config") + 1] if "--config" in cfg_args else default_scenario(plant)
    sets = [cfg_args[i + 1] for i, a in enumerate(cfg_args) if a == "--set"]
    config = load_config(str(cfg_path) if cfg_path else None, sets)
    summary = json.loads((run_dir / "summary.json").read_text())
    options = DaemonOptions(
        auto_engage=True,
        duration_s=float(summary.get("duration_s") or config.scenario.duration_s),
        enforce_solve_budget=False,
        link_timeout_s=3.0,
    )
    t0 = received[0][0]
    best, sent = math.inf, []
    for _ in range(repeats):
        core = DaemonCore(config, options, wall_clock=lambda: 1.7e9)
        sent, cpu = [], 0.0
        for ts, frame in received:
            c0 = time.perf_counter()
            core.receive(frame, ts - t0)
            core.poll(ts - t0)
            out = core.take_outgoing()
            core.finish_tick()
            cpu += time.perf_counter() - c0
            for frames in out:
                for f in frames:
                    sent += [
                        bytes(m.get_payload()) for m in reader.decode(f) if m.get_msgId() == MSG_ID_SET_ATTITUDE_TARGET
                    ]
        best = min(best, cpu)
    # the recorded run may have sent one more (its last, after the duration) than the replay
    identical = sent == recorded[: len(sent)] and 0 <= len(recorded) - len(sent) <= 1
    return {
        "daemon_cpu_ms_per_tick": 1e3 * best / len(sent) if sent else None,
        "daemon_replay_targets": len(sent),
        "targets_identical": identical,
    }


def _engaged_heartbeat(msg: MAVLinkMessage) -> bool:
    """The vehicle's HEARTBEAT says armed in GUIDED."""
    hb = heartbeat_from_wire(msg)
    return msg.get_srcComponent() == AUTOPILOT_COMPONENT_ID and hb.armed and hb.custom_mode == PlaneMode.GUIDED


class Relay:
    """UDP relay daemon ⇄ vehicle that stamps telemetry sets and targets at its sockets."""

    def __init__(self, vehicle_port: int) -> None:
        self.daemon_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.daemon_side.bind(("127.0.0.1", 0))
        self.vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_side.bind(("127.0.0.1", 0))
        self.vehicle = ("127.0.0.1", vehicle_port)
        self.port = self.daemon_side.getsockname()[1]
        self._daemon_addr: tuple[str, int] | None = None
        self._stop = threading.Event()
        self.sets: dict[int, dict[int, float]] = {}  # time_boot_ms → msgid → forward time
        self.targets: dict[int, float] = {}  # time_boot_ms → first receive time
        self.engaged_at: float | None = None
        # one decoder per direction (the relay only reads; it forwards the datagrams untouched)
        self._from_daemon = MavCodec(255, 0)
        self._from_vehicle = MavCodec(255, 0)
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        """Stop forwarding (idempotent); analyse() only after this, the thread writes the tables."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(5)
        self.daemon_side.close()
        self.vehicle_side.close()

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.daemon_side, selectors.EVENT_READ, "d")
        sel.register(self.vehicle_side, selectors.EVENT_READ, "v")
        clock = time.perf_counter
        while not self._stop.is_set():
            for key, _ in sel.select(0.05):
                sock = key.fileobj
                try:
                    data, addr = sock.recvfrom(65535)  # type: ignore[union-attr]
                except OSError:
                    continue
                now = clock()
                if key.data == "d":
                    self._daemon_addr = addr
                    self.vehicle_side.sendto(data, self.vehicle)
                    for msg in self._from_daemon.decode(data):
                        if msg.get_msgId() == MSG_ID_SET_ATTITUDE_TARGET:
                            self.targets.setdefault(int(msg.time_boot_ms), now)
                elif self._daemon_addr is not None:
                    self.daemon_side.sendto(data, self._daemon_addr)
                    sent = clock()
                    for msg in self._from_vehicle.decode(data):
                        msgid = msg.get_msgId()
                        if msgid in TELEMETRY_SET_IDS:
                            self.sets.setdefault(int(msg.time_boot_ms), {}).setdefault(msgid, sent)
                        elif msgid == MSG_ID_HEARTBEAT and self.engaged_at is None and _engaged_heartbeat(msg):
                            self.engaged_at = now
        sel.close()

    def analyse(self, period_s: float, skip_s: float = 1.0) -> dict[str, Any]:
        """Rate, misses and latency over the engaged part of the run (first skip_s after engagement dropped)."""
        if self.engaged_at is None:
            return {
                "achieved_hz": None,
                "miss_fraction": None,
                "latency_p50_ms": None,
                "latency_p99_ms": None,
                "note": "the vehicle never reported GUIDED + armed",
            }
        t_from = self.engaged_at + skip_s
        # the daemon stops after its engaged duration while the vehicle streams on: the window
        # ends with the last target received
        t_to = max(self.targets.values()) if self.targets else -math.inf
        complete = {ms: max(v.values()) for ms, v in self.sets.items() if len(v) == 3}
        window = sorted(ms for ms, t in complete.items() if t_from <= t <= t_to)
        if not window:
            return {
                "achieved_hz": None,
                "miss_fraction": None,
                "latency_p50_ms": None,
                "latency_p99_ms": None,
                "note": "no engaged telemetry sets",
            }
        lat, missed = [], 0
        for ms in window:
            t_tgt = self.targets.get(ms)
            if t_tgt is None or t_tgt - complete[ms] > period_s:
                missed += 1
            if t_tgt is not None:
                lat.append(1e3 * (t_tgt - complete[ms]))
        t0, t1 = complete[window[0]], complete[window[-1]]
        got = [ms for ms in window if ms in self.targets]
        hz = (len(got) - 1) / (self.targets[got[-1]] - self.targets[got[0]]) if len(got) > 1 and t1 > t0 else None
        lat_a = np.array(lat) if lat else np.array([math.nan])
        return {
            "achieved_hz": hz,
            "miss_fraction": missed / len(window),
            "latency_p50_ms": float(np.percentile(lat_a, 50)),
            "latency_p99_ms": float(np.percentile(lat_a, 99)),
            "latency_max_ms": float(np.max(lat_a)),
            "sets": len(window),
            "telemetry_hz": (len(window) - 1) / (t1 - t0) if t1 > t0 else None,
        }


def _rss_kb(pid: int, field: str = "VmRSS") -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def bench_realtime(
    rate_hz: int, duration_s: float, cfg_args: list[str], on_sample: Callable[[float, int], None] | None = None
) -> dict[str, Any]:
    """Vehicle and daemon in real time at rate_hz through the relay; see the module docstring."""
    dt = 1.0 / rate_hz
    setargs = list(cfg_args) + ["--set", f"scenario.dt_s={dt:g}"]
    vehicle = VehicleProcess(
        VehicleArgs(
            listen_url=companion_listen_url(0),
            gcs_url="none",
            realtime=True,
            duration_s=duration_s + 30.0,
            config_args=tuple(setargs),
        ),
        cwd=str(ROOT),
        env=_env(),
        stderr=subprocess.DEVNULL,
    )
    relay = daemon = None
    try:
        try:
            vehicle.start(30.0)
            relay = Relay(vehicle.companion_port)
        except VehicleStartError:
            return {
                "achieved_hz": None,
                "miss_fraction": None,
                "latency_p50_ms": None,
                "latency_p99_ms": None,
                "note": "the vehicle did not start",
            }
        relay.start()
        daemon = subprocess.Popen(
            _py()
            + [
                "-m",
                "fcbridge.cli",
                "daemon",
                "--connect",
                companion_connect_url(relay.port),
                "--engage",
                "--duration",
                str(duration_s),
                "--heartbeat-wait",
                "20",
                *setargs,
            ],
            cwd=ROOT,
            env=_env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        peak = 0
        t_start = time.monotonic()
        while daemon.poll() is None and time.monotonic() - t_start < duration_s + 60.0:
            time.sleep(0.5)
            rss = _rss_kb(daemon.pid)
            if rss is not None:
                peak = max(peak, rss)
                if on_sample is not None:
                    on_sample(time.monotonic() - t_start, rss)
        hwm = _rss_kb(daemon.pid, "VmHWM") if daemon.poll() is None else None
        _stop(daemon)
        relay.stop()
        res = relay.analyse(dt)
        res["daemon_peak_rss_mb"] = (max(peak, hwm or 0) / 1024.0) if peak else None
        res["daemon_exit"] = daemon.returncode
        return res
    finally:
        if daemon is not None:
            _stop(daemon)
        vehicle.stop()
        if relay is not None:
            relay.stop()


def bench_memory(duration_s: float, cfg_args: list[str]) -> dict[str, Any]:
    samples: list[tuple[float, int]] = []
    rt = bench_realtime(100, duration_s, cfg_args, on_sample=lambda t, kb: samples.append((t, kb)))
    if not samples:
        return {"note": "no RSS samples", "realtime": rt}
    t = np.array([s[0] for s in samples])
    kb = np.array([s[1] for s in samples], dtype=float)
    after = kb[t >= 60.0] if np.any(t >= 60.0) else kb
    base = float(after[0])
    every = max(1, int(round(10.0 / 0.5)))  # one sample in 20 (≈ 10 s) for the record
    series = [[round(float(a), 1), round(float(b) / 1024, 2)] for a, b in zip(t[::every], kb[::every])]
    return {
        "duration_s": duration_s,
        "peak_rss_mb": float(kb.max()) / 1024,
        "peak_at_s": float(t[int(kb.argmax())]),
        "rss_at_60s_mb": base / 1024,
        "final_rss_mb": float(kb[-1]) / 1024,
        "growth_after_first_minute_pct": 100.0 * (after.max() - base) / base,
        "rss_series_s_mb": series,
        "realtime": rt,
    }


# ------------------------------------------------------------------------------------------ report


def _fmt(v: Any, unit: str = "") -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.3f}{unit}" if abs(v) < 1000 else f"{v:.0f}{unit}"
    return f"{v}{unit}"


def tracking_lines(doc: dict[str, Any]) -> list[str]:
    """The table's lines of the tracking objectives (bench_stage2_tracking's keys in ``doc``)."""
    lines: list[str] = []
    for objective in ("cost_to_go", "horizon"):
        r = doc[f"stage2_tracking_{objective}"]
        lines.append("")
        lines.append(
            f"{'tracking ' + objective:<24}{'p50 ms':>10}{'p99 ms':>10}{'max ms':>10}{'verified':>10}"
            f"   ({doc['tracking_states']} states)"
        )
        for k in (*TRACKING_METHODS, "decay_fast"):
            q = r[k]
            lines.append(
                f"{k:<24}{q['p50_ms']:>10.3f}{q['p99_ms']:>10.3f}{q['max_ms']:>10.3f}{100 * q['verified_fraction']:>9.1f}%"
                f"   (solve alone p50 {q['solve_only_p50_ms']:.3f}, p99 {q['solve_only_p99_ms']:.3f})"
            )
        lines.append(
            "ratios (p50): "
            + ", ".join(f"{k} {v:.2f}×" for k, v in r["ratios"].items())
            + "; objective agreement vs cvxpy: "
            + ", ".join(f"{k} {v:.1e}" for k, v in r["objective_agreement_rel_vs_cvxpy"].items())
            + f"; fast native failures {r['fast_native_failures']}"
        )
        lines.append(
            f"p99 over states of the best of 3 calls: fast {r['fast']['state_p99_ms']:.3f} ms, "
            f"decay_fast {r['decay_fast']['state_p99_ms']:.3f} ms"
        )
        fs, ds = r["fast"]["sequential"], r["decay_fast"]["sequential"]
        lines.append(
            f"in trajectory order, alone: fast p50 {fs['p50_ms']:.3f} / p99 {fs['p99_ms']:.3f} ms, "
            f"decay_fast p50 {ds['p50_ms']:.3f} / p99 {ds['p99_ms']:.3f} ms"
        )
    tt, td = doc.get("tick_tracking_horizon"), doc.get("tick_decay_fast")
    if tt and td:
        lines.append(
            f"whole tick, fast, horizon objective: p50 {tt['p50_ms']:.3f} ms, p99 {tt['p99_ms']:.3f} ms "
            f"({doc['tick_tracking_over_decay_p50']:.2f}× the decay objective's, p50 {td['p50_ms']:.3f} ms, in this run)"
        )
    return lines


def table(doc: dict[str, Any]) -> str:
    lines = [
        f"fcbridge benchmark ({doc['mode']}, {doc['stage2_states']} stage-2 states from a "
        f"{doc['trajectory_s']:g} s trajectory, default backend '{doc['backend_default']}')",
        "",
    ]
    lines.append(f"{'stage-2 solve + verify':<24}{'p50 ms':>10}{'p99 ms':>10}{'max ms':>10}{'verified':>10}")
    for k in METHODS:
        r = doc["stage2"][k]
        lines.append(
            f"{k:<24}{r['p50_ms']:>10.3f}{r['p99_ms']:>10.3f}{r['max_ms']:>10.3f}{100 * r['verified_fraction']:>9.1f}%"
        )
    ra = doc["ratios"]
    lines.append("")
    lines.append("ratios (p50): " + ", ".join(f"{k} {v:.1f}×" for k, v in ra.items() if v is not None))
    lines.append(f"τ agreement (max |Δτ| vs clarabel_direct): {doc['tau_agreement']:.2e}")
    lines.append("")
    lines.append(
        f"{'region stage 2 + verify':<24}{'p50 ms':>10}{'p99 ms':>10}{'max ms':>10}{'verified':>10}"
        f"   ({doc['region_states']} states)"
    )
    for k in REGION_METHODS:
        r = doc["stage2_region"][k]
        lines.append(
            f"{k:<24}{r['p50_ms']:>10.3f}{r['p99_ms']:>10.3f}{r['max_ms']:>10.3f}{100 * r['verified_fraction']:>9.1f}%"
            f"   (CPU p50 {r['cpu_p50_ms']:.3f}, p99 {r['cpu_p99_ms']:.3f})"
        )
    fast = doc["stage2_region"]["fast"]
    lines.append(
        f"fast: p99 over states of the best of 3 calls {fast['state_p99_ms']:.3f} ms; in trajectory order, alone, "
        f"p50 {fast['sequential']['p50_ms']:.3f} / p99 {fast['sequential']['p99_ms']:.3f} ms"
    )
    lines.append(
        "ratios (p50): "
        + ", ".join(f"{k} {v:.1f}×" for k, v in doc["ratios_region"].items())
        + f"; region fast over frozen-time fast {doc['region_fast_over_frozen_fast_p50']:.1f}×"
    )
    lines.append(
        f"τ agreement (max relative |Δτ| vs dpp): {doc['tau_agreement_region']:.2e}; region: {doc['region_source']}"
    )
    lines += tracking_lines(doc)
    t, tf = doc["tick"], doc.get("tick_fast")
    lines.append(
        f"whole tick (estimator + stage 2 + PID + encode), default: p50 {t['p50_ms']:.3f} ms, "
        f"p99 {t['p99_ms']:.3f} ms" + (f"; fast: p50 {tf['p50_ms']:.3f} ms, p99 {tf['p99_ms']:.3f} ms" if tf else "")
    )
    lines.append(f"stage 1 (sound design): {doc['stage1_s']:.3f} s")
    ls = doc["lockstep"]
    lines.append(
        "lockstep real-time factor: " + ", ".join(f"{k} {_fmt(v, '×')}" for k, v in ls.items() if k.endswith("rtf"))
    )
    for plant in ("kinematic", "jsbsim"):
        r = ls.get(f"{plant}_daemon_replay") or {}
        if r.get("daemon_cpu_ms_per_tick") is not None:
            lines.append(
                f"  {plant} daemon replay: {r['daemon_cpu_ms_per_tick']:.3f} ms CPU per tick over "
                f"{r['daemon_replay_targets']} ticks, targets identical to the run's: {r['targets_identical']}"
            )
    flown = ls.get("kinematic_flown") or {}
    if flown.get("tick_ms") and flown.get("solve_ms"):
        tk, s2, sv = flown["tick_ms"], flown.get("stage2_ms") or {}, flown["solve_ms"]
        lines.append(
            f"  kinematic run as flown: tick p50 {_fmt(tk.get('p50'))} / p99 {_fmt(tk.get('p99'))} ms, "
            f"stage 2 p50 {_fmt(s2.get('p50'))} / p99 {_fmt(s2.get('p99'))} ms, "
            f"solve p50 {_fmt(sv.get('p50'))} / p99 {_fmt(sv.get('p99'))} ms"
        )
    for note in doc.get("notes", []):
        lines.append(f"  note: {note}")
    lines.append("")
    lines.append(f"{'real time':<13}{'rate Hz':>7}{'miss %':>10}{'lat p50 ms':>12}{'lat p99 ms':>12}{'RSS MB':>9}")
    for label, runs in (("", doc["realtime"]), (" fast", doc.get("realtime_fast") or {})):
        for hz, r in runs.items():
            miss = None if r.get("miss_fraction") is None else 100 * r["miss_fraction"]
            lines.append(
                f"{hz + ' Hz' + label:<13}{_fmt(r.get('achieved_hz')):>7}{_fmt(miss):>10}"
                f"{_fmt(r.get('latency_p50_ms')):>12}{_fmt(r.get('latency_p99_ms')):>12}"
                f"{_fmt(r.get('daemon_peak_rss_mb')):>9}"
            )
    if doc.get("memory"):
        m = doc["memory"]
        lines.append(
            f"memory over {m.get('duration_s', 0):g} s: peak {_fmt(m.get('peak_rss_mb'))} MB, growth after "
            f"the first minute {_fmt(m.get('growth_after_first_minute_pct'))} %"
        )
    lines.append(f"(wall time of the benchmark: {doc['bench_wall_s']:.1f} s)")
    return "\n".join(lines)


# ---- sweep: runs/s of `python -m sim.sweep` on a small kinematic study, this code against a baseline checkout
SWEEP_VARIANTS = ("sound_K", "sound_K+online_dK", "decoupled_PID", "lqr_PI")
_SWEEP_HEAD = """[sweep]
base = "{base}"
seed = 20261216
samples = {cases}
variants = [{variants}]
"""
_SWEEP_RANDOM = """
[random.scenario]
course0_deg = [-120.0, 120.0]
flight_path0_deg = [-45.0, 45.0]
roll0_deg = [-60.0, 60.0]
load_factor0 = [0.5, 2.0]
course_ref_deg = [-30.0, 30.0]
flight_path_ref_deg = [-10.0, 10.0]
airspeed_m_s = [18.0, 35.0]
"""


def sweep_spec(base: str, cases: int, duration_s: float, sets: tuple[str, ...] = ()) -> str:
    """The sweep section's spec: `cases` random kinematic cases × SWEEP_VARIANTS on `base`, every run with the
    duration and disturbance level below and the `section.key=value` overrides `sets` (parsed as `--set` is)."""
    tables = apply_overrides({"scenario": {"duration_s": duration_s, "disturbance_level": 0.5}}, sets)
    names = ", ".join(json.dumps(v) for v in SWEEP_VARIANTS)
    out = [_SWEEP_HEAD.format(base=base, cases=cases, variants=names)]
    for section, table in tables.items():
        out.append(f"\n[set.{section}]\n")
        # JSON's strings, numbers, booleans and arrays of them are TOML's too
        out += [f"{key} = {json.dumps(value)}\n" for key, value in table.items()]
    return "".join(out) + _SWEEP_RANDOM


def _unavailable_solvers(stderr: bytes) -> list[str]:
    """The warnings of a sweep's stderr that a compiled stage-2 library could not be loaded (missing, stale, or
    lacking a function: its backend then ran as Clarabel direct, several times slower, so a checkout without its
    built libraries is not like for like). A problem the compiled method cannot start is not one of them."""
    lines = stderr.decode(errors="replace").splitlines()
    library = ("compiled solver", "rebuild it")
    return sorted(
        {ln.strip()[:300] for ln in lines if "FastSolverFallbackWarning" in ln and any(w in ln for w in library)}
    )


def _sweep_once(
    checkout: Path, spec: Path, out: Path, timeout_s: float
) -> tuple[tuple[float, float] | None, str, list[str]]:
    """(wall s, CPU s) of one `python -m sim.sweep` (one worker, fresh --out: nothing resumed) run from `checkout`;
    CPU = user + system time of it and its workers (RUSAGE_CHILDREN), which a loaded machine inflates far less.
    Then why it failed ("" if it did not), and its warnings of compiled solvers it could not load."""
    import resource

    env = dict(os.environ)
    env["PYTHONPATH"] = str(checkout)
    cmd = _py() + ["-m", "sim.sweep", "--config", str(spec), "--out", str(out), "--workers", "1"]
    ru0, t0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    try:
        proc = subprocess.run(
            cmd + ["--no-progress", "--no-plot"], cwd=checkout, env=env, capture_output=True, timeout=timeout_s
        )
    except subprocess.TimeoutExpired:
        return None, f"sweep from {checkout} did not finish within {timeout_s:g} s", []
    wall, ru1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
    missing = _unavailable_solvers(proc.stderr or b"")
    if proc.returncode != 0 or not (out / "results.csv").is_file():
        tail = (proc.stderr or proc.stdout).decode(errors="replace").strip().splitlines()[-1:] or ["no output"]
        return None, f"sweep from {checkout} failed (exit {proc.returncode}): {tail[0][:200]}", missing
    return (wall, (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)), "", missing


def _sweep_rows(path: Path) -> dict[str, dict[str, str]]:
    import csv

    with path.open(newline="", encoding="utf-8") as fh:
        return {(r["case_index"], r["variant"]): r for r in csv.DictReader(fh)}


def _sweep_agreement(new: Path, old: Path) -> dict[str, Any]:
    """How far this code's results.csv is from the baseline's on the columns both have: the largest relative
    difference of the numeric cells, and the columns whose cells differ at all."""
    a, b = _sweep_rows(new), _sweep_rows(old)
    worst, moved = 0.0, set()
    for key in a.keys() & b.keys():
        for col in a[key].keys() & b[key].keys():
            x, y = a[key][col], b[key][col]
            if x == y or col == "run_id":
                continue
            moved.add(col)
            try:
                fx, fy = float(x), float(y)
                worst = max(worst, abs(fx - fy) / max(abs(fy), 1e-12))
            except ValueError:
                worst = math.inf
    return {"rows_compared": len(a.keys() & b.keys()), "max_rel_diff": worst, "columns_differing": sorted(moved)}


def bench_sweep(
    baseline: Path | None, cases: int, repeats: int, duration_s: float = 20.0, new_sets: tuple[str, ...] = ()
) -> dict[str, Any]:
    """runs/s of a small sweep (`cases` kinematic cases × SWEEP_VARIANTS, one worker, including process start-up),
    this checkout and `baseline` (another checkout, e.g. the code before a change) alternating `repeats` times;
    ratio = median new runs/s over median baseline runs/s (cpu_ratio: the same per CPU second of the sweep and its
    worker, steadier on a shared machine), and how far the two results.csv are apart. `new_sets` (``section.key=
    value``) are set in this checkout's runs only: e.g. a setting the baseline flies without knowing the key."""
    runs = cases * len(SWEEP_VARIANTS)
    doc: dict[str, Any] = {"cases": cases, "runs": runs, "variants": list(SWEEP_VARIANTS), "repeats": repeats}
    doc["new_sets"] = list(new_sets)
    walls: dict[str, list[float]] = {"new": [], "baseline": []}
    cpus: dict[str, list[float]] = {"new": [], "baseline": []}
    notes: list[str] = []
    sides = {"new": ROOT} | ({"baseline": baseline} if baseline is not None else {})
    unavailable: dict[str, set[str]] = {name: set() for name in sides}
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as d:
        for i in range(repeats):
            for name, checkout in sides.items():
                spec = Path(d) / f"{name}.toml"
                base = (checkout / "config" / "paper.toml").as_posix()
                spec.write_text(sweep_spec(base, cases, duration_s, new_sets if name == "new" else ()))
                took, why, missing = _sweep_once(checkout, spec, Path(d) / f"{name}-{i}", 60.0 + 30.0 * runs)
                unavailable[name].update(missing)
                if took is None:
                    notes.append(why)
                else:
                    walls[name].append(took[0])
                    cpus[name].append(took[1])
        if walls["new"] and walls["baseline"]:
            doc["agreement"] = _sweep_agreement(
                Path(d) / "new-0" / "results.csv", Path(d) / "baseline-0" / "results.csv"
            )
    rate = {k: runs / float(np.median(v)) for k, v in walls.items() if v}
    cpu_rate = {k: runs / float(np.median(v)) for k, v in cpus.items() if v}
    # a side whose compiled solvers did not load ran its stage 2 as Clarabel: its runs/s is not comparable
    doc["compiled_solvers_loaded"] = {name: not lines for name, lines in unavailable.items()}
    notes += [f"{name}: {line}" for name, lines in unavailable.items() for line in sorted(lines)]
    doc.update({"wall_s": walls, "cpu_s": cpus, "runs_per_s": rate, "runs_per_cpu_s": cpu_rate, "notes": notes})
    doc["ratio_new_over_baseline"] = rate["new"] / rate["baseline"] if len(rate) == 2 else None
    doc["cpu_ratio_new_over_baseline"] = cpu_rate["new"] / cpu_rate["baseline"] if len(cpu_rate) == 2 else None
    return doc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help="fewer states, short runs (under 2 minutes)")
    g.add_argument("--long", action="store_true", help="also a 10-minute real-time run for the daemon's memory")
    ap.add_argument("--json", default=None, metavar="PATH", help="write one JSON object here")
    ap.add_argument("--config", default=None, help="scenario TOML (default: the embedded paper scenario)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override (repeatable)")
    ap.add_argument("--states", type=int, default=None, help="stage-2 states (default 600, quick 500)")
    ap.add_argument("--sweep-only", action="store_true", help="only the sweep section (runs/s, new vs baseline)")
    ap.add_argument("--sweep-baseline", default=None, metavar="DIR", help="checkout the sweep section compares with")
    ap.add_argument("--sweep-cases", type=int, default=None, help="cases of the sweep section (default 4, quick 2)")
    ap.add_argument(
        "--sweep-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="set in this checkout's sweep runs only (repeatable): e.g. compensation.objective=decay against a "
        "baseline that flies the decay objective without the key",
    )
    args = ap.parse_args(argv)
    try:  # a bad --sweep-set is refused before anything runs, as a bad --set is
        sweep_spec("", 1, 1.0, tuple(args.sweep_set))
    except ConfigError as exc:
        ap.error(str(exc))
    if args.sweep_only:
        return _sweep_main(args)
    w0 = time.perf_counter()
    config = load_config(args.config, args.set)
    # the subprocesses get the same configuration
    cfg_args = (["--config", args.config] if args.config else []) + [a for s in args.set for a in ("--set", s)]
    n_states = args.states or (500 if args.quick else 600)
    rt_s = 5.0 if args.quick else 20.0
    lock_s = 5.0 if args.quick else None
    notes: list[str] = []

    stage1_s = bench_stage1(config)
    xs, us, rec = trajectory_states(config, n_states)
    s2 = bench_stage2(config, xs, us)
    notes += s2.pop("notes")
    p50 = {k: s2["stage2"][k]["p50_ms"] for k in METHODS}
    ratios = {
        "rebuild_over_default": p50["rebuild"] / p50["default"],
        "clarabel_direct_over_default": p50["clarabel_direct"] / p50["default"],
        "rebuild_over_fast": p50["rebuild"] / p50["fast"],
        "clarabel_direct_over_fast": p50["clarabel_direct"] / p50["fast"],
        "dpp_over_default": p50["dpp"] / p50["default"],
    }
    s2r = bench_stage2_region(config, xs[::5] if args.quick else xs, us[::5] if args.quick else us)
    notes += s2r.pop("notes")
    s2t = bench_stage2_tracking(config, rec, 50 if args.quick else 300)
    tick = bench_tick(config, rec, config.compensation.backend)
    tick_fast = bench_tick(config, rec, "fast")
    # the whole tick with the horizon objective beside the decay objective's, both fast, in this run
    objective = {
        o: config.replace(compensation=dataclasses.replace(config.compensation, objective=o))
        for o in ("decay", "horizon")
    }
    tick_decay = bench_tick(objective["decay"], rec, "fast")
    tick_tracking = bench_tick(objective["horizon"], rec, "fast")

    lockstep: dict[str, Any] = {}
    replay_k: dict[str, Any] = {}
    flown_k: dict[str, Any] = {}
    lockstep["kinematic_rtf"], why = bench_lockstep(
        "kinematic", lock_s, cfg_args, 300, replay=replay_k, latency=flown_k
    )
    lockstep["kinematic_daemon_replay"] = replay_k
    lockstep["kinematic_flown"] = flown_k
    if why:
        notes.append(why)
    lockstep["kinematic_fast_rtf"], why = bench_lockstep(
        "kinematic", lock_s, cfg_args + ["--set", "compensation.backend=fast"], 300
    )
    if why:
        notes.append(why)
    replay_j: dict[str, Any] = {}
    lockstep["jsbsim_rtf"], why = bench_lockstep("jsbsim", lock_s, cfg_args, 300, replay=replay_j)
    lockstep["jsbsim_daemon_replay"] = replay_j
    if why:
        notes.append(f"jsbsim: {why}")

    realtime = {str(hz): bench_realtime(hz, rt_s, cfg_args) for hz in (100, 200)}
    # the same runs with the compiled backend, for the choice of the default
    fast_args = cfg_args + ["--set", "compensation.backend=fast"]
    realtime_fast = {str(hz): bench_realtime(hz, rt_s, fast_args) for hz in (100, 200)}
    memory = bench_memory(600.0, cfg_args) if args.long else None

    doc: dict[str, Any] = {
        "mode": "quick" if args.quick else ("long" if args.long else "full"),
        "stage2": s2["stage2"],
        "ratios": ratios,
        "tau_agreement": s2["tau_agreement"],
        "tau_agreement_vs_clarabel_direct": s2["tau_agreement_vs_clarabel_direct"],
        "stage2_states": s2["states"],
        "backend_default": s2["backend_default"],
        "fast_native_failures": s2["fast_native_failures"],
        "trajectory_s": float(rec.t[-1]),
        **s2r,
        "region_fast_over_frozen_fast_p50": s2r["stage2_region"]["fast"]["p50_ms"] / p50["fast"],
        **s2t,
        "tick": tick,
        "tick_fast": tick_fast,
        "tick_decay_fast": tick_decay,
        "tick_tracking_horizon": tick_tracking,
        "tick_tracking_over_decay_p50": tick_tracking["p50_ms"] / tick_decay["p50_ms"],
        "stage1_s": stage1_s,
        "lockstep": lockstep,
        "realtime": realtime,
        "realtime_fast": realtime_fast,
        "memory": memory,
        "sweep": bench_sweep(
            Path(args.sweep_baseline).resolve(), args.sweep_cases or 4, 3, new_sets=tuple(args.sweep_set)
        )
        if args.sweep_baseline
        else None,
        "realtime_duration_s": rt_s,
        "notes": notes,
        "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0], "numpy": np.__version__},
    }
    doc["bench_wall_s"] = time.perf_counter() - w0
    print(table(doc))
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2, default=float) + "\n", encoding="utf-8")
    return 0


def _sweep_main(args: argparse.Namespace) -> int:
    """--sweep-only: the sweep section alone, as one JSON object {"sweep": ...}."""
    base = Path(args.sweep_baseline).resolve() if args.sweep_baseline else None
    cases, repeats = args.sweep_cases or (2 if args.quick else 4), 2 if args.quick else 3
    doc = {"sweep": bench_sweep(base, cases, repeats, new_sets=tuple(args.sweep_set))}
    doc["machine"] = {"cpus": os.cpu_count(), "python": sys.version.split()[0]}
    print(json.dumps(doc["sweep"], indent=2, default=float))
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2, default=float) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
