"""`fcbridge run`: start the simulated vehicle and the controller as separate processes and collect the run."""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

from fcbridge.config import Config

__all__ = ["run_scenario", "default_run_dir"]


def default_run_dir() -> Path:
    return Path("runs") / time.strftime("%Y%m%d-%H%M%S")


def run_scenario(config: Config, args: argparse.Namespace) -> int:
    """Run the scenario; returns the exit code. The simulator runs in its own process (fcbridge never
    imports sim)."""
    out = Path(args.out) if args.out else default_run_dir()
    if args.sim != "kinematic":
        print(f"fcbridge: --sim {args.sim} is not available yet", file=sys.stderr)
        return 2
    cmd = [sys.executable, "-m", "sim.run_offline", "--out", str(out)]
    if args.config:
        cmd += ["--config", args.config]
    for s in args.set:
        cmd += ["--set", s]
    if args.summary_json:
        cmd += ["--summary-json", args.summary_json]
    if args.duration is not None:
        cmd += ["--duration", str(args.duration)]
    if args.no_plot:
        cmd.append("--no-plot")
    return subprocess.call(cmd)
