"""The offline "ardupilot" actuation against the MAVLink loopback it stands for, on one scenario.

    python tools/actuation_equivalence.py [--plant kinematic|jsbsim] [--set KEY=VALUE ...] [--out DIR]
                                          [--loopback DIR]

Flies ``fcbridge run --autopilot ardupilot`` (the simulated ArduPlane in real time, the daemon's ardupilot
profile: 25 Hz telemetry streams, stamped apart, the daemon predicting between them), unless --loopback names
a run folder of one already flown. The real-time run engages about 50 ms after arming, and the vehicle flies
the pre-engagement targets meanwhile, so the offline chain (sim.closed_loop with actuation.mode = "ardupilot")
is started from the vehicle's state at engagement: χ, γ from GLOBAL_POSITION_INT, φ from ATTITUDE and n_z
from RAW_IMU in the daemon's tlog, interpolated to the time_boot_ms of the first engaged target (JSBSim trims
a steady turn there: the engagement state's rates are not reproduced). The offline "direct" loop from the
same state gives the scale of what the actuation changes. Prints, and writes DIR/equivalence.json: the
largest and rms differences of χ and γ on the loopback's tick times, per time window, and ITAE, overshoot
and final error of both. A kinematic comparison wants scenario.disturbance_level=0: the real-time vehicle
draws its disturbance per physics step from arming, so its realisation is shifted against the offline one.

The real-time start races: the daemon engages on the arming COMMAND_ACK, and when its first tick comes before
the vehicle's first ATTITUDE after arming it starts from the disarmed ("parked", level) attitude: the
controller from φ = 0 and the pitch loop from α̂ = θ − γ = −γ, which the offline chain cannot reproduce.
Such a run is flagged (engagement.parked_attitude), and so is one whose daemon engaged on a roll more than 1°
from the vehicle's (the pre-engagement targets moved it meanwhile): engagement.comparable is false, and the
comparison then says little.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fcbridge import cli  # noqa: E402
from fcbridge.config import ConfigError, load_config  # noqa: E402
from fcbridge.control.metrics import response_metrics  # noqa: E402
from sim.closed_loop import fly  # noqa: E402

__all__ = ["EngagementState", "engagement_state", "compare", "main"]

WINDOWS_S = ((0.0, 2.0), (2.0, 5.0), (5.0, 10.0), (10.0, math.inf))


@dataclass(frozen=True, slots=True)
class EngagementState:
    """The vehicle's state at the first engaged target: time_boot_ms and χ, γ, φ (rad), n_z (g).

    parked_attitude: the daemon's last ATTITUDE before that target was still the disarmed one (level, θ = 0):
    the daemon then engaged on it, and its pitch loop started from α̂ = 0 − γ (see the module docstring).
    """

    time_boot_ms: int
    course_rad: float
    flight_path_rad: float
    roll_rad: float
    load_factor: float
    parked_attitude: bool
    engaged_roll_rad: float

    @property
    def comparable(self) -> bool:
        """The daemon engaged on a flying attitude within 1° of the vehicle's roll at that time."""
        return not self.parked_attitude and abs(self.engaged_roll_rad - self.roll_rad) <= math.radians(1.0)


