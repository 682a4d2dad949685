"""Reproduce the paper's experiment (Sec. 4) for six controllers and report what does and does not hold.

    python tools/reproduce_paper.py [--config config/paper.toml] [--seeds N] [--out DIR] [--set k=v ...]

Prints ITAE, peak time and maximum overshoot of e_χ, e_γ, ė_χ, ė_γ (the paper's Fig. 4), the
certified fraction of ticks and the stage-2 solve time; writes results.json, timeseries.png
(Fig. 2 analogue) and eigenvalues.png (Fig. 3 analogue) into --out.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from fcbridge.config import Config, ConfigError, load_config
from fcbridge.control.jacobian import closed_loop_blocks, closed_loop_jacobian
from fcbridge.gains import GainSet, paper_delta_k, plant_from_config
from sim.closed_loop import VARIANTS, ClosedLoopRecord, Variant, fly

SIGNALS = ("e_chi", "e_gamma", "e_dot_chi", "e_dot_gamma")
# the six controllers of the paper's comparison; the sweep's calibrated baselines need its calibration
# cases, and lqr_PI its own gain design
PAPER_VARIANTS = (
    "paper_K",
    "paper_K+paper_dK_fixed",
    "paper_K+online_dK",
    "sound_K",
    "sound_K+online_dK",
    "decoupled_PID",
)


def run_variant(config: Config, variant: Variant) -> tuple[dict, ClosedLoopRecord, GainSet]:
    """One variant flown on the scenario: its summary for results.json, its record and its gains."""
    flown = fly(config, variant)
    rec, stats = flown.record, flown.stats
    summary = {
        "metrics": flown.metrics,
        "certified_fraction": stats["certified_fraction"],
        "certified_nominal_fraction": stats["certified_nominal_fraction"],
        "saturated_fraction": stats["saturated_fraction"],
        "fallback_ticks": stats["fallback_ticks"],
        "hold_ticks": rec.hold_ticks,
        "solve_ms": stats["solve_ms"],
        "tau_min": float(np.min(rec.tau)),
        "tau_median": float(np.median(rec.tau)),
        "alpha_trim": flown.gains.alpha,
        "K": flown.gains.K.tolist(),
    }
    return summary, rec, flown.gains


def _fmt_table(results: dict, seeds: int) -> str:
    lines = []
    hdr = (
        f"{'controller':26s}"
        + "".join(f"{s + ' ITAE':>18s}" for s in SIGNALS)
        + f"{'OS% e_chi':>11s}{'OS% e_gam':>11s}"
        f"{'Tp e_chi':>9s}{'Tp e_gam':>9s}{'cert %':>8s}{'solve p50/p99 ms':>18s}"
    )
    lines.append(hdr)
    for name, r in results.items():
        m = r["mean"]
        sd = r["std"]
        row = f"{name:26s}"
        for s in SIGNALS:
            cell = f"{m[s]['itae']:.2f}" + (f"±{sd[s]['itae']:.2f}" if seeds > 1 else "")
            row += f"{cell:>18s}"
        row += f"{m['e_chi']['overshoot_pct']:11.1f}{m['e_gamma']['overshoot_pct']:11.1f}"
        row += f"{m['e_chi']['peak_time_s']:9.2f}{m['e_gamma']['peak_time_s']:9.2f}"
        # certified with d = 0 (the disturbance-bound flag is 0 at the paper's L = 0.5: its ISS level exceeds c)
        row += f"{100 * r['certified_nominal_fraction']:8.1f}" + _solve_cell(r["solve_ms"])
        lines.append(row)
    return "\n".join(lines)


def _solve_cell(ms: dict) -> str:
    if ms["p50"] is None or ms["p99"] is None:
        return f"{'none':>9s}"
    return f"{ms['p50']:9.3f}/{ms['p99']:.3f}"


def _max_or_none(values: list) -> float | None:
    present = [v for v in values if v is not None]
    return float(np.max(present)) if present else None


def _aggregate(per_seed: list[dict]) -> dict:
    out = {"mean": {}, "std": {}}
    for s in SIGNALS:
        for stat in ("mean", "std"):
            fn = np.mean if stat == "mean" else np.std
            out[stat][s] = {k: float(fn([p["metrics"][s][k] for p in per_seed])) for k in per_seed[0]["metrics"][s]}
    out["certified_fraction"] = float(np.mean([p["certified_fraction"] for p in per_seed]))
    out["certified_nominal_fraction"] = float(np.mean([p["certified_nominal_fraction"] for p in per_seed]))
    out["saturated_fraction"] = float(np.mean([p["saturated_fraction"] for p in per_seed]))
    out["fallback_ticks"] = int(np.sum([p["fallback_ticks"] for p in per_seed]))
    # the slowest seed's; None for a controller without stage-2 solves
    out["solve_ms"] = {k: _max_or_none([p["solve_ms"][k] for p in per_seed]) for k in ("p50", "p99")}
    out["alpha_trim"] = per_seed[0]["alpha_trim"]
    out["K"] = per_seed[0]["K"]
    out["per_seed_itae"] = {s: [p["metrics"][s]["itae"] for p in per_seed] for s in ("e_chi", "e_gamma")}
    return out


def _plots(out: Path, recs: dict, gains: dict, config) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 8), sharex=True)
    for name, rec in recs.items():
        for ax, (sig, idx, label) in zip(
            axes.flat,
            (("e", 1, "e_γ (rad)"), ("e", 0, "e_χ (rad)"), ("e_dot", 1, "ė_γ (rad/s)"), ("e_dot", 0, "ė_χ (rad/s)")),
        ):
            ax.plot(rec.t, getattr(rec, sig)[:, idx], label=name, lw=1)
            ax.set_ylabel(label)
            ax.grid(True, alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Paper scenario, seed %d (Fig. 2 analogue)" % config.scenario.seed)
    fig.tight_layout()
    fig.savefig(out / "timeseries.png", dpi=110)
    plt.close(fig)

    plant = plant_from_config(config)
    L1, L2 = closed_loop_blocks(*(f(*plant.trim()) for f in (plant.A, plant.B)))
    fig, ax = plt.subplots(figsize=(8, 6))
    Kp = gains["paper_K"].K
    for label, K, mk in (
        ("J_K(0), paper K", Kp, "o"),
        ("J_{K+ΔK}(0), paper K + paper ΔK", Kp + paper_delta_k(config.paper), "s"),
        ("J_K(0), sound K", gains["sound_K"].K, "^"),
    ):
        ev = np.linalg.eigvals(closed_loop_jacobian(L1, L2, K))
        ax.scatter(ev.real, ev.imag, marker=mk, s=60, label=label, zorder=3)
    rec = recs["sound_K+online_dK"]
    K = gains["sound_K+online_dK"].K
    evs = []
    for k in range(0, len(rec.tau), 10):
        x, u = rec.x[k], rec.u[k]
        L1k, L2k = closed_loop_blocks(plant.A(x, u), plant.B(x, u))
        evs.append(np.linalg.eigvals(closed_loop_jacobian(L1k, L2k, K + rec.delta_k[k])))
    evs = np.concatenate(evs)
    ax.scatter(evs.real, evs.imag, s=4, alpha=0.3, label="J_{K+ΔK}(x(t)), sound K + online ΔK, along the run")
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlabel("Re")
    ax.set_ylabel("Im")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Closed-loop eigenvalues (Fig. 3 analogue)")
    fig.tight_layout()
    fig.savefig(out / "eigenvalues.png", dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None, help="scenario TOML (default: the embedded paper scenario)")
    ap.add_argument("--seeds", type=int, default=1, help="repeat over N disturbance seeds (seed, seed+1, ...)")
    ap.add_argument("--out", default="tools/out/paper", help="output folder")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--no-plots", action="store_true")
    args = ap.parse_args(argv)
    if args.seeds < 1 or args.seeds > 1000:
        print("error: --seeds must be in [1, 1000]", file=sys.stderr)
        return 2
    try:
        base = load_config(args.config, args.set)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results, recs, gains = {}, {}, {}
    for name in PAPER_VARIANTS:
        variant, per_seed = VARIANTS[name], []
        for i in range(args.seeds):
            cfg = load_config(args.config, args.set + [f"scenario.seed={base.scenario.seed + i}"])
            summary, rec, g = run_variant(cfg, variant)
            per_seed.append(summary)
            if i == 0:
                recs[name], gains[name] = rec, g
        results[name] = _aggregate(per_seed)
    wall = time.perf_counter() - t0
    print(
        f"paper scenario: T = {base.scenario.duration_s} s, dt = {base.scenario.dt_s} s, L = "
        f"{base.scenario.disturbance_level}, seeds {base.scenario.seed}..{base.scenario.seed + args.seeds - 1}"
    )
    print(_fmt_table(results, args.seeds))
    s, o = results["sound_K"]["mean"], results["sound_K+online_dK"]["mean"]
    p = results["paper_K"]["mean"]
    checks = {
        "online_dK_no_worse_than_sound_K": {c: o[f"e_{c}"]["itae"] <= s[f"e_{c}"]["itae"] for c in ("chi", "gamma")},
        "online_dK_better_than_paper_K": {c: o[f"e_{c}"]["itae"] < p[f"e_{c}"]["itae"] for c in ("chi", "gamma")},
        "paper_dK_fixed_improves_chi_as_claimed": results["paper_K+paper_dK_fixed"]["mean"]["e_chi"]["itae"]
        < p["e_chi"]["itae"],
    }
    print("checks:", json.dumps(checks))
    print(f"wall time {wall:.1f} s")
    doc = {
        "config": args.config,
        "seeds": args.seeds,
        "first_seed": base.scenario.seed,
        "wall_s": wall,
        "variants": results,
        "checks": checks,
    }
    (out / "results.json").write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    if not args.no_plots:
        _plots(out, recs, gains, base)
    print(
        f"wrote {out / 'results.json'}"
        + ("" if args.no_plots else f", {out / 'timeseries.png'}, {out / 'eigenvalues.png'}")
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
