"""The `fcbridge` command line: design, config, run, daemon, sim, sweep; the only place that parses argv and sets exit codes.

The parser (every flag and its help text) is `fcbridge.cli_parser`, the design report
`fcbridge.cli_design_report` (which returns the text); this module runs each subcommand and maps its outcome to an exit code.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fcbridge.cli_design_report import design_json, design_lines, region_json
from fcbridge.cli_parser import build_parser
from fcbridge.config import ConfigError, config_to_toml, load_config
from fcbridge.orchestrate.options import RunOptions
from fcbridge.orchestrate.sim_entry import SWEEP, call_module, default_scenario
from fcbridge.output_paths import OutputPathError, check_output_file, prepare_output_dir

__all__ = ["main"]


def threading_is_main() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2


def _scenario_path(config: str | None, plant: str) -> str | None:
    """--config if given, else the plant's own scenario (None: the embedded paper default)."""
    own = default_scenario(plant)
    return config or (None if own is None else str(own))


def _cmd_design(args: argparse.Namespace) -> int:
    from fcbridge.gains import (
        GainSet,
        _gainset,
        design_from_config,
        design_region_from_config,
        plant_from_config,
        save_gains,
    )

    config = load_config(args.config, args.set)
    if args.gains_out:  # checked before the design: a path that cannot be written is one line, not a traceback
        try:
            check_output_file(Path(args.gains_out), "--gains-out")
        except OutputPathError as exc:
            print(f"fcbridge design: {exc}", file=sys.stderr)
            return EXIT_USAGE
    method = {"sound": "sound", "hinf": "hinf", "paper": "paper", "paper-hinf": "paper_hinf"}[args.mode]
    res = design_from_config(config, method)
    gains_path = None
    rd, no_region = None, None
    if res.mode == "sound" and res.K is not None:
        try:
            rd = design_region_from_config(config, res.K)
        except ValueError as exc:  # the envelope leaves no room for any region
            no_region = f"no saturation region exists: {exc}"
    if res.K is not None and args.gains_out:
        plant = plant_from_config(config)
        try:
            # paper modes have P = ε_P I, which certifies nothing: the file gets a Lyapunov P for K
            gs: GainSet = _gainset(res.K, res.P if res.mode == "sound" else None, plant, f"design:{res.method}")
            if rd is not None and rd.check_ok:
                gs = dataclasses.replace(gs, region=rd.region, region_vertices=rd.vertices)
            if gs.certificate_ok:
                save_gains(args.gains_out, gs, {"design": {"mode": res.mode, "method": res.method}})
                gains_path = str(args.gains_out)
        except ConfigError as exc:
            logging.getLogger(__name__).warning("gains not written: %s", exc)
        except OSError as exc:  # checked above; the disk can still fill
            print(f"fcbridge design: cannot write --gains-out {args.gains_out}: {exc.strerror or exc}", file=sys.stderr)
            return EXIT_FAIL
    if args.json:
        doc = design_json(res, gains_path)
        if rd is not None:
            doc["region"] = region_json(rd, config)
        elif no_region is not None:
            doc["region"] = {"level": None, "reason": no_region}
        print(json.dumps(doc, indent=2))
    else:
        print("\n".join(design_lines(res, rd, no_region, gains_path)))
    if res.K is None:
        return EXIT_FAIL
    return EXIT_OK if (res.certificate_ok or res.mode == "paper") else EXIT_FAIL


def _cmd_config(args: argparse.Namespace) -> int:
    config = load_config(_scenario_path(args.config, args.sim), args.set)
    print(config_to_toml(config), end="")
    return EXIT_OK


def _run_options(args: argparse.Namespace) -> RunOptions:
    return RunOptions(
        plant=args.sim,
        config_path=args.config,
        overrides=tuple(args.set),
        duration_s=args.duration,
        out=Path(args.out) if args.out else None,
        summary_json=Path(args.summary_json) if args.summary_json else None,
        realtime=args.realtime,
        gcs_url=args.gcs,
        plot=not args.no_plot,
        signing_passphrase_file=args.signing_passphrase_file,
        offline=args.offline,
        companion_port=args.companion_port,
        autopilot=args.autopilot,
    )


