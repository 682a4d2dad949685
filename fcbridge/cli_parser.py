"""The `fcbridge` command line's parser: every subcommand's flags and help text (the whole CLI surface).

`fcbridge.cli` parses argv with it and runs the command; the exit codes are set there.
"""

from __future__ import annotations

import argparse

from fcbridge.orchestrate import defaults
from fcbridge.orchestrate.sim_entry import plant_names

__all__ = ["build_parser"]


def _add_config_args(p: argparse.ArgumentParser) -> None:
    """--config and --set, shared by every command that loads a scenario."""
    p.add_argument(
        "--config",
        default=None,
        help="scenario TOML (default: the plant's own scenario for run and sim, else the embedded paper scenario)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config key by its dotted path, e.g. --set scenario.seed=7 (repeatable)",
    )


_OWN_SCENARIO = "plant to simulate (without --config it flies the plant's own scenario)"


def _add_scenario_args(p: argparse.ArgumentParser, plants: tuple[str, ...], flag: str, help_text: str) -> None:
    """--config, --set and the plant whose own scenario applies without --config."""
    _add_config_args(p)
    p.add_argument(flag, choices=plants, default="kinematic", help=help_text)


def _add_run_commands(sub: argparse._SubParsersAction, plants: tuple[str, ...]) -> None:
    """run, daemon and sim: the plant choices come from sim's registry (through the sim entry point)."""
    run = sub.add_parser("run", help="run a scenario: simulated vehicle + controller daemon (the default command)")
    _add_scenario_args(run, plants, "--sim", _OWN_SCENARIO)
    run.add_argument(
        "--duration",
        type=float,
        default=None,
        help="simulated seconds (default: scenario.duration_s; 0 with --realtime runs until Ctrl-C)",
    )
    run.add_argument("--out", default=None, help="run folder (default runs/<timestamp>/)")
    run.add_argument("--summary-json", default=None, help="also write summary.json here")
    run.add_argument("--realtime", action="store_true", help="wall-clock pacing instead of lockstep")
    run.add_argument("--gcs", default=defaults.GCS_URL, help="where the vehicle pushes ground-station traffic")
    run.add_argument("--no-plot", action="store_true", help="skip the PNG")
    run.add_argument(
        "--signing-passphrase-file",
        default=None,
        metavar="PATH",
        help="MAVLink 2 signing with key sha256(passphrase), as MAVProxy's 'signing key'",
    )
    run.add_argument("--offline", action="store_true", help="offline closed loop (no MAVLink), for comparison")
    run.add_argument(
        "--companion-port",
        type=int,
        default=defaults.COMPANION_PORT,
        help="vehicle's companion-link port on 127.0.0.1 (0 = any free port)",
    )
    run.add_argument(
        "--autopilot",
        choices=defaults.AUTOPILOTS,
        default=None,
        help="the simulated vehicle behaves as this autopilot (default fcbridge; ardupilot and px4 imply --realtime)",
    )

    _add_daemon_command(sub)
    _add_sim_command(sub, plants)


def _add_daemon_command(sub: argparse._SubParsersAction) -> None:
    """daemon: the controller daemon alone, against any vehicle (its link URL, engagement, signing)."""
    dmn = sub.add_parser(
        "daemon",
        help="run only the controller daemon against a vehicle: fcbridge's simulator, "
        "ArduPlane (GUIDED) or PX4 (OFFBOARD), over UDP, TCP or serial",
    )
    _add_config_args(dmn)
    dmn.add_argument(
        "--connect",
        default=defaults.COMPANION_CONNECT_URL,
        metavar="URL",
        help="link to the vehicle (default %(default)s): udpout:HOST:PORT, udpin:HOST:PORT, "
        "tcp:HOST:PORT (a client that reconnects, e.g. ArduPilot SITL's tcp:127.0.0.1:5762), "
        "tcpin:HOST:PORT (a server for one client), serial:DEVICE:BAUD "
        "(e.g. serial:/dev/ttyACM0:115200)",
    )
    dmn.add_argument(
        "--engage",
        action="store_true",
        help="once the link is up, switch to the profile's mode (GUIDED on fcbridge and ArduPlane, OFFBOARD "
        "on PX4, after the setpoint stream) and arm; the daemon never disarms",
    )
    dmn.add_argument("--duration", type=float, default=0.0, help="stop after this many engaged seconds (0 = never)")
    dmn.add_argument("--tlog", default=None, help="write a tlog of the daemon's link here")
    dmn.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help="a run folder for the flight: record.csv, design.json, summary.json (and daemon.tlog unless --tlog): "
        "what `fcbridge verify DIR` rechecks",
    )
    dmn.add_argument(
        "--signing-passphrase-file",
        default=None,
        metavar="PATH",
        help="MAVLink 2 signing with key sha256(passphrase), as MAVProxy's 'signing key'",
    )
    dmn.add_argument(
        "--heartbeat-wait", type=float, default=defaults.HEARTBEAT_WAIT_S, help="seconds to wait for the vehicle"
    )
    dmn.add_argument(
        "--autopilot",
        choices=("auto", "fcbridge", "ardupilot", "px4"),
        default="auto",
        help="how targets go on the wire and how the mode is engaged: fcbridge = fcbridge's simulated "
        "vehicle (lockstep capable), ardupilot = ArduPlane GUIDED, px4 = PX4 OFFBOARD "
        "(default: from the HEARTBEAT's autopilot field)",
    )
    dmn.add_argument(
        "--target-system",
        type=int,
        default=None,
        metavar="SYSID",
        help="the vehicle to fly on a shared link; the daemon is its component 191 "
        "(default: the first autopilot heard)",
    )


