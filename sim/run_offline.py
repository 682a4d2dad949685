"""Run the offline closed loop for a scenario and write a run folder (summary.json, record.csv, PNG)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from fcbridge.config import ConfigError, load_config
from fcbridge.controller import build_controller
from fcbridge.gains import plant_from_config
from fcbridge.run_folder import FlownDesign, write_design_files
from fcbridge.summary import summarise, write_record_csv, write_summary
from fcbridge.summary_report import plot_record, print_summary
from sim.closed_loop import ClosedLoopRecord, fly, tick_count
from sim.plants.registry import plant_names

__all__ = ["record_arrays", "main"]

#: memory an offline run holds per tick, its record and what is built from it at the end (≈ 0.6 kB measured, rounded up)
RECORD_BYTES_PER_TICK = 1000


def physical_memory_bytes() -> int | None:
    """This machine's physical memory, None where the platform does not say."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def record_too_large(n_ticks: int, memory_bytes: int | None) -> str | None:
    """Why an offline run of n_ticks cannot keep its record in memory (more than half of it), or None."""
    need = n_ticks * RECORD_BYTES_PER_TICK
    if memory_bytes is None or need <= memory_bytes // 2:
        return None
    return (
        f"an offline run of {n_ticks} ticks keeps its record in memory (≈ {need / 1e9:.1f} GB), more than half of "
        f"this machine's {memory_bytes / 1e9:.1f} GB: shorten --duration or raise scenario.dt_s"
    )


def record_arrays(rec: ClosedLoopRecord) -> dict[str, np.ndarray]:
    """The closed-loop record in the RECORD_COLUMNS layout (one row per tick, state at the tick)."""
    n = rec.tau.size
    return {
        "t_s": rec.t[:n],
        "course_rad": rec.x[:n, 0],
        "flight_path_rad": rec.x[:n, 1],
        "roll_cmd_rad": rec.u[1 : n + 1, 0],
        "load_factor_cmd": rec.u[1 : n + 1, 1],
        "e_chi_rad": rec.e[:n, 0],
        "e_gamma_rad": rec.e[:n, 1],
        "tau": rec.tau,
        "dk_norm": rec.dk_norm,
        "certified": rec.certified,
        "saturated": rec.saturated,
        "fallback": rec.fallback,
        "solve_ms": rec.solve_ms,
        "stage2_ms": rec.stage2_ms,
        "tick_ms": rec.tick_ms,
        "xi0": rec.xi[:, 0],
        "xi1": rec.xi[:, 1],
        "xi2": rec.xi[:, 2],
        "xi3": rec.xi[:, 3],
        "v_lyap": rec.v_lyap,
        "lmi_ok": rec.lmi_ok,
        "in_region": rec.in_region,
        "sat_roll": rec.saturated_channels[:, 0],
        "sat_load_factor": rec.saturated_channels[:, 1],
        **{f"dk{i}{j}": rec.delta_k[:, i, j] for i in range(2) for j in range(4)},
        **_certificate_arrays(rec, n),
    }


def _certificate_arrays(rec: ClosedLoopRecord, n: int) -> dict[str, np.ndarray]:
    """The record's newer certificate columns (false / NaN for a record that lacks them). The offline loop's
    course_rad and flight_path_rad are the aircraft's; xhat_* are the estimate the controller acted on."""
    none_b, none_f = np.zeros(n, dtype=bool), np.full(n, np.nan)
    u_held = rec.u_held if rec.u_held is not None else np.full((n, 2), np.nan)
    ka = rec.k_applied if rec.k_applied is not None else np.full((n, 2, 4), np.nan)
    x_hat = rec.x_hat if rec.x_hat is not None else np.full((n, 2), np.nan)
    return {
        "certified_nominal": rec.certified_nominal if rec.certified_nominal is not None else none_b,
        "sampled_ok": rec.sampled_ok if rec.sampled_ok is not None else none_b,
        "iss_ok": rec.iss_ok if rec.iss_ok is not None else none_b,
        "sector_tau": rec.sector_tau if rec.sector_tau is not None else none_f,
        "sampled_rate": rec.sampled_rate if rec.sampled_rate is not None else none_f,
        "xhat_chi_rad": x_hat[:, 0],
        "xhat_gamma_rad": x_hat[:, 1],
        "u_k_roll_rad": u_held[:, 0],
        "u_k_load_factor": u_held[:, 1],
        **{f"ka_k{i}{j}": ka[:, i, j] for i in range(2) for j in range(4)},
        "dhat_chi_rad_s": rec.d_hat[:, 0] if rec.d_hat is not None else none_f,
        "dhat_gamma_rad_s": rec.d_hat[:, 1] if rec.d_hat is not None else none_f,
        "design": np.zeros(n),  # one design flies the whole offline run: design.json
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--plant", choices=plant_names(), default="kinematic")
    ap.add_argument("--config", default=None)
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--out", required=True)
    ap.add_argument("--summary-json", default=None)
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--no-plot", action="store_true")
    args = ap.parse_args(argv)
    try:
        config = load_config(args.config, args.set)
        duration = config.scenario.duration_s if args.duration is None else args.duration
        if not (0.0 <= duration < float("inf")):
            print(f"--duration must be a finite number ≥ 0, got {args.duration}", file=sys.stderr)
            return 2
        too_large = record_too_large(tick_count(config, duration), physical_memory_bytes())
        if too_large:  # refused before flying: it would be killed hours into the flight
            print(too_large, file=sys.stderr)
            return 2
        flown = fly(config, plant=args.plant, duration_s=args.duration)
        rec = flown.record
    except ConfigError as exc:
        print(f"ConfigError: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # a scenario the plant cannot fly (e.g. JSBSim beyond its envelope)
        print(f"{args.plant} plant: {exc}", file=sys.stderr)
        return 2
    arrays = record_arrays(rec)
    summary = summarise(
        arrays,
        plant=f"{args.plant}-offline",
        mode=f"{config.controller.gains}+{config.controller.compensation}",
        seed=config.scenario.seed,
        wall_s=rec.wall_s,
        region=flown.gains.region,
        command_path="direct" if config.actuation.mode == "direct" else f"{config.actuation.mode} pitch loop",
    )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_summary(out / "summary.json", summary)
    if args.summary_json:
        write_summary(Path(args.summary_json), summary)
    write_record_csv(out / "record.csv", arrays)
    # the controller the loop was built with, rebuilt for its design document (same config, same gains)
    controller = build_controller(config, flown.gains, plant_from_config(config))
    write_design_files(out, [FlownDesign.of(config, controller)], [0])
    if not args.no_plot:
        plot_record(out / "run.png", arrays, f"offline closed loop, seed {config.scenario.seed}")
    print(print_summary(summary))
    print(f"run folder: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