def _cmd_run(args: argparse.Namespace) -> int:
    from fcbridge.run import RunError, run_scenario

    # without --config a plant flies its own scenario: the paper's γ0 = 45° is beyond a real airframe
    args.config = _scenario_path(args.config, args.sim)
    opts = _run_options(args)
    config = load_config(opts.config_path, list(opts.overrides))
    try:
        return run_scenario(config, opts, print)
    except RunError as exc:
        print(f"fcbridge: {exc}", file=sys.stderr)
        return exc.code


def _daemon_options(args: argparse.Namespace, folder: Any) -> Any:
    """DaemonOptions from the daemon's flags; ``folder``: the FlightFolder of --out, or None. Raises
    OSError or ValueError (an unreadable passphrase file, an unwritable --tlog)."""
    from fcbridge.daemon.options import DaemonOptions
    from fcbridge.link.signing import SigningConfig

    signing = SigningConfig.from_passphrase_file(args.signing_passphrase_file) if args.signing_passphrase_file else None
    if args.tlog:
        check_output_file(Path(args.tlog), "--tlog")  # an OutputPathError is a ValueError
    return DaemonOptions(
        connect_url=args.connect,
        auto_engage=args.engage,
        duration_s=args.duration,
        tlog_path=str(folder.tlog_path) if folder is not None else args.tlog,
        record_path=str(folder.record_path) if folder is not None else None,
        heartbeat_wait_s=args.heartbeat_wait,
        signing=signing,
        autopilot=args.autopilot,
        system_id=args.target_system,
        background_designs=True,
    )


def _cmd_daemon(args: argparse.Namespace) -> int:
    import signal

    from fcbridge.daemon.loop import ControllerDaemon
    from fcbridge.daemon.phase import ExitReason
    from fcbridge.flight_folder import FlightFolder
    from fcbridge.summary_report import print_summary

    holder: list = []
    stop_early: list[bool] = []

    def on_signal(*_: object) -> None:
        # a signal during start-up (imports, stage-1 design) must still end the process cleanly
        stop_early.append(True)
        if holder:
            holder[0].stop()

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, on_signal)
    config = load_config(args.config, args.set)
    folder = None
    try:
        if args.out:
            prepare_output_dir(Path(args.out), "the run folder")
            folder = FlightFolder(Path(args.out), Path(args.tlog) if args.tlog else None)
        opts = _daemon_options(args, folder)
        daemon = ControllerDaemon(config, opts)
    except (OSError, ValueError) as exc:
        print(f"fcbridge daemon: {exc}", file=sys.stderr)
        return EXIT_USAGE
    holder.append(daemon)
    if stop_early:
        daemon.close()
        return EXIT_OK
    reason = daemon.run()
    why = _daemon_failure(reason, args, opts.link_timeout_s)
    if why is not None:
        print(f"fcbridge daemon: {why}", file=sys.stderr)
    code = EXIT_OK if reason in (ExitReason.COMPLETED, ExitReason.STOPPED) else EXIT_FAIL
    if folder is not None:
        try:  # stopped early: by a signal before its --duration (without one, a signal is how a flight ends)
            summary = folder.finish(daemon, code, stopped=reason is ExitReason.STOPPED and args.duration > 0)
        except OSError as exc:  # the folder was checked at the start, but a disk can still fill
            print(f"fcbridge daemon: cannot write the run folder {args.out}: {exc.strerror or exc}", file=sys.stderr)
            return EXIT_FAIL
        print(print_summary(summary) + f"\nrun folder: {args.out}")
    return code


def _daemon_failure(reason: Any, args: argparse.Namespace, link_timeout_s: float) -> str | None:
    """What the user is told when the daemon ends without a vehicle or with its link lost (None otherwise)."""
    from fcbridge.daemon.phase import ExitReason

    if reason is ExitReason.NO_VEHICLE:
        return (
            f"no MAVLink traffic from the vehicle at {args.connect} within {args.heartbeat_wait:g} s "
            "(is it running, and is the URL right?)"
        )
    if reason is ExitReason.LINK_LOST:
        return (
            f"the link to the vehicle at {args.connect} was lost after engagement (no message within "
            f"{link_timeout_s:g} s): the {args.duration:g} s flight ended early, no mode was commanded "
            "(without --duration the daemon waits for the vehicle and re-engages)"
        )
    return None