def _add_sim_command(sub: argparse._SubParsersAction, plants: tuple[str, ...]) -> None:
    """sim: the simulated vehicle alone (the link it serves, pacing, personality)."""
    sm = sub.add_parser("sim", help="run only the simulated vehicle")
    _add_scenario_args(sm, plants, "--plant", _OWN_SCENARIO)
    sm.add_argument(
        "--listen",
        default=defaults.COMPANION_LISTEN_URL,
        metavar="URL",
        help="companion link the vehicle serves (default %(default)s): udpin:HOST:PORT, "
        "udpout:HOST:PORT, tcpin:HOST:PORT (like SITL's TCP ports), tcp:HOST:PORT, "
        "serial:DEVICE:BAUD",
    )
    sm.add_argument("--gcs", default=defaults.GCS_URL, help="ground-station link URL or 'none'")
    sm.add_argument(
        "--realtime",
        action="store_true",
        help="wall clock (default: lockstep on the daemon's targets; ardupilot and px4 always fly in real time)",
    )
    sm.add_argument(
        "--autopilot",
        choices=defaults.AUTOPILOTS,
        default=None,
        help="the autopilot the vehicle behaves as (default fcbridge)",
    )
    sm.add_argument("--duration", type=float, default=0.0, help="simulated seconds, 0 = until stopped")
    sm.add_argument("--tlog", default=None)
    sm.add_argument(
        "--signing-passphrase-file",
        default=None,
        metavar="PATH",
        help="MAVLink 2 signing with key sha256(passphrase), as MAVProxy's 'signing key'",
    )


def _add_sweep_command(sub: argparse._SubParsersAction) -> None:
    """sweep: the Monte Carlo sweep, run in its own process (executor, scheduler, workers)."""
    swp = sub.add_parser("sweep", help="Monte Carlo sweep of controllers over many cases (local or Dask)")
    swp.add_argument("--config", default="config/sweep.toml", help="sweep file (default config/sweep.toml)")
    swp.add_argument(
        "--executor",
        choices=("local", "dask"),
        default="local",
        help="local process pool, or dask.distributed (a LocalCluster unless --scheduler)",
    )
    swp.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="an existing Dask scheduler")
    swp.add_argument("--workers", type=int, default=None, help="worker processes (default: the CPU count)")
    swp.add_argument("--out", default=None, help="output folder; rerun with the same one to resume")
    swp.add_argument("--no-progress", action="store_true", help="no progress bar")
    swp.add_argument("--no-plot", action="store_true", help="no PNG plots: results.csv and summary.md only")


def _add_config_command(sub: argparse._SubParsersAction, plants: tuple[str, ...]) -> None:
    """config show: the effective configuration as TOML (loadable again with --config)."""
    cfg = sub.add_parser("config", help="configuration tools")
    cfg_sub = cfg.add_subparsers(dest="config_command")
    show = cfg_sub.add_parser("show", help="print the effective configuration")
    own = "without --config, print this plant's own scenario (the one `fcbridge --sim PLANT` flies)"
    _add_scenario_args(show, plants, "--sim", own)


def build_parser() -> argparse.ArgumentParser:
    """The `fcbridge` parser: global flags and every subcommand with its flags and help text."""
    ap = argparse.ArgumentParser(
        prog="fcbridge",
        description="MAVLink flight-control bridge with a certified MIMO PID and online optimal gain compensation",
    )
    ap.add_argument("-v", "--verbose", action="store_true", help="log at DEBUG level")
    sub = ap.add_subparsers(dest="command")
    plants = plant_names()
    _add_run_commands(sub, plants)

    design = sub.add_parser("design", help="stage-1 gain design at trim, with an independent certificate check")
    _add_config_args(design)
    design.add_argument("--mode", choices=("sound", "hinf", "paper", "paper-hinf"), default="sound")
    design.add_argument("--json", action="store_true", help="print one JSON object")
    design.add_argument(
        "--gains-out",
        default=None,
        metavar="PATH",
        help="also write the certified gains (K, P, α, region) here for controller.gains = file",
    )

    _add_config_command(sub, plants)
    _add_sweep_command(sub)
    ver = sub.add_parser(
        "verify",
        help="recheck a run folder's design and every tick's certificate flags from design.json and record.csv",
    )
    ver.add_argument("run_dir", metavar="RUN_DIR", help="a run folder (design.json, record.csv)")
    ver.add_argument("--json", action="store_true", help="print the report as one JSON object")
    return ap
