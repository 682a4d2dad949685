"""The report of a sweep: summary.md (per-variant table, paired statistics, worst cases, failures, timing) and its plots."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.sweep.columns import PAIRED_LABELS, column_floats, printed
from sim.sweep.plots import distribution_plots, paired_plot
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


# the paired section: every variant against this one
REFERENCE = "sound_K"


def _by_variant(spec: SweepSpec, rows: list[dict[str, str]]) -> dict[str, list[dict[str, str]]]:
    return {v.name: [r for r in rows if r["variant"] == v.name] for v in spec.variants}


def _q(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else math.nan


def _describe(spec: SweepSpec) -> list[str]:
    if len(spec.parts) > 1:
        return _describe_parts(spec)
    grid = "; ".join(f"{k} ∈ {{{', '.join(_cell(v) for v in vs)}}}" for k, vs in spec.grid)
    rand = "; ".join(f"{k} ~ U[{printed(lo)}, {printed(hi)}]" for k, lo, hi in spec.random)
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
        f"Converged: mean |e| over the last 2 s below {printed(spec.converged_deg)}° on both χ and γ "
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
        what += [f"{k} ~ U[{printed(lo)}, {printed(hi)}]" for k, lo, hi in part.random]
        lines.append(
            f"- `{part.name}`: plant {part.plant}, base {base}, {part.n_cases} cases "
            f"({part.n_grid} grid points × {part.samples} samples)" + (f"; {'; '.join(what)}" if what else "")
        )
    lines += [
        "",
        "Each case is flown by every variant with the same inputs and disturbance seed. "
        f"Converged: mean |e| over the last 2 s below {printed(spec.converged_deg)}° on both χ and γ "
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
        ic, ig = column_floats(g, "e_chi_itae"), column_floats(g, "e_gamma_itae")
        cert, sat = column_floats(g, "certified_fraction", 100.0), column_floats(g, "saturated_fraction", 100.0)
        fb = column_floats(g, "fallback_ticks")
        md.append(
            f"| {name} | {len(g)} | {len(g) - len(ok)} | {100 * conv / max(len(g), 1):.0f}% ({conv}/{len(g)}) | "
            f"{printed(_q(ic, 50))} [{printed(_q(ic, 90))}, {printed(_q(ic, 100))}] | "
            f"{printed(_q(ig, 50))} [{printed(_q(ig, 90))}, {printed(_q(ig, 100))}] | "
            f"{printed(_q(column_floats(g, 'e_chi_overshoot_pct'), 50))} / "
            f"{printed(_q(column_floats(g, 'e_gamma_overshoot_pct'), 50))} | "
            f"{printed(_q(column_floats(g, 'e_chi_peak_time_s'), 50))} / "
            f"{printed(_q(column_floats(g, 'e_gamma_peak_time_s'), 50))} | "
            f"{printed(_q(column_floats(g, 'e_chi_final_abs_rad', deg), 50))} / "
            f"{printed(_q(column_floats(g, 'e_gamma_final_abs_rad', deg), 50))} | "
            f"{printed(float(np.mean(cert)) if cert.size else math.nan, '.1f')} ({printed(_q(cert, 0), '.1f')}) | "
            f"{printed(float(np.mean(sat)) if sat.size else math.nan, '.1f')} | "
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
        label, scale, unit = PAIRED_LABELS.get(st.metric, (st.metric, 1.0, ""))
        s = st.summary
        md.append(
            f"| {st.variant} | {label} | {s.n} | {printed(s.median * scale)}{unit} "
            f"[{printed(s.ci_low * scale)}, {printed(s.ci_high * scale)}] | "
            f"{printed(s.win_rate, '.2f')} ({s.wins}/{s.ties}/{s.losses}) | {printed(s.sign_p, '.2g')} | "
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
                f"{printed(100 * s.median)} pp [{printed(100 * s.ci_low)}, {printed(100 * s.ci_high)}] | "
                f"{s.losses}/{s.ties}/{s.wins} | {printed(s.sign_p, '.2g')} |"
            )
    return md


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
            f"| {name} | {w['case_index']} | {printed(float(w['e_chi_itae']))} | {printed(float(w['e_gamma_itae']))} "
            f"| {printed(float(w['e_chi_final_abs_rad']) * deg)} / {printed(float(w['e_gamma_final_abs_rad']) * deg)} "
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
    plots: bool = True,
) -> None:
    """boxplots.png and cdfs.png (per-variant ITAE, overshoot, peak time, final error), paired.png (each variant
    against sound_K, when it flew) and summary.md. n_resamples : bootstrap resamples per paired interval;
    plots=False writes summary.md alone (the same tables, listing no PNG)."""
    groups = _by_variant(spec, rows)
    if plots:
        distribution_plots(out, groups)
    comp, certified = _comparisons(spec, rows, n_resamples)
    paired_png = plots and comp.reference_present and bool(comp.variants)
    if paired_png:
        paired_plot(out, comp)
    md = ["# Sweep summary", "", *_describe(spec), ""]
    md += _variant_tables(spec, rows)
    md += _paired_section(comp, certified)
    md += _worst_cases(spec, groups)
    md += _failures(rows)
    md += _files_and_timing(outcome, plots, paired_png, executor=executor, workers=workers, scheduler=scheduler)
    (out / "summary.md").write_text("\n".join(md), encoding="utf-8")


def _comparisons(
    spec: SweepSpec, rows: list[dict[str, str]], n_resamples: int
) -> tuple[PairedComparison, PairedComparison | None]:
    """Every variant paired against REFERENCE, and the certified shares of the variants with its K and P
    (None when there are none, or the reference did not fly)."""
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
    return comp, certified


def _failures(rows: list[dict[str, str]]) -> list[str]:
    """The Failures section: the ten commonest (variant, error) pairs, the error cut at 120 characters."""
    failed = [r for r in rows if r["error"]]
    md = ["", "## Failures", ""]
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
    return md


def _files_and_timing(
    outcome: SweepOutcome, plots: bool, paired_png: bool, *, executor: str, workers: int, scheduler: str | None
) -> list[str]:
    """The Files and timing section: the files written (the PNGs only when plotted) and what this invocation ran."""
    where = scheduler or f"{workers} workers"
    pngs = (", `boxplots.png`, `cdfs.png`" + (", `paired.png`" if paired_png else "")) if plots else ""
    return [
        "",
        "## Files and timing",
        "",
        "`results.csv` (one row per run)"
        + pngs
        + ". "
        + f"This invocation ran {outcome.ran} runs in {outcome.wall_s:.1f} s on the {executor} executor "
        f"({where}); {outcome.resumed} were already in results.csv.",
        "",
    ]
