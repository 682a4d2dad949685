"""`fcbridge run`: the simulated vehicle in its own process, the controller daemon in this one, over UDP."""

from __future__ import annotations

import json
import logging
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

from fcbridge.config import Config
from fcbridge.daemon.faults import frames_dropped
from fcbridge.daemon.loop import ControllerDaemon, open_link
from fcbridge.daemon.options import DaemonOptions
from fcbridge.daemon.phase import ExitReason
from fcbridge.link.transports.base import Datagram, Transport, TransportCounters
from fcbridge.orchestrate.defaults import READY_TIMEOUT_S, RUNS_DIR, companion_connect_url, companion_listen_url
from fcbridge.orchestrate.options import RunOptions
from fcbridge.orchestrate.sim_entry import RUN_OFFLINE, module_argv
from fcbridge.orchestrate.vehicle_process import VehicleArgs, VehicleProcess, VehicleStartError
from fcbridge.output_paths import OutputPathError, check_output_file, prepare_output_dir
from fcbridge.run_folder import write_design_files
from fcbridge.summary import summarise, write_record_csv, write_summary
from fcbridge.summary_report import plot_record, print_summary

__all__ = ["run_scenario", "default_run_dir", "RunError"]


class RunError(RuntimeError):
    """A run could not start (bad option, vehicle did not come up); `code` is the exit status."""

    def __init__(self, message: str, code: int = 2) -> None:
        super().__init__(message)
        self.code = code


_log = logging.getLogger(__name__)
_EXIT_USAGE = 2  # the vehicle's status for a refused option or configuration, before READY
# summary.json's daemon_exit for each way a daemon session ends: 0 flown or stopped, 3 no vehicle, 4 link lost
DAEMON_EXIT_CODES = {ExitReason.COMPLETED: 0, ExitReason.STOPPED: 0, ExitReason.NO_VEHICLE: 3, ExitReason.LINK_LOST: 4}


class _LinkAfterReady:
    """The daemon's companion link, opened once the vehicle has announced its port.

    The daemon is built first, so the whole configuration is checked before any process starts; the
    vehicle's port (ephemeral with --companion-port 0) is only known from its READY line. Until open(),
    a send is dropped (the daemon's goodbye STATUSTEXT when the vehicle never came up).
    """

    def __init__(self) -> None:
        self._endpoint: Transport | None = None

    def open(self, url: str) -> None:
        self._endpoint = open_link(url)

    @property
    def is_stream(self) -> bool:
        return self._endpoint is not None and self._endpoint.is_stream

    def _open_endpoint(self) -> Transport:
        if self._endpoint is None:
            raise RuntimeError("the daemon's link is used before the vehicle announced its port")
        return self._endpoint

    @property
    def local_address(self) -> tuple[str, int] | str:
        return self._open_endpoint().local_address

    def send(self, data: bytes) -> bool:
        return False if self._endpoint is None else self._endpoint.send(data)

    def recv(self, timeout_s: float = 0.0) -> Datagram | None:
        return self._open_endpoint().recv(timeout_s)

    def counters(self) -> TransportCounters:
        return self._open_endpoint().counters()

    def close(self) -> None:
        if self._endpoint is not None:
            self._endpoint.close()


def default_run_dir() -> Path:
    return Path(RUNS_DIR) / time.strftime("%Y%m%d-%H%M%S")


def _run_offline(opts: RunOptions, out: Path) -> int:
    cmd = module_argv(RUN_OFFLINE, "--plant", opts.plant, "--out", str(out), *opts.config_args())
    if opts.summary_json:
        cmd += ["--summary-json", str(opts.summary_json)]
    if opts.duration_s is not None:
        cmd += ["--duration", str(opts.duration_s)]
    if not opts.plot:
        cmd.append("--no-plot")
    return subprocess.call(cmd)


def vrep_peek(out: Path) -> dict:
    """The vehicle's end-of-run report, or {} if it did not write one."""
    try:
        return json.loads((out / "vehicle_report.json").read_text())
    except (OSError, ValueError):
        return {}


