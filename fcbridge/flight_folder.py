"""The run folder of `fcbridge daemon --out DIR`: a flight on any vehicle, recheckable as a `fcbridge run` is.

While the daemon flies, record.csv is streamed into the folder (one row per control tick, the columns of
``fcbridge.summary.RECORD_COLUMNS``) and daemon.tlog with it unless --tlog names another file. When the daemon
ends, the designs the ticks flew (design.json, and design-N.json for each later one: record.csv's ``design``
column) and summary.json are written beside them, so `fcbridge verify DIR` rechecks every tick's certificate
flags of a flight on ArduPlane, PX4 or a real flight controller from the folder alone. The plant is the vehicle
itself: summary.json says the certificate, which is the kinematic model's, does not cover its airframe nor the
autopilot's loops.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fcbridge.daemon.faults import frames_dropped
from fcbridge.daemon.loop import ControllerDaemon
from fcbridge.run_folder import write_design_files
from fcbridge.summary import summarise, write_summary

__all__ = ["FLIGHT_PLANT", "FlightFolder"]

#: summary.json's "plant" of a flight on a vehicle the daemon does not simulate
FLIGHT_PLANT = "vehicle"


class FlightFolder:
    """``out``: the folder (created and checked by the caller); ``tlog``: the tlog path the user gave, if any."""

    def __init__(self, out: Path, tlog: Path | None = None) -> None:
        self.out = out
        self.record_path = out / "record.csv"
        self.tlog_path = tlog if tlog is not None else out / "daemon.tlog"

    def finish(self, daemon: ControllerDaemon, exit_code: int, stopped: bool) -> dict[str, Any]:
        """Write summary.json and design.json once the daemon has ended; returns the summary.

        summary.json's configuration is the one flown at the end (a ground station's FCB_* changes included);
        exit_code: the daemon's exit status; stopped: ended by a signal before its --duration."""
        config = daemon.config
        rec = daemon.record_arrays()
        faults = daemon.faults()
        duration = float(daemon.options.duration_s)
        dt = config.scenario.dt_s
        profile = daemon.core.profile
        started = daemon.engaged_wall_s
        summary = summarise(
            rec,
            plant=FLIGHT_PLANT,
            mode=f"{config.controller.gains}+{config.controller.compensation}",
            seed=config.scenario.seed,
            wall_s=daemon.clock() - started if started is not None else 0.0,
            dropped_packets=frames_dropped(faults),
            region=daemon.controller.region,
            command_path="direct" if profile is None or profile.name == "fcbridge" else f"{profile.name} pitch loop",
            extra={
                "autopilot": profile.name if profile is not None else None,
                "lockstep": bool(daemon.core.lockstep),
                "daemon_exit": exit_code,
                "faults": faults,
                "stopped_early": bool(stopped),
                "expected_ticks": int(round(duration / dt)) if duration > 0 else None,
            },
        )
        write_summary(self.out / "summary.json", summary)
        write_design_files(self.out, daemon.core.flown.folder_designs(), rec["design"])
        return summary
