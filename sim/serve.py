"""The simulated vehicle's one command line (`python -m sim.serve`, what `fcbridge run` / `fcbridge sim` launch)."""

# It flies the scenario's aircraft behind sim.vehicle, announces its bound ports on stdout as one
# `READY {json}` line and, when it stops, its report as one `REPORT {json}` line. A bad option or
# configuration ends with a one-line error on stderr and exit status 2, before READY.

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from fcbridge.config import Config, ConfigError, load_config
from fcbridge.link.signing import SigningConfig
from fcbridge.output_paths import check_output_file
from sim.plants.aircraft import SimAircraft
from sim.plants.registry import build_plant, get_plant, plant_names
from sim.vehicle.config import NoiseConfig, VehicleConfig
from sim.vehicle.pacers import run_vehicle
from sim.vehicle.personalities import get_personality, personality_for, personality_names
from sim.vehicle.report import VehicleReport

__all__ = ["main"]

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2
# lockstep waits for the daemon by design: a busy machine is not a lost link, so the wall-clock
# timeouts there are generous (real time keeps the tight VehicleConfig defaults)
_LOCKSTEP_SLACK_S = 3.0
# standard deviations at --noise 1: attitude rad, rate rad/s, velocity m/s, position m, load factor g
_NOISE_AT_1 = {
    "attitude_std_rad": 0.002,
    "rate_std_rad_s": 0.005,
    "velocity_std_m_s": 0.05,
    "position_std_m": 0.5,
    "load_factor_std": 0.01,
}


class _UsageError(Exception):
    """A bad option: reported on stderr, exit status 2."""


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m sim.serve", description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--plant", choices=plant_names(), default="kinematic")
    ap.add_argument(
        "--autopilot",
        choices=personality_names(),
        default="fcbridge",
        help="the autopilot it behaves as (default %(default)s; ardupilot and px4 fly in real time only)",
    )
    ap.add_argument("--config", default=None, help="scenario TOML (default: the plant's own scenario)")
    ap.add_argument("--set", action="append", default=[], help="KEY=VALUE config override, repeatable")
    ap.add_argument("--listen", default="udpin:127.0.0.1:14560", help="companion link URL (default %(default)s)")
    ap.add_argument(
        "--gcs", default="udpout:127.0.0.1:14550", help="ground-station URL or 'none' (default %(default)s)"
    )
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument(
        "--lockstep",
        dest="realtime",
        action="store_false",
        help="step only on the daemon's targets (default for fcbridge)",
    )
    mode.add_argument(
        "--realtime",
        dest="realtime",
        action="store_true",
        help="step on the wall clock (default for ardupilot and px4)",
    )
    ap.set_defaults(realtime=None)
    ap.add_argument("--duration", type=float, default=0.0, help="simulated seconds to fly, 0 = until stopped")
    ap.add_argument("--tlog", default=None, help="write a tlog of everything sent and received here")
    ap.add_argument("--report-json", default=None, help="write the end-of-run summary here")
    ap.add_argument("--signing-passphrase-file", default=None, help="MAVLink 2 signing key = sha256(passphrase)")
    ap.add_argument("--seed", type=int, default=None, help="aircraft seed (same as --set scenario.seed=N)")
    ap.add_argument(
        "--physics-rate",
        type=float,
        default=None,
        help="Hz, a multiple of the control rate 1/scenario.dt_s (default: the control rate)",
    )
    ap.add_argument(
        "--lockstep-timeout",
        type=float,
        default=None,
        help=f"s of wall time without the awaited target (default {_LOCKSTEP_SLACK_S:g} in lockstep)",
    )
    ap.add_argument("--target-timeout", type=float, default=None, help="s per axis, then wings level (default 0.5)")
    ap.add_argument(
        "--companion-timeout",
        type=float,
        default=None,
        help=f"s of companion silence = link lost (default 0.8; {_LOCKSTEP_SLACK_S:g} in lockstep)",
    )
    ap.add_argument("--noise", type=float, default=0.0, help="scale of the default telemetry noise (0 = off)")
    ap.add_argument("--noise-seed", type=int, default=0, help="seed of the telemetry noise")
    ap.add_argument("--log-level", default="WARNING", help="logging level on stderr (default %(default)s)")
    return ap


def _noise(args: argparse.Namespace) -> NoiseConfig:
    return NoiseConfig(seed=args.noise_seed, **{k: v * args.noise for k, v in _NOISE_AT_1.items()})


