"""The sweep report's plots: boxplots.png and cdfs.png (per-variant distributions of the response metrics) and
paired.png (each variant's median difference against the reference, with its interval). matplotlib is imported
only when a plot is drawn."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from sim.sweep.columns import PAIRED_LABELS, column_floats, printed
from sim.sweep.stats import PairedComparison

__all__ = ["distribution_plots", "paired_plot"]


_PLOTTED = (
    ("itae", "ITAE", "itae", 1.0),
    ("overshoot_pct", "overshoot (%)", "overshoot_pct", 1.0),
    ("peak_time_s", "peak time (s)", "peak_time_s", 1.0),
    ("final_abs", "final |e| (deg)", "final_abs_rad", 180.0 / math.pi),
)
_CHANNELS = (("e_chi", "e_χ"), ("e_gamma", "e_γ"))


def _plain_log_ticks(axis: Any) -> None:
    """Plain numbers (1, 2, 5, 10, …) on a log axis instead of powers of ten."""
    from matplotlib.ticker import FuncFormatter

    def minor(v: float, _: Any) -> str:
        # label the 2× and 5× minor ticks only: 1, 2, 5, 10, 20, 50 reads at a glance and never overlaps
        return f"{v:g}" if v > 0 and round(v / 10 ** math.floor(math.log10(v) + 1e-9)) in (2, 5) else ""

    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_formatter(FuncFormatter(minor))


def distribution_plots(out: Path, groups: dict[str, list[dict[str, str]]]) -> None:
    """boxplots.png and cdfs.png: per variant (groups: its rows), the ITAE, overshoot, peak time and final error
    of e_χ and e_γ over its runs without errors."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(groups)
    for kind in ("boxplots", "cdfs"):
        fig, axes = plt.subplots(2, 4, figsize=(18, 8.5))
        for row_ax, (ch, ch_label) in zip(axes, _CHANNELS):
            for ax, (_, label, suffix, scale) in zip(row_ax, _PLOTTED):
                data = [column_floats(groups[n], f"{ch}_{suffix}", scale) for n in names]
                finite = np.concatenate([d for d in data if d.size] or [np.zeros(0)])
                # log scale only where the spread is wide (a decade or more) and everything is positive
                logscale = (
                    suffix in ("itae", "final_abs_rad")
                    and finite.size > 0
                    and np.all(finite > 0)
                    and float(finite.max()) >= 10 * float(finite.min())
                )
                if kind == "boxplots":
                    pos = [i + 1 for i, d in enumerate(data) if d.size]
                    if pos:
                        ax.boxplot([d for d in data if d.size], positions=pos, widths=0.6, showfliers=True)
                    ax.set_xticks(range(1, len(names) + 1), names, rotation=30, ha="right", fontsize=7)
                    if logscale:
                        ax.set_yscale("log")
                        _plain_log_ticks(ax.yaxis)
                    ax.set_ylabel(f"{label} of {ch_label}")
                else:
                    for n, d in zip(names, data):
                        if d.size:
                            xs = np.sort(d)
                            # empirical CDF, from 0 just left of the smallest sample to 1 at the largest
                            ax.step(
                                np.r_[xs[0], xs],
                                np.r_[0.0, np.arange(1, xs.size + 1) / xs.size],
                                where="post",
                                label=n,
                                lw=1.2,
                            )
                    if logscale:
                        ax.set_xscale("log")
                        _plain_log_ticks(ax.xaxis)
                    ax.set_xlabel(f"{label} of {ch_label}")
                    ax.set_ylabel("fraction of runs ≤ x")
                ax.grid(True, alpha=0.3)
        if kind == "cdfs":
            axes[0, 0].legend(fontsize=7, loc="lower right")
        fig.suptitle("Sweep: per-variant distributions over the runs without errors")
        fig.tight_layout()
        fig.savefig(out / f"{kind}.png", dpi=100)
        plt.close(fig)


def paired_plot(out: Path, comp: PairedComparison) -> None:
    """paired.png: per metric, each variant's median difference against the reference with its 95 % interval."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: list[str | None] = [*comp.parts, None]
    cell = {(st.part, st.variant, st.metric): st for st in comp.stats}
    fig, axes = plt.subplots(2, 3, figsize=(16, 2.2 + 0.45 * len(comp.variants) * len(groups)), squeeze=False)
    # columns: ITAE, overshoot, final error; rows: χ, γ
    for k, metric in enumerate(comp.metrics[:6]):
        ax = axes[k % 2, k // 2]
        label, scale, unit = PAIRED_LABELS.get(metric, (metric, 1.0, ""))
        span = 0.6
        for j, part in enumerate(groups):
            off = 0.0 if len(groups) == 1 else span * (j / (len(groups) - 1) - 0.5)
            ys, med, lo, hi = [], [], [], []
            for i, v in enumerate(comp.variants):
                st = cell.get((part, v, metric))
                if st is None or st.summary.n == 0:
                    continue
                s = st.summary
                ys.append(len(comp.variants) - 1 - i + off)
                med.append(s.median * scale)
                # an unbounded interval (n ≤ 5) is drawn as its median alone
                lo.append((s.ci_low if math.isfinite(s.ci_low) else s.median) * scale)
                hi.append((s.ci_high if math.isfinite(s.ci_high) else s.median) * scale)
            if ys and part is None:
                # the pooled medians in figures too: a far-off variant squashes the others onto the zero line
                for x, y in zip(med, ys):
                    ax.annotate(printed(x), (x, y), xytext=(0, 4), textcoords="offset points", ha="center", fontsize=7)
            if ys:
                m = np.array(med)
                ax.errorbar(
                    m,
                    ys,
                    xerr=np.vstack([m - np.array(lo), np.array(hi) - m]),
                    fmt="o" if part is None else "s",
                    ms=5 if part is None else 3.5,
                    color="black" if part is None else f"C{j}",
                    capsize=3,
                    lw=1.2,
                    label="all parts" if part is None else f"part {part}",
                )
        ax.axvline(0.0, color="0.4", lw=1, ls="--")
        ax.set_yticks(range(len(comp.variants)), list(reversed(comp.variants)), fontsize=8)
        ax.set_ylim(-0.8, len(comp.variants) - 0.2)
        ax.set_xlabel(f"{label.replace(chr(92), '')} − {comp.reference}" + (f" ({unit.strip()})" if unit else ""))
        ax.grid(True, axis="x", alpha=0.3)
    if comp.parts:
        axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(
        f"Paired against {comp.reference}: median difference per case with its exact 95 % interval "
        "(left of the dashed line: better than the reference)"
    )
    fig.tight_layout()
    fig.savefig(out / "paired.png", dpi=100)
    plt.close(fig)
