"""The report of a sweep: summary.md (per-variant table, paired statistics, worst cases, failures, timing) and its plots."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim.sweep.spec import SweepSpec
from sim.sweep.stats import PairedComparison, PairedStat, paired_against
from sim.sweep.table import _cell

__all__ = ["SweepOutcome", "write_report"]


@dataclass(frozen=True, slots=True)
class SweepOutcome:
    """What one invocation did: runs in the plan, run now, found done in --out, error rows, wall time."""

    out_dir: Path
    total_runs: int
    ran: int
    resumed: int
    errors: int
    wall_s: float


_PLOTTED = (
    ("itae", "ITAE", "itae", 1.0),
    ("overshoot_pct", "overshoot (%)", "overshoot_pct", 1.0),
    ("peak_time_s", "peak time (s)", "peak_time_s", 1.0),
    ("final_abs", "final |e| (deg)", "final_abs_rad", 180.0 / math.pi),
)
_CHANNELS = (("e_chi", "e_χ"), ("e_gamma", "e_γ"))

# the paired section: every variant against this one
REFERENCE = "sound_K"
_DEG = 180.0 / math.pi
# metric column → (label, display scale, unit of a difference); the order is that of the tables and the plot
_PAIRED_LABELS = {
    "e_chi_itae": ("ITAE e_χ", 1.0, ""),
    "e_gamma_itae": ("ITAE e_γ", 1.0, ""),
    "e_chi_overshoot_pct": ("overshoot e_χ", 1.0, " pp"),
    "e_gamma_overshoot_pct": ("overshoot e_γ", 1.0, " pp"),
    "e_chi_final_abs_rad": ("final \\|e_χ\\|", _DEG, "°"),
    "e_gamma_final_abs_rad": ("final \\|e_γ\\|", _DEG, "°"),
}


def _floats(rows: list[dict[str, str]], col: str, scale: float = 1.0) -> np.ndarray:
    return np.array([float(r[col]) * scale for r in rows if not r["error"] and r[col] != ""], dtype=float)


def _by_variant(spec: SweepSpec, rows: list[dict[str, str]]) -> dict[str, list[dict[str, str]]]:
    return {v.name: [r for r in rows if r["variant"] == v.name] for v in spec.variants}


def _plain_log_ticks(axis: Any) -> None:
    from matplotlib.ticker import FuncFormatter

    def minor(v: float, _: Any) -> str:
        # label the 2× and 5× minor ticks only: 1, 2, 5, 10, 20, 50 reads at a glance and never overlaps
        return f"{v:g}" if v > 0 and round(v / 10 ** math.floor(math.log10(v) + 1e-9)) in (2, 5) else ""

    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_formatter(FuncFormatter(minor))


def _plots(out: Path, groups: dict[str, list[dict[str, str]]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(groups)
    for kind in ("boxplots", "cdfs"):
        fig, axes = plt.subplots(2, 4, figsize=(18, 8.5))
        for row_ax, (ch, ch_label) in zip(axes, _CHANNELS):
            for ax, (_, label, suffix, scale) in zip(row_ax, _PLOTTED):
                data = [_floats(groups[n], f"{ch}_{suffix}", scale) for n in names]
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


def _q(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else math.nan


def _g(x: float, fmt: str = ".3g") -> str:
    return "–" if not math.isfinite(x) else format(x, fmt)


def _describe(spec: SweepSpec) -> list[str]:
    if len(spec.parts) > 1:
        return _describe_parts(spec)
    grid = "; ".join(f"{k} ∈ {{{', '.join(_cell(v) for v in vs)}}}" for k, vs in spec.grid)
    rand = "; ".join(f"{k} ~ U[{_g(lo)}, {_g(hi)}]" for k, lo, hi in spec.random)
    fixed = "; ".join(f"{k} = {_cell(v)}" for k, v in spec.fixed)
    base = str(spec.base_path) if spec.base_path else "the embedded paper scenario"
    n_grid = math.prod(len(v) for _, v in spec.grid)
    lines = [
        f"Sweep `{spec.path}`: {spec.n_runs} runs = {spec.n_cases} cases ({n_grid} grid points × "
        f"{spec.samples} samples) × {len(spec.variants)} variants; plant: {spec.plant} "
        f"(offline closed loop); base: `{base}`; sweep seed {spec.seed}."
    ]
    if fixed:
        lines.append(f"Fixed: {fixed}.")
    if grid:
        lines.append(f"Grid: {grid}.")
    if rand:
        lines.append(f"Random (per case): {rand}.")
    lines.append(
        "Each case is flown by every variant with the same inputs and disturbance seed. "
        f"Converged: mean |e| over the last 2 s below {_g(spec.converged_deg)}° on both χ and γ "
        "(runs with errors count as not converged)."
    )
    return lines


def _describe_parts(spec: SweepSpec) -> list[str]:
    """The header of a [[part]] file: one line per study (its plant, base and case tables)."""
    lines = [
        f"Sweep `{spec.path}`: {spec.n_runs} runs = {spec.n_cases} cases in {len(spec.parts)} studies × "
        f"{len(spec.variants)} variants (offline closed loop); sweep seed {spec.seed}.",
        "",
    ]
    for part in spec.parts:
        base = f"`{part.base_path}`" if part.base_path else "the embedded paper scenario"
        what = [f"{k} = {_cell(v)}" for k, v in part.fixed]
        what += [f"{k} ∈ {{{', '.join(_cell(v) for v in vs)}}}" for k, vs in part.grid]
        what += [f"{k} ~ U[{_g(lo)}, {_g(hi)}]" for k, lo, hi in part.random]
        lines.append(
            f"- `{part.name}`: plant {part.plant}, base {base}, {part.n_cases} cases "
            f"({part.n_grid} grid points × {part.samples} samples)" + (f"; {'; '.join(what)}" if what else "")
        )
    lines += [
        "",
        "Each case is flown by every variant with the same inputs and disturbance seed. "
        f"Converged: mean |e| over the last 2 s below {_g(spec.converged_deg)}° on both χ and γ "
        "(runs with errors count as not converged). The per-variant tables are per study: plants and "
        "scenarios differ between studies, so their runs are not pooled.",
    ]
    return lines


def _variant_tables(spec: SweepSpec, rows: list[dict[str, str]]) -> list[str]:
    """The per-variant table, one per study of a [[part]] file."""
    if len(spec.parts) <= 1:
        return _variant_table(_by_variant(spec, rows))
    md: list[str] = []
    for part in spec.parts:
        md += [f"### Study `{part.name}`", ""]
        md += _variant_table(_by_variant(spec, [r for r in rows if r.get("part") == part.name]))
        md.append("")
    return md


def _variant_table(groups: dict[str, list[dict[str, str]]]) -> list[str]:
    """The per-variant table of summary.md."""
    deg = 180.0 / math.pi
    md: list[str] = []
    md += [
        "| variant | runs | errors | converged | ITAE e_χ median [p90, max] | ITAE e_γ median [p90, max] | "
        "overshoot e_χ / e_γ % (median) | peak time e_χ / e_γ s (median) | final \\|e_χ\\| / \\|e_γ\\| ° "
        "(median) | certified % mean (min) | saturated % (mean) | fallback ticks |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, g in groups.items():
        ok = [r for r in g if not r["error"]]
        conv = sum(1 for r in ok if r["converged"] == "true")
        ic, ig = _floats(g, "e_chi_itae"), _floats(g, "e_gamma_itae")
        cert, sat = _floats(g, "certified_fraction", 100.0), _floats(g, "saturated_fraction", 100.0)
        fb = _floats(g, "fallback_ticks")
        md.append(
            f"| {name} | {len(g)} | {len(g) - len(ok)} | {100 * conv / max(len(g), 1):.0f}% ({conv}/{len(g)}) | "
            f"{_g(_q(ic, 50))} [{_g(_q(ic, 90))}, {_g(_q(ic, 100))}] | "
            f"{_g(_q(ig, 50))} [{_g(_q(ig, 90))}, {_g(_q(ig, 100))}] | "
            f"{_g(_q(_floats(g, 'e_chi_overshoot_pct'), 50))} / {_g(_q(_floats(g, 'e_gamma_overshoot_pct'), 50))} | "
            f"{_g(_q(_floats(g, 'e_chi_peak_time_s'), 50))} / {_g(_q(_floats(g, 'e_gamma_peak_time_s'), 50))} | "
            f"{_g(_q(_floats(g, 'e_chi_final_abs_rad', deg), 50))} / "
            f"{_g(_q(_floats(g, 'e_gamma_final_abs_rad', deg), 50))} | "
            f"{_g(float(np.mean(cert)) if cert.size else math.nan, '.1f')} ({_g(_q(cert, 0), '.1f')}) | "
            f"{_g(float(np.mean(sat)) if sat.size else math.nan, '.1f')} | "
            f"{int(np.sum(fb)) if fb.size else 0} |"
        )
    return md


def _same_k_and_p(spec: SweepSpec, reference: str) -> list[str]:
    """The variants flown with the reference's K (hence its stage-1 P): their certified shares are comparable."""
    ref = next((v for v in spec.variants if v.name == reference), None)
    if ref is None:
        return []
    return [v.name for v in spec.variants if v.name != reference and v.gains == ref.gains]