def _checked_duration(config: Config, opts: RunOptions) -> float:
    duration = config.scenario.duration_s if opts.duration_s is None else opts.duration_s
    if not (duration >= 0 and duration < float("inf")):
        raise RunError(f"--duration must be a finite number ≥ 0, got {opts.duration_s}")
    if duration <= 0 and not opts.paced_by_wall_clock and not opts.offline:
        raise RunError("--duration 0 (run forever) needs --realtime")
    return duration


def _signing(opts: RunOptions):
    if not opts.signing_passphrase_file:
        return None
    from fcbridge.link.signing import SigningConfig

    try:
        return SigningConfig.from_passphrase_file(opts.signing_passphrase_file)
    except ValueError as exc:
        raise RunError(str(exc)) from exc


def _vehicle_args(config: Config, opts: RunOptions, out: Path, duration: float) -> VehicleArgs:
    # the vehicle flies one period longer than the daemon records, so the last target is consumed
    return VehicleArgs(
        plant=opts.plant,
        listen_url=companion_listen_url(opts.companion_port),
        gcs_url=opts.gcs_url,
        config_args=tuple(opts.config_args()),
        realtime=opts.paced_by_wall_clock,
        duration_s=duration + 2 * config.scenario.dt_s if duration > 0 else 0.0,
        tlog_path=str(out / "vehicle.tlog"),
        report_json=str(out / "vehicle_report.json"),
        signing_passphrase_file=opts.signing_passphrase_file,
        autopilot=opts.autopilot,
    )


def _prepare_outputs(opts: RunOptions, out: Path) -> None:
    """The run folder created and --summary-json checked before anything flies: a path that cannot be written is
    one line (RunError, exit 2), not a traceback after the run."""
    try:
        if opts.summary_json:
            check_output_file(Path(opts.summary_json), "--summary-json")
        prepare_output_dir(out, "the run folder")
    except OutputPathError as exc:
        raise RunError(str(exc)) from None


def _write_summary_copy(path: Path, summary: dict) -> str | None:
    """summary.json's copy at --summary-json; why it could not be written (None if it was): the path was checked at
    the start, but the disk can still fill or the folder go away."""
    try:
        write_summary(path, summary)
    except OSError as exc:
        return f"cannot write --summary-json {path}: {exc.strerror or exc}"
    return None


def run_scenario(config: Config, opts: RunOptions, report: Callable[[str], None]) -> int:
    """Run the scenario end to end and write the run folder; returns the exit code, raises RunError.

    report receives the human summary (the CLI prints it; this module never prints).

    SIGINT/SIGTERM at any point stop the run cleanly: the daemon and the vehicle flush their tlogs,
    record.csv and summary.json (with stopped_early) are written, and no child process is left.
    """
    out = opts.out if opts.out is not None else default_run_dir()
    duration = _checked_duration(config, opts)
    signing = _signing(opts)
    _prepare_outputs(opts, out)
    if opts.offline:
        return _run_offline(opts, out)
    stop_requested: list[bool] = []
    holder: list[ControllerDaemon] = []

    def on_signal(*_: object) -> None:
        stop_requested.append(True)
        if holder:
            holder[0].stop()

    # the daemon first: it checks everything the vehicle does not (gains, FCB_* ranges) and a ConfigError
    # here reaches the CLI (exit 2) before any process starts
    link = _LinkAfterReady()
    dopts = DaemonOptions(
        connect_url=companion_connect_url(opts.companion_port),
        auto_engage=True,
        duration_s=duration,
        tlog_path=str(out / "daemon.tlog"),
        enforce_solve_budget=opts.paced_by_wall_clock,
        signing=signing,
        link_timeout_s=0.5 if opts.paced_by_wall_clock else 3.0,
        record_path=str(out / "record.csv"),
        autopilot=opts.autopilot or "fcbridge",
        # a design must not hold the loop: in real time targets would stop, in lockstep the vehicle waits 1 s at most
        background_designs=True,
    )
    daemon = ControllerDaemon(config, dopts, link=link)  # type: ignore[arg-type]  (a UdpEndpoint once open)
    prev = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    holder.append(daemon)
    rc, wall = 1, 0.0
    # the vehicle child ignores the terminal's SIGINT: we stop it ourselves, after our own logs
    vehicle = VehicleProcess(_vehicle_args(config, opts, out, duration))
    try:
        try:
            vehicle.start(READY_TIMEOUT_S)
            link.open(companion_connect_url(vehicle.companion_port))
        except VehicleStartError as exc:
            daemon.close()
            # the vehicle refuses a configuration it cannot fly (e.g. JSBSim's airframe limits) with status 2
            # and a message naming the key on stderr, before it opens a socket
            raise RunError(str(exc), code=2 if vehicle.poll() == _EXIT_USAGE else 1) from exc
        rc, wall = _fly(daemon, bool(stop_requested))
    finally:
        vehicle.stop()
        for s, h in prev.items():
            signal.signal(s, h)
    return _finish(config, opts, out, daemon, rc, wall, duration, bool(stop_requested), report)