def _vehicle_config(args: argparse.Namespace, config: Config, signing: SigningConfig | None) -> VehicleConfig:
    """The VehicleConfig for these options and this scenario; raises ConfigError / ValueError."""
    rate_hz = 1.0 / config.scenario.dt_s
    if args.realtime is None:
        args.realtime = not get_personality(args.autopilot).lockstep_capable
    optional: dict[str, Any] = (
        {} if args.realtime else {"lockstep_timeout_s": _LOCKSTEP_SLACK_S, "companion_timeout_s": _LOCKSTEP_SLACK_S}
    )
    for key, value in (
        ("lockstep_timeout_s", args.lockstep_timeout),
        ("target_timeout_s", args.target_timeout),
        ("companion_timeout_s", args.companion_timeout),
    ):
        if value is not None:
            optional[key] = value
    vc = VehicleConfig(
        signing=signing,
        companion_url=args.listen,
        gcs_url=None if args.gcs.lower() == "none" else args.gcs,
        lockstep=not args.realtime,
        control_rate_hz=rate_hz,
        physics_rate_hz=rate_hz if args.physics_rate is None else args.physics_rate,
        duration_s=args.duration,
        roll_limit_deg=config.limits.roll_max_deg,
        load_factor_min=config.limits.load_factor_min,
        load_factor_max=config.limits.load_factor_max,
        tlog_path=args.tlog,
        noise=_noise(args),
        autopilot=args.autopilot,
        pitch_time_constant_s=config.actuation.pitch_time_constant_s,
        **optional,
    )
    personality_for(vc)  # the autopilot's name and its lockstep capability
    return vc


def _aircraft(plant: str, config: Config) -> SimAircraft:
    """The scenario's aircraft on the chosen plant; raises _UsageError if it cannot be built."""
    try:
        # the bare plant: the personality is the autopilot here, so [actuation] mode is the offline loop's only
        return build_plant(plant, config)  # a plant's heavy dependency (jsbsim) is imported only now
    except (ValueError, RuntimeError) as exc:
        raise _UsageError(f"{plant} plant: {exc}") from exc


def _report_summary(report: VehicleReport) -> dict[str, Any]:
    """The --report-json document: what `fcbridge run` reads back."""
    return {
        "reason": report.reason,
        "sim_time_s": report.sim_time_s,
        "wall_time_s": report.wall_time_s,
        "counters": dict(asdict(report.counters)),
        "codec_dropped": {k: int(sum(c.dropped.values())) for k, c in report.codec.items()},
        "foreign_dropped": {k: int(getattr(c, "foreign_dropped", 0)) for k, c in report.transport.items()},
        "tlog_frames": report.tlog_frames,
        "rejected_unsigned": {k: int(c.dropped.get("bad_signature", 0)) for k, c in report.codec.items()},
    }


def _setup(args: argparse.Namespace) -> tuple[VehicleConfig, SimAircraft]:
    """Everything that can fail on a bad option, before any socket opens; raises _UsageError."""
    sets = list(args.set) + ([f"scenario.seed={args.seed}"] if args.seed is not None else [])
    try:
        scenario = get_plant(args.plant).scenario  # None: the embedded default
        config = load_config(args.config or (None if scenario is None else str(scenario)), sets)
    except ConfigError as exc:
        raise _UsageError(f"ConfigError: {exc}") from exc
    signing = None
    if args.signing_passphrase_file:
        try:
            signing = SigningConfig.from_passphrase_file(args.signing_passphrase_file)
        except ValueError as exc:
            raise _UsageError(f"error: {exc}") from exc
    try:
        vc = _vehicle_config(args, config, signing)
        for path, option in ((args.tlog, "--tlog"), (args.report_json, "--report-json")):
            if path:
                check_output_file(Path(path), option)
    except ValueError as exc:  # ConfigError and OutputPathError are ValueErrors
        raise _UsageError(f"error: {exc}") from exc
    return vc, _aircraft(args.plant, config)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        logging.basicConfig(
            level=args.log_level.upper(), stream=sys.stderr, format="%(asctime)s %(name)s %(levelname)s %(message)s"
        )
        vc, aircraft = _setup(args)
    except _UsageError as exc:
        print(str(exc), file=sys.stderr)
        return EXIT_USAGE
    except ValueError as exc:  # an unknown --log-level
        print(f"error: --log-level: {exc}", file=sys.stderr)
        return EXIT_USAGE

    def ready(ports: Mapping[str, str]) -> None:
        print("READY " + json.dumps(dict(ports)), flush=True)

    try:
        report = run_vehicle(vc, aircraft, on_ready=ready)
    except OSError as exc:  # e.g. the port is taken
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_FAIL
    if args.report_json:
        with open(args.report_json, "w", encoding="utf-8") as fh:
            json.dump(_report_summary(report), fh, indent=2, default=str)
    print("REPORT " + json.dumps(report.to_dict(), default=str), flush=True)
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