def _cmd_sim(args: argparse.Namespace) -> int:
    from fcbridge.orchestrate.vehicle_process import VehicleArgs, VehicleProcess

    config = _scenario_path(args.config, args.plant)
    config_args = (["--config", config] if config else []) + [a for s in args.set for a in ("--set", s)]
    vargs = VehicleArgs(
        plant=args.plant,
        listen_url=args.listen,
        gcs_url=args.gcs,
        config_args=tuple(config_args),
        realtime=args.realtime,
        duration_s=args.duration,
        tlog_path=args.tlog,
        signing_passphrase_file=args.signing_passphrase_file,
        autopilot=args.autopilot,
    )
    return VehicleProcess(vargs).run_attached()


def _cmd_sweep(args: argparse.Namespace) -> int:
    # the sweep engine lives in sim/ and runs in its own process: fcbridge never imports sim
    cmd = ["--config", args.config, "--executor", args.executor]
    if args.scheduler:
        cmd += ["--scheduler", args.scheduler]
    if args.workers is not None:
        cmd += ["--workers", str(args.workers)]
    if args.out:
        cmd += ["--out", args.out]
    if args.no_progress:
        cmd.append("--no-progress")
    if args.no_plot:
        cmd.append("--no-plot")
    return call_module(SWEEP, *cmd)


def _terminate_as_interrupt(*_: object) -> None:
    # until a command installs its own handlers, SIGTERM ends the process like Ctrl-C does: through
    # the same clean-up paths, never by the default kill
    raise KeyboardInterrupt


def _cmd_verify(args: argparse.Namespace) -> int:
    """Exit 0: every flag rechecks; 1: a disagreement or a design claim that does not hold; 2: unreadable."""
    import dataclasses
    import json

    from fcbridge.verify import report_lines, verify_run

    try:
        rep = verify_run(args.run_dir)
    except (OSError, ValueError) as exc:
        print(f"fcbridge verify: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.json:
        print(json.dumps({**dataclasses.asdict(rep), "ok": rep.ok}, indent=1))
    else:
        print("\n".join(report_lines(rep)))
    return 0 if rep.ok else 1


def main(argv: Sequence[str] | None = None) -> int:
    import signal

    if threading_is_main():
        signal.signal(signal.SIGTERM, _terminate_as_interrupt)
    try:
        return _main(argv)
    except KeyboardInterrupt:
        return 130


def _main(argv: Sequence[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    commands = {"run", "design", "config", "daemon", "sim", "sweep", "verify"}
    first = next((a for a in argv if not a.startswith("-")), None)
    if first not in commands and not any(a in ("-h", "--help") for a in argv[:1]):
        # `fcbridge --sim kinematic` is `fcbridge run --sim kinematic`; global flags stay in front
        lead = [a for a in argv if a in ("-v", "--verbose")]
        argv = lead + ["run"] + [a for a in argv if a not in ("-v", "--verbose")]
    ap = build_parser()
    args = ap.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    # the pure math warns (e.g. the compiled solver falling back to Clarabel); the log shows it
    logging.captureWarnings(True)
    try:
        if args.command == "design":
            return _cmd_design(args)
        if args.command == "config":
            if args.config_command != "show":
                ap.error("config: expected 'show'")
            return _cmd_config(args)
        if args.command == "run":
            return _cmd_run(args)
        if args.command == "daemon":
            return _cmd_daemon(args)
        if args.command == "sim":
            return _cmd_sim(args)
        if args.command == "sweep":
            return _cmd_sweep(args)
        if args.command == "verify":
            return _cmd_verify(args)
    except ConfigError as exc:
        print(f"fcbridge: ConfigError: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130
    ap.print_help()
    return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