def _fly(daemon: ControllerDaemon, stop_now: bool) -> tuple[int, float]:
    """Run the daemon to its end; returns its exit code and the wall time from the hand-over (start-up
    and connection are not flight)."""
    t0 = time.perf_counter()
    if stop_now:
        daemon.stop()
        daemon.close()
        rc = 0
    else:
        rc = DAEMON_EXIT_CODES[daemon.run()]
    return rc, time.perf_counter() - (daemon.engaged_wall_s or t0)


def _dropped(faults: dict, vrep: dict) -> int:
    """Everything dropped at either end, each frame once: the daemon's fault counters partition its codec's
    drops (malformed, unsigned, invalid or non-finite values) and add what its transport refused; the
    vehicle reports its codec drops and the datagrams from foreign addresses."""
    return (
        frames_dropped(faults)
        + int(sum(vrep.get("codec_dropped", {}).values()))
        + int(sum(vrep.get("foreign_dropped", {}).values()))
    )


# the vehicle report's counters a summary.json carries
_VEHICLE_COUNTERS = (
    "targets_accepted",
    "target_timeouts",
    "companion_link_losses",
    "lockstep_timeouts",
    "wrong_target",
)


def _finish(
    config: Config,
    opts: RunOptions,
    out: Path,
    daemon: ControllerDaemon,
    rc: int,
    wall: float,
    duration: float,
    stopped: bool,
    report: Callable[[str], None],
) -> int:
    """Write summary.json, record.csv, design.json and the PNG of a finished (or stopped) run."""
    rec = daemon.record_arrays()
    vrep = vrep_peek(out)
    faults = daemon.faults()
    faults["vehicle_malformed"] = int(sum(vrep.get("codec_dropped", {}).values()))
    faults["rejected_unsigned"] += int(sum(vrep.get("rejected_unsigned", {}).values()))
    n_expected = int(round(duration / config.scenario.dt_s)) if duration > 0 else None
    short = n_expected is not None and rec["t_s"].size < n_expected
    # early: stopped by a signal, or cut short by a stop request or a failure
    stopped_early = stopped or (short and (daemon.stop_requested or rc != 0))
    summary = summarise(
        rec,
        plant=opts.plant,
        mode=f"{config.controller.gains}+{config.controller.compensation}",
        seed=config.scenario.seed,
        wall_s=wall,
        dropped_packets=_dropped(faults, vrep),
        region=daemon.controller.region,
        command_path="direct" if opts.autopilot in (None, "fcbridge") else f"{opts.autopilot} pitch loop",
        extra={
            "lockstep": not opts.paced_by_wall_clock,
            "daemon_exit": rc,
            "faults": faults,
            "stopped_early": bool(stopped_early),
            "expected_ticks": n_expected,
            "vehicle": {k: vrep.get("counters", {}).get(k) for k in _VEHICLE_COUNTERS},
        },
    )
    write_summary(out / "summary.json", summary)
    write_design_files(out, daemon.core.flown.folder_designs(), rec["design"])
    copy_error = _write_summary_copy(Path(opts.summary_json), summary) if opts.summary_json else None
    if daemon.record.path is None:
        write_record_csv(out / "record.csv", rec)
    if rec["t_s"].size and opts.plot:
        plot_record(out / "run.png", rec, f"{opts.plant} over MAVLink, seed {config.scenario.seed}")
    report(print_summary(summary) + f"\nrun folder: {out}")
    if copy_error is not None:
        raise RunError(copy_error, code=1)
    if stopped:
        return 0
    return 0 if rc == 0 else 1