def _paired_rows(stats: list[PairedStat]) -> list[str]:
    md = [
        "| variant | metric | n | median diff [95 % CI] | win rate (W/T/L) | sign-test p | dropped (error / missing) |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for st in stats:
        label, scale, unit = _PAIRED_LABELS.get(st.metric, (st.metric, 1.0, ""))
        s = st.summary
        md.append(
            f"| {st.variant} | {label} | {s.n} | {_g(s.median * scale)}{unit} "
            f"[{_g(s.ci_low * scale)}, {_g(s.ci_high * scale)}] | "
            f"{_g(s.win_rate, '.2f')} ({s.wins}/{s.ties}/{s.losses}) | {_g(s.sign_p, '.2g')} | "
            f"{st.dropped_error} / {st.dropped_missing} |"
        )
    return md


def _paired_section(comp: PairedComparison, certified: PairedComparison | None) -> list[str]:
    """The "Paired against sound_K" section of summary.md: one table per part (and one over all parts)."""
    ref = comp.reference
    md = ["", f"## Paired against {ref}", ""]
    if not comp.reference_present:
        md.append(
            f"The reference variant {ref} is not in this sweep (or flew no case), so there is no paired "
            f"comparison; add {ref} to `sweep.variants` to get one."
        )
        return md
    if not comp.variants:
        md.append(f"{ref} is the only variant in this sweep: there is nothing to pair it with.")
        return md
    md += [
        f"Every variant against {ref} on the same cases (same inputs and disturbance seed), case by case: "
        f"d = metric(variant) − metric({ref}); lower is better for every metric here, so d < 0 is a win. "
        f"*median diff*: the median of d, with its 95 % percentile-bootstrap interval ({comp.n_resamples} "
        "resamples of the cases, seeded from the sweep seed, so the same table gives the same interval"
        + ("; the pooled table resamples within each part" if comp.parts else "")
        + "). *win rate*: (wins + ties/2) / n, a tie (d = 0 exactly, as when neither overshoots) counting as half "
        "a win; the wins / ties / losses follow. *sign-test p*: exact two-sided binomial sign test with the ties "
        "dropped, not adjusted for the number of comparisons in the table. A case with an error or without a "
        "finite value on either side is left out of that pair and counted under *dropped*. Overshoot differences "
        "are in percentage points, final-error differences in degrees.",
        "",
    ]
    by_part: dict[str | None, list[PairedStat]] = {}
    for st in comp.stats:
        by_part.setdefault(st.part, []).append(st)
    for part in [*comp.parts, None]:
        if comp.parts:
            md += [f"### Part `{part}`" if part is not None else "### All parts pooled", ""]
        md += [*_paired_rows(by_part.get(part, [])), ""]
    md.append(
        '**Certified %** is left out of these tables and of any ranking: each variant\'s "certified %" is '
        "checked against its own Lyapunov matrix P, so the shares of variants with different K and P measure "
        f"different things. They are compared only between variants with the same K and P, the ones flown with "
        f"{ref}'s gains ({ref} against {ref}+online_dK or {ref}+mean_dK)"
        + (":" if certified is not None and certified.stats else "; this sweep has no such pair.")
    )
    if certified is not None and certified.stats:
        md += [
            "",
            f"| variant (same K and P as {ref}) | part | n | certified % diff, median [95 % CI] | "
            "higher / tied / lower | sign-test p |",
            "|---|---|---:|---:|---:|---:|",
        ]
        for st in certified.stats:
            s = st.summary
            md.append(
                f"| {st.variant} | {'all' if st.part is None else st.part} | {s.n} | "
                f"{_g(100 * s.median)} pp [{_g(100 * s.ci_low)}, {_g(100 * s.ci_high)}] | "
                f"{s.losses}/{s.ties}/{s.wins} | {_g(s.sign_p, '.2g')} |"
            )
    return md


def _paired_plot(out: Path, comp: PairedComparison) -> None:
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
        label, scale, unit = _PAIRED_LABELS.get(metric, (metric, 1.0, ""))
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
                lo.append(s.ci_low * scale)
                hi.append(s.ci_high * scale)
            if ys and part is None:
                # the pooled medians in figures too: a far-off variant squashes the others onto the zero line
                for x, y in zip(med, ys):
                    ax.annotate(_g(x), (x, y), xytext=(0, 4), textcoords="offset points", ha="center", fontsize=7)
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
        f"Paired against {comp.reference}: median difference per case with its 95 % bootstrap interval "
        "(left of the dashed line: better than the reference)"
    )
    fig.tight_layout()
    fig.savefig(out / "paired.png", dpi=100)
    plt.close(fig)


