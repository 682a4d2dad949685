"""Long fuzz run of the daemon's and the vehicle's MAVLink input paths (the CI runs a short corpus).

    python tools/fuzz.py [--count 100000] [--seed 1] [--json PATH]

Feeds `count` hostile datagrams per port (daemon companion link; vehicle companion and GCS links)
in process, interleaved with valid telemetry so the control path runs, and reports crashes,
non-finite outputs, drops by reason and peak resident memory.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import sys
import time
import traceback

from fcbridge.config import Config
from fcbridge.daemon import ControllerDaemon, DaemonOptions
from fcbridge.link.framing import MavCodec
from fcbridge.link.fuzz import hostile_datagrams
from sim.plants.kinematic import aircraft_from_config
from sim.vehicle.config import VehicleConfig
from sim.vehicle.core import VehicleCore
from sim.vehicle.links import Link


class _CaptureLink:
    """The daemon's link in this run: records what it sends, never receives (no sockets in the loop)."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def send(self, data: bytes) -> bool:
        self.sent.append(bytes(data))
        return True

    def recv(self, timeout_s: float = 0.0) -> None:
        return None

    def counters(self) -> None:
        return None

    def close(self) -> None:
        pass


def _non_finite(frames: list[bytes], rx: MavCodec) -> int:
    bad = 0
    for f in frames:
        for m in rx.decode(f):
            if m.get_type() in ("SET_ATTITUDE_TARGET", "ATTITUDE_TARGET"):
                vals = list(m.q) + [m.body_pitch_rate, m.thrust]
                bad += not all(math.isfinite(v) for v in vals)
    return bad


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    rx = MavCodec(255, 190, nonfinite_allowed={})
    report: dict = {"count_per_port": args.count, "seed": args.seed}
    crashes = 0
    t0 = time.perf_counter()

    cap = _CaptureLink()
    daemon = ControllerDaemon(Config(), DaemonOptions(), link=cap)
    good = MavCodec(1, 1)
    non_finite = 0
    t_ms = 1000
    rss0 = _rss_mb()
    for i, dg in enumerate(hostile_datagrams(args.seed, args.count)):
        try:
            daemon.process_datagram(dg)
            if i % 10 == 0:
                t_ms += 10
                m = good.mav
                for msg in (
                    m.heartbeat_encode(1, 3, 217, 15, 4),
                    m.attitude_encode(t_ms, 0.3, 0.1, 0.2, 0, 0, 0),
                    m.global_position_int_encode(t_ms, 0, 0, 100000, 100000, 2400, 600, -300, 0),
                    m.scaled_imu_encode(t_ms, 0, 0, -1000, 0, 0, 0, 0, 0, 0),
                ):
                    daemon.process_datagram(good.encode(msg))
        except Exception:  # noqa: BLE001 - counting crashes is the point
            crashes += 1
            traceback.print_exc()
        if len(cap.sent) > 5000:
            non_finite += _non_finite(cap.sent, rx)
            cap.sent.clear()
    non_finite += _non_finite(cap.sent, rx)
    report["daemon"] = {
        "crashes": crashes,
        "non_finite_targets": non_finite,
        "dropped": {k: v for k, v in daemon.codec.counters().dropped.items() if v},
        "targets_sent": daemon.targets_sent,
        "rss_growth_mb": _rss_mb() - rss0,
    }

    for link in (Link.COMPANION, Link.GCS):
        core = VehicleCore(VehicleConfig(), aircraft_from_config(Config()))
        crashes, non_finite, boot = 0, 0, 0.0
        rss0 = _rss_mb()
        out: list[bytes] = []
        for i, dg in enumerate(hostile_datagrams(args.seed + 100 + int(link is Link.GCS), args.count)):
            boot += 0.001
            try:
                out += [o.frame for o in core.receive(link, dg, boot_s=boot, wall_s=boot)]
                if i % 50 == 0:
                    out += [o.frame for o in core.service(boot_s=boot, wall_s=boot)]
                    out += [o.frame for o in core.step_physics(0.01, boot_s=boot, wall_s=boot)]
            except Exception:  # noqa: BLE001
                crashes += 1
                traceback.print_exc()
            if len(out) > 5000:
                non_finite += _non_finite(out, rx)
                out.clear()
        non_finite += _non_finite(out, rx)
        report[f"vehicle_{link.value}"] = {
            "crashes": crashes,
            "non_finite_targets": non_finite,
            "rss_growth_mb": _rss_mb() - rss0,
        }
    report["wall_s"] = time.perf_counter() - t0
    report["peak_rss_mb"] = _rss_mb()
    text = json.dumps(report, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")
    total = sum(
        report[k]["crashes"] + report[k]["non_finite_targets"] for k in ("daemon", "vehicle_companion", "vehicle_gcs")
    )
    return 0 if total == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
