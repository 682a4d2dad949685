"""The report of a sweep: summary.md (per-variant table, paired statistics, worst cases, failures, timing) and its plots."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.sweep.columns import column_floats, printed
from sim.sweep.plots import distribution_plots, paired_plot
from sim.sweep.report_paired import comparisons, paired_section
from sim.sweep.spec_types import SweepSpec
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
        cases = "its own cases" if part.owns_cases else f"the cases of `{part.cases_of}`"
        lines.append(
            f"- `{part.name}`: plant {part.plant}, base {base}, {part.n_cases} cases "
            f"({part.n_grid} grid points × {part.samples} samples, {cases})" + (f"; {'; '.join(what)}" if what else "")
        )
    lines += [
        "",
        "Each case is flown by every variant with the same inputs and disturbance seed; each study draws its "
        "cases from a seed stream of its own, except a study that flies another's cases on purpose (it says so "
        "above). "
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
        "(median) | certified % mean (min) | certified nominal % mean (min) | saturated % (mean) | fallback ticks |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, g in groups.items():
        ok = [r for r in g if not r["error"]]
        conv = sum(1 for r in ok if r["converged"] == "true")
        ic, ig = column_floats(g, "e_chi_itae"), column_floats(g, "e_gamma_itae")
        cert, sat = column_floats(g, "certified_fraction", 100.0), column_floats(g, "saturated_fraction", 100.0)
        nom = column_floats(g, "certified_nominal_fraction", 100.0)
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
            f"{printed(float(np.mean(nom)) if nom.size else math.nan, '.1f')} ({printed(_q(nom, 0), '.1f')}) | "
            f"{printed(float(np.mean(sat)) if sat.size else math.nan, '.1f')} | "
            f"{int(np.sum(fb)) if fb.size else 0} |"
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
    plots: bool = True,
) -> None:
    """boxplots.png and cdfs.png (per-variant ITAE, overshoot, peak time, final error), paired.png (each variant
    against sound_K, when it flew) and summary.md; plots=False writes summary.md alone (the same tables,
    listing no PNG)."""
    groups = _by_variant(spec, rows)
    if plots:
        distribution_plots(out, groups)
    comp, direct, certified = comparisons(spec, rows, REFERENCE)
    paired_png = plots and comp.reference_present and bool(comp.variants)
    if paired_png:
        paired_plot(out, comp)
    md = ["# Sweep summary", "", *_describe(spec), ""]
    md += _variant_tables(spec, rows)
    md += paired_section(spec, comp, direct, certified)
    md += _worst_cases(spec, groups)
    md += _failures(rows)
    md += _files_and_timing(outcome, plots, paired_png, executor=executor, workers=workers, scheduler=scheduler)
    (out / "summary.md").write_text("\n".join(md), encoding="utf-8")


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