def _worst_cases(spec: SweepSpec, groups: dict[str, list[dict[str, str]]]) -> list[str]:
    """The worst run per variant, with its swept inputs."""
    deg = 180.0 / math.pi
    md: list[str] = []
    inputs = ["seed", *[k for k in spec.swept_keys if k != "scenario.seed"]]
    short = [k.removeprefix("scenario.") for k in inputs]
    md += [
        "",
        "## Worst cases",
        "",
        "The run with the largest ITAE e_χ + ITAE e_γ per variant, with its swept "
        "inputs. results.csv holds all of a run's inputs: `fcbridge run --offline` with them as "
        "`--set scenario.KEY=VALUE` and the variant's `controller.gains` and `controller.compensation` "
        "flies it again.",
        "",
        "| variant | case | ITAE e_χ | ITAE e_γ | final \\|e_χ\\| / \\|e_γ\\| ° | converged | "
        + " | ".join(short)
        + " |",
        "|---|---:|---:|---:|---:|---:|" + "---:|" * len(short),
    ]
    for name, g in groups.items():
        ok = [r for r in g if not r["error"]]
        if not ok:
            continue
        w = max(ok, key=lambda r: float(r["e_chi_itae"]) + float(r["e_gamma_itae"]))
        md.append(
            f"| {name} | {w['case_index']} | {_g(float(w['e_chi_itae']))} | {_g(float(w['e_gamma_itae']))} "
            f"| {_g(float(w['e_chi_final_abs_rad']) * deg)} / {_g(float(w['e_gamma_final_abs_rad']) * deg)} "
            f"| {w['converged']} | "
            + " | ".join(w.get(k.removeprefix("scenario."), w.get(k, "")) for k in inputs)
            + " |"
        )
    return md


