"""`fcbridge run`: the simulated vehicle in its own process, the controller daemon in this one, over UDP."""

from __future__ import annotations

import argparse
import json
import logging
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from fcbridge.config import Config
from fcbridge.daemon import ControllerDaemon, DaemonOptions
from fcbridge.summary import plot_record, print_summary, summarise, write_record_csv, write_summary

__all__ = ["run_scenario", "default_run_dir"]

_log = logging.getLogger(__name__)


def default_run_dir() -> Path:
    return Path("runs") / time.strftime("%Y%m%d-%H%M%S")


def _config_args(args: argparse.Namespace) -> list[str]:
    out = ["--config", args.config] if args.config else []
    for s in args.set:
        out += ["--set", s]
    return out


def _run_offline(args: argparse.Namespace, out: Path) -> int:
    if args.sim != "kinematic":
        print("fcbridge: --offline runs the kinematic plant only", file=sys.stderr)
        return 2
    cmd = [sys.executable, "-m", "sim.run_offline", "--out", str(out), *_config_args(args)]
    if args.summary_json:
        cmd += ["--summary-json", args.summary_json]
    if args.duration is not None:
        cmd += ["--duration", str(args.duration)]
    if args.no_plot:
        cmd.append("--no-plot")
    return subprocess.call(cmd)


def _read_ready(proc: subprocess.Popen, timeout_s: float) -> dict | None:
    box: list[dict] = []

    def reader() -> None:
        for line in proc.stdout:  # type: ignore[union-attr]
            if line.startswith("READY "):
                box.append(json.loads(line[6:]))
                return

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    th.join(timeout_s)
    return box[0] if box else None


def vrep_peek(out: Path) -> dict:
    """The vehicle's end-of-run report, or {} if it did not write one."""
    try:
        return json.loads((out / "vehicle_report.json").read_text())
    except (OSError, ValueError):
        return {}


def run_scenario(config: Config, args: argparse.Namespace) -> int:
    """Run the scenario end to end and write the run folder; returns the exit code."""
    out = Path(args.out) if args.out else default_run_dir()
    out.mkdir(parents=True, exist_ok=True)
    if getattr(args, "offline", False):
        return _run_offline(args, out)
    duration = config.scenario.duration_s if args.duration is None else args.duration
    if duration <= 0 and not args.realtime:
        print("fcbridge: --duration 0 (run forever) needs --realtime", file=sys.stderr)
        return 2
    port = getattr(args, "companion_port", 14560)
    vcmd = [sys.executable, "-m", "sim.serve", "--plant", args.sim, "--listen", f"udpin:127.0.0.1:{port}",
            "--gcs", args.gcs,
            "--tlog", str(out / "vehicle.tlog"), "--report-json", str(out / "vehicle_report.json"),
            *_config_args(args)]
    if args.realtime:
        vcmd.append("--realtime")
    # the vehicle flies one period longer than the daemon records, so the last target is consumed
    vcmd += ["--duration", str(duration + 2 * config.scenario.dt_s if duration > 0 else 0.0)]
    vehicle = subprocess.Popen(vcmd, stdout=subprocess.PIPE, text=True)
    try:
        ports = _read_ready(vehicle, 20.0)
        if ports is None:
            print("fcbridge: the simulated vehicle did not start (no READY within 20 s)", file=sys.stderr)
            return 1
        companion = next((v for k, v in ports.items() if "companion" in k), None) or f"udpin:127.0.0.1:{port}"
        cport = int(str(companion).rsplit(":", 1)[1])
        opts = DaemonOptions(connect_url=f"udpout:127.0.0.1:{cport}", auto_engage=True,
                             duration_s=duration, tlog_path=str(out / "daemon.tlog"),
                             enforce_solve_budget=args.realtime)
        daemon = ControllerDaemon(config, opts)
        prev = {s: signal.signal(s, lambda *_: daemon.stop()) for s in (signal.SIGINT, signal.SIGTERM)}
        t0 = time.perf_counter()
        try:
            rc = daemon.run()
        finally:
            for s, h in prev.items():
                signal.signal(s, h)
        # the scenario's wall time runs from the hand-over (start-up and connection are not flight)
        wall = time.perf_counter() - (daemon.engaged_wall_s or t0)
    finally:
        if vehicle.poll() is None:
            vehicle.send_signal(signal.SIGINT)
            try:
                vehicle.wait(10)
            except subprocess.TimeoutExpired:
                vehicle.kill()
    rec = daemon.record_arrays()
    faults = daemon.faults()
    faults["vehicle_malformed"] = int(sum(vrep_peek(out).get("codec_dropped", {}).values()))
    stopped_early = bool(daemon.stop_requested) or (duration > 0 and rec["t_s"].size < round(duration / config.scenario.dt_s))
    vrep = vrep_peek(out)
    # everything dropped at either end: malformed frames and datagrams from foreign addresses
    dropped = (int(sum(daemon.codec.counters().dropped.values())) + int(daemon.faults()["dropped"])
               + int(sum(vrep.get("codec_dropped", {}).values())) + int(sum(vrep.get("foreign_dropped", {}).values())))
    summary = summarise(rec, plant=args.sim, mode=f"{config.controller.gains}+{config.controller.compensation}",
                        seed=config.scenario.seed, wall_s=wall, dropped_packets=dropped,
                        extra={"lockstep": not args.realtime, "daemon_exit": rc, "faults": faults,
                               "stopped_early": stopped_early,
                               "expected_ticks": int(round(duration / config.scenario.dt_s)) if duration > 0 else None,
                               "vehicle": {k: vrep.get("counters", {}).get(k) for k in
                                           ("targets_accepted", "target_timeouts", "companion_link_losses",
                                            "lockstep_timeouts", "wrong_target")}})
    write_summary(out / "summary.json", summary)
    if args.summary_json:
        write_summary(Path(args.summary_json), summary)
    if rec["t_s"].size:
        write_record_csv(out / "record.csv", rec)
        if not args.no_plot:
            plot_record(out / "run.png", rec, f"{args.sim} over MAVLink, seed {config.scenario.seed}")
    print(print_summary(summary))
    print(f"run folder: {out}")
    return 0 if rc == 0 else 1
