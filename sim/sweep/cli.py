"""The sweep command line, `python -m sim.sweep` (launched by fcbridge through fcbridge.orchestrate.sim_entry)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from fcbridge.output_paths import OutputPathError, prepare_output_dir
from fcbridge.validation import ConfigError
from sim.sweep.calibrate import CalibrationError
from sim.sweep.report import SweepOutcome
from sim.sweep.run import run_sweep
from sim.sweep.spec import load_sweep
from sim.sweep.spec_types import SweepSpec

__all__ = ["main"]


def _package_doc() -> str:
    """The first line of sim.sweep's docstring: the one-line description `--help` shows."""
    return (sys.modules[__package__].__doc__ or "").splitlines()[0]


def _parser() -> argparse.ArgumentParser:
    """The options `python -m sim.sweep` takes (fcbridge sweep passes its own on)."""
    ap = argparse.ArgumentParser(prog="python -m sim.sweep", description=_package_doc())
    ap.add_argument("--config", default="config/sweep.toml", help="sweep file (default config/sweep.toml)")
    ap.add_argument(
        "--executor",
        choices=("local", "dask"),
        default="local",
        help="local process pool, or dask.distributed (a LocalCluster unless --scheduler)",
    )
    ap.add_argument(
        "--scheduler",
        default=None,
        metavar="tcp://HOST:PORT",
        help="an existing Dask scheduler (implies --executor dask)",
    )
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: the CPU count)")
    ap.add_argument(
        "--out",
        default=None,
        help="output folder; rerun with the same one to resume (default runs/sweep-<sweep file name>)",
    )
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("--no-plot", action="store_true", help="no PNG plots: summary.md and results.csv only")
    return ap


def _argument_error(args: argparse.Namespace, workers: int) -> str | None:
    """What is wrong with --scheduler or the worker count (None: nothing)."""
    if args.scheduler and "://" not in args.scheduler:
        return f"sim.sweep: --scheduler must be an address like tcp://HOST:8786, got {args.scheduler!r}"
    if not 1 <= workers <= 1024:
        return f"sim.sweep: --workers must be in [1, 1024], got {workers}"
    return None


def main(argv: list[str] | None = None) -> int:
    """Run the sweep the arguments name. Exit code 0 on success, 2 for a bad sweep file or argument (an --out that
    cannot be written included), 1 when the Dask scheduler cannot be reached, a calibration has no value or a table
    cannot be written, 130 on Ctrl-C."""
    args = _parser().parse_args(argv)
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    error = _argument_error(args, workers)
    if error is not None:
        print(error, file=sys.stderr)
        return 2
    if args.scheduler and args.executor == "local":
        args.executor = "dask"  # --scheduler implies the Dask executor
    try:
        spec = load_sweep(args.config)
        out = Path(args.out) if args.out else Path("runs") / f"sweep-{Path(args.config).stem}"
        prepare_output_dir(out, "the sweep folder")
        outcome = run_sweep(
            spec,
            out,
            executor=args.executor,
            workers=workers,
            scheduler=args.scheduler,
            progress=not args.no_progress,
            plots=not args.no_plot,
        )
    except ConfigError as exc:
        print(f"sim.sweep: ConfigError: {exc}", file=sys.stderr)
        return 2
    except OutputPathError as exc:
        print(f"sim.sweep: {exc}", file=sys.stderr)
        return 2
    except (ConnectionError, CalibrationError) as exc:
        print(f"sim.sweep: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # a table that cannot be written mid-sweep (disk full): finished runs stay in it
        print(f"sim.sweep: {exc}; rerun the same command to resume", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(
            "sim.sweep: interrupted; finished runs are in results.csv, rerun the same command to resume",
            file=sys.stderr,
        )
        return 130
    _print_done(spec, out, outcome, plots=not args.no_plot)
    return 0


def _print_done(spec: SweepSpec, out: Path, outcome: SweepOutcome, *, plots: bool) -> None:
    """The closing lines on stderr: what the sweep ran, and the files it wrote (the PNGs only when plotted)."""
    print(
        f"sweep: {outcome.total_runs} runs ({outcome.ran} run now, {outcome.resumed} already done), "
        f"{outcome.errors} with errors, {outcome.wall_s:.1f} s",
        file=sys.stderr,
    )
    cal = f"{out / 'calibration.csv'}, {out / 'calibration.json'}, " if spec.calibrated_variants else ""
    pngs = f", {out / 'boxplots.png'}, {out / 'cdfs.png'}" if plots else ""
    print(
        f"wrote {cal}{out / 'results.csv'}, {out / 'summary.md'}{pngs}"
        + (f", {out / 'paired.png'}" if plots and (out / "paired.png").exists() else ""),
        file=sys.stderr,
    )