def engagement_state(tlog: Path) -> EngagementState:
    """The vehicle's telemetry in the daemon's tlog, interpolated to the first target sent once engaged."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    engaged, boot0, parked_used, roll_used = False, None, False, math.nan
    pos: list[tuple[float, float, float, float]] = []
    att: list[tuple[float, float, float]] = []
    imu: list[tuple[float, float]] = []
    while (msg := log.recv_match()) is not None:
        kind = msg.get_type()
        if kind == "STATUSTEXT" and "engaged, controller running" in msg.text:
            engaged = True
        elif kind == "SET_ATTITUDE_TARGET" and engaged and boot0 is None:
            boot0 = int(msg.time_boot_ms)
            # the attitude the daemon engaged on: the last one it had received, in the log's order
            parked_used = bool(att) and att[-1][1] == 0.0 and att[-1][2] == 0.0
            roll_used = att[-1][1] if att else math.nan
        elif kind == "GLOBAL_POSITION_INT":
            pos.append((msg.time_boot_ms, msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0))
        elif kind == "ATTITUDE":
            att.append((msg.time_boot_ms, msg.roll, msg.pitch))
        elif kind == "RAW_IMU":  # milli-g along body z, down positive; time_usec is the boot time here
            imu.append((msg.time_usec / 1000.0, -msg.zacc / 1000.0))
    if boot0 is None or not pos or not att or not imu:
        raise ValueError(f"{tlog}: no engaged target, or no telemetry to read the state from")
    p, a, i = np.array(pos), np.array(att), np.array(imu)
    vn, ve, vd = (float(np.interp(boot0, p[:, 0], p[:, k])) for k in (1, 2, 3))
    return EngagementState(
        time_boot_ms=boot0,
        course_rad=math.atan2(ve, vn),
        flight_path_rad=math.atan2(-vd, math.hypot(vn, ve)),
        roll_rad=float(np.interp(boot0, a[:, 0], a[:, 1])),
        load_factor=float(np.interp(boot0, i[:, 0], i[:, 1])),
        parked_attitude=parked_used,
        engaged_roll_rad=float(roll_used),
    )


def _record(path: Path) -> dict[str, np.ndarray]:
    with path.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def _metrics(t: np.ndarray, e_chi: np.ndarray, e_gamma: np.ndarray) -> dict[str, dict[str, float]]:
    m = response_metrics(t, {"e_chi": e_chi, "e_gamma": e_gamma})
    return {sig: {k: float(v[k]) for k in ("itae", "overshoot_pct", "final_abs")} for sig, v in m.items()}


def compare(run_dir: Path, plant: str, sets: list[str]) -> dict:
    """The loopback run in run_dir against the offline chain ("ardupilot" and "direct") from its engagement state."""
    scenario = None if plant == "kinematic" else ROOT / "config" / f"{plant}.toml"
    rec = _record(run_dir / "record.csv")
    eng = engagement_state(run_dir / "daemon.tlog")
    start = [
        f"scenario.course0_deg={math.degrees(eng.course_rad)}",
        f"scenario.flight_path0_deg={math.degrees(eng.flight_path_rad)}",
        f"scenario.roll0_deg={math.degrees(eng.roll_rad)}",
        f"scenario.load_factor0={eng.load_factor}",
    ]
    flown = {
        mode: fly(load_config(scenario, [*sets, *start, f"actuation.mode={mode}"]), plant=plant).record
        for mode in ("ardupilot", "direct")
    }
    cfg = load_config(scenario, sets)
    ref_chi, ref_gamma = math.radians(cfg.scenario.course_ref_deg), math.radians(cfg.scenario.flight_path_ref_deg)
    n = min(rec["t_s"].size, flown["ardupilot"].t.size - 1)
    t = rec["t_s"][:n]
    # the record's x is the daemon's estimate; its e is against the measured course and flight path
    loop_chi = np.unwrap(ref_chi - rec["e_chi_rad"][:n])
    loop_gamma = ref_gamma - rec["e_gamma_rad"][:n]
    out: dict = {"plant": plant, "sets": sets, "engagement": {**asdict(eng), "comparable": eng.comparable}}
    out["ticks"] = int(n)
    out["loopback"] = _metrics(t, rec["e_chi_rad"][:n], rec["e_gamma_rad"][:n])
    for mode, r in flown.items():
        d_chi = np.degrees(loop_chi - np.interp(t, r.t, np.unwrap(r.x[:, 0])))
        d_gamma = np.degrees(loop_gamma - np.interp(t, r.t, r.x[:, 1]))
        windows = {}
        for lo, hi in WINDOWS_S:
            sel = (t >= lo) & (t < hi)
            if not sel.any():
                continue  # a run shorter than the window
            windows[f"{lo:g}-{hi:g}s"] = {
                "max_abs_d_chi_deg": float(np.abs(d_chi[sel]).max()),
                "max_abs_d_gamma_deg": float(np.abs(d_gamma[sel]).max()),
            }
        out[f"offline_{mode}"] = {
            "metrics": _metrics(r.t, r.e[:, 0], r.e[:, 1]),
            "max_abs_d_chi_deg": float(np.abs(d_chi).max()),
            "rms_d_chi_deg": float(np.sqrt(np.mean(d_chi**2))),
            "max_abs_d_gamma_deg": float(np.abs(d_gamma).max()),
            "rms_d_gamma_deg": float(np.sqrt(np.mean(d_gamma**2))),
            "windows": windows,
        }
    return out


def _print(res: dict) -> None:
    e = res["engagement"]
    print(
        f"{res['plant']} {' '.join(res['sets'])}: engaged at χ {math.degrees(e['course_rad']):.2f}°, "
        f"γ {math.degrees(e['flight_path_rad']):.2f}°, φ {math.degrees(e['roll_rad']):.2f}°, n_z {e['load_factor']:.3f}"
        + ("" if e["comparable"] else " (engaged on another attitude than flown: not comparable)")
    )
    rows = [("loopback ardupilot", res["loopback"], None)]
    rows += [(f"offline {m}", res[f"offline_{m}"]["metrics"], res[f"offline_{m}"]) for m in ("ardupilot", "direct")]
    print(
        f"{'':20s} {'ITAE χ':>8s} {'ITAE γ':>8s} {'OS χ %':>7s} {'OS γ %':>7s}   vs loopback: max|Δχ| max|Δγ| (rms) °"
    )
    for name, m, d in rows:
        line = (
            f"{name:20s} {m['e_chi']['itae']:8.4f} {m['e_gamma']['itae']:8.4f} "
            f"{m['e_chi']['overshoot_pct']:7.2f} {m['e_gamma']['overshoot_pct']:7.2f}"
        )
        if d is not None:
            line += (
                f"   {d['max_abs_d_chi_deg']:.3f} {d['max_abs_d_gamma_deg']:.3f} "
                f"({d['rms_d_chi_deg']:.3f}, {d['rms_d_gamma_deg']:.3f})"
            )
        print(line)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", choices=("kinematic", "jsbsim"), default="kinematic")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", default="tools/out/actuation", help="output folder")
    ap.add_argument("--loopback", default=None, help="an ardupilot loopback run folder to use instead of flying one")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    run_dir = Path(args.loopback) if args.loopback else out / f"loopback_{args.plant}"
    if args.loopback is None:
        sets = [a for s in args.set for a in ("--set", s)]
        code = cli.main(
            ["run", "--sim", args.plant, "--autopilot", "ardupilot", "--companion-port", "0"]
            + ["--out", str(run_dir), "--no-plot", *sets]
        )
        if code != 0:
            print(f"error: the loopback run failed (exit {code})", file=sys.stderr)
            return code
    try:
        res = compare(run_dir, args.plant, args.set)
    except (ConfigError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    (out / f"equivalence_{args.plant}.json").write_text(json.dumps(res, indent=2) + "\n", encoding="utf-8")
    _print(res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