def write_report(
    out: Path,
    spec: SweepSpec,
    rows: list[dict[str, str]],
    outcome: SweepOutcome,
    *,
    executor: str = "local",
    workers: int = 0,
    scheduler: str | None = None,
    n_resamples: int = 2000,
) -> None:
    """boxplots.png and cdfs.png (per-variant ITAE, overshoot, peak time, final error), paired.png (each variant
    against sound_K, when it flew) and summary.md. n_resamples : bootstrap resamples per paired interval."""
    groups = _by_variant(spec, rows)
    _plots(out, groups)
    names = [v.name for v in spec.variants]
    comp = paired_against(rows, REFERENCE, variants=names, n_resamples=n_resamples, seed=spec.seed)
    same = _same_k_and_p(spec, REFERENCE)
    certified = (
        paired_against(
            rows,
            REFERENCE,
            metrics=("certified_fraction",),
            variants=[REFERENCE, *same],
            n_resamples=n_resamples,
            seed=spec.seed,
        )
        if same and comp.reference_present
        else None
    )
    plotted = comp.reference_present and bool(comp.variants)
    if plotted:
        _paired_plot(out, comp)
    md = ["# Sweep summary", "", *_describe(spec), ""]
    md += _variant_tables(spec, rows)
    md += _paired_section(comp, certified)
    md += _worst_cases(spec, groups)
    failed = [r for r in rows if r["error"]]
    md += ["", "## Failures", ""]
    if not failed:
        md.append("None: every run finished with finite metrics.")
    else:
        counts: dict[tuple[str, str], int] = {}
        for r in failed:
            counts[(r["variant"], r["error"][:120])] = counts.get((r["variant"], r["error"][:120]), 0) + 1
        md.append(f"{len(failed)} of {len(rows)} runs failed (see the `error` column of results.csv):")
        md.append("")
        for (v, e), c in sorted(counts.items(), key=lambda kv: -kv[1])[:10]:
            md.append(f"- {v} × {c}: {e}")
    where = scheduler or f"{workers} workers"
    md += [
        "",
        "## Files and timing",
        "",
        "`results.csv` (one row per run), `boxplots.png`, `cdfs.png`"
        + (", `paired.png`. " if plotted else ". ")
        + f"This invocation ran {outcome.ran} runs in {outcome.wall_s:.1f} s on the {executor} executor "
        f"({where}); {outcome.resumed} were already in results.csv.",
        "",
    ]
    (out / "summary.md").write_text("\n".join(md), encoding="utf-8")
