"""sim.sweep.stats and the paired section of the sweep report: the bootstrap interval on cases with a known answer,
the sign test against the binomial, ties, errored and missing rows, parts, determinism, summary.md and paired.png."""

import math
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from sim import sweep
from sim.sweep.stats import (
    PAIRED_METRICS,
    bootstrap_median_interval,
    paired_against,
    sign_test_p,
    summarise_differences,
)

ROOT = Path(__file__).resolve().parents[1]

SWEEP = f"""
[sweep]
base = "{(ROOT / "config" / "paper.toml").as_posix()}"
seed = 11
samples = 12
variants = ["paper_K", "sound_K", "sound_K+online_dK", "decoupled_PID"]

[set.scenario]
duration_s = 2.0
"""


def _rows(variants, n_cases, value, parts=None):
    """Synthetic results.csv rows: value(part, variant, case, metric) → float (or a str cell) for every metric."""
    rows = []
    for part in parts or [None]:
        for c in range(n_cases):
            for v in variants:
                r = {"run_index": str(len(rows)), "case_index": str(c), "variant": v, "error": ""}
                if part is not None:
                    r["part"] = part
                for m in (*sweep.METRIC_COLUMNS,):
                    x = value(part, v, c, m)
                    r[m] = x if isinstance(x, str) else repr(float(x))
                r["converged"] = "true"
                rows.append(r)
    return rows


def _cell(comp, variant, metric, part=None):
    (st,) = [s for s in comp.stats if (s.variant, s.metric, s.part) == (variant, metric, part)]
    return st


def test_sign_test_equals_the_binomial_formula_on_small_n():
    assert sign_test_p(9, 1) == pytest.approx(2 * 11 / 1024, rel=1e-15)
    assert sign_test_p(1, 9) == sign_test_p(9, 1)
    assert sign_test_p(0, 0) == 1.0 and sign_test_p(3, 3) == 1.0
    for n in range(1, 13):
        pmf = [Fraction(math.comb(n, k), 2**n) for k in range(n + 1)]
        for wins in range(n + 1):
            # the two-sided p by its other definition: the mass of every outcome no likelier than the one observed
            expected = min(Fraction(1), sum(q for q in pmf if q <= pmf[wins]))
            assert sign_test_p(wins, n - wins) == pytest.approx(float(expected), rel=1e-12), (n, wins)
    with pytest.raises(ValueError):
        sign_test_p(-1, 3)


@pytest.mark.parametrize("c", [0.37, -2.5, 0.0, 1e-9])
def test_bootstrap_interval_of_a_constant_shift_is_exactly_the_shift(c):
    s = summarise_differences(np.full(17, c), np.random.default_rng(3), n_resamples=500)
    assert (s.median, s.ci_low, s.ci_high) == (c, c, c)


def test_bootstrap_interval_covers_the_true_median_at_about_the_nominal_rate():
    # skewed differences with a known median: exponential(1) − 0.2 has median ln 2 − 0.2
    true_median = math.log(2.0) - 0.2
    covered, widths = 0, []
    for seed in range(200):
        rng = np.random.default_rng(seed)
        d = rng.exponential(1.0, size=41) - 0.2
        lo, hi = bootstrap_median_interval(d, rng, n_resamples=1000)
        covered += lo <= true_median <= hi
        widths.append(hi - lo)
    # nominal 95 %: 200 repetitions give a binomial sd of 1.5 %, and the percentile bootstrap of a median of
    # 41 points is a little off nominal either way
    assert 0.88 <= covered / 200 <= 0.99
    # and it is an interval of the right size, not a wide one that covers everything (asymptotic width ≈ 0.61)
    assert 0.3 < float(np.mean(widths)) < 1.0


def test_ties_count_half_a_win_and_are_dropped_from_the_sign_test():
    d = np.array([-1.0] * 6 + [0.0] * 3 + [2.0])
    s = summarise_differences(d, np.random.default_rng(0), n_resamples=200)
    assert (s.n, s.wins, s.ties, s.losses) == (10, 6, 3, 1)
    assert s.win_rate == pytest.approx(7.5 / 10)
    assert s.sign_p == pytest.approx(2 * (1 + 7) / 2**7)
    assert s.median == -1.0


def test_errored_and_missing_rows_are_dropped_from_the_pair_and_counted():
    rows = _rows(["sound_K", "x"], 10, lambda p, v, c, m: c + (0.5 if v == "x" else 0.0))
    by = {(r["variant"], int(r["case_index"])): r for r in rows}
    by[("x", 1)]["error"] = "RunDiverged: |e| grew past 10 rad"
    by[("sound_K", 2)]["error"] = "ConfigError: stage-1 design failed"
    by[("x", 3)]["e_chi_itae"] = ""
    by[("sound_K", 5)]["e_chi_itae"] = "nan"
    rows.remove(by[("sound_K", 4)])
    comp = paired_against(rows, "sound_K", n_resamples=300)
    assert comp.reference_present and comp.variants == ("x",) and comp.parts == ()
    chi = _cell(comp, "x", "e_chi_itae")
    assert (chi.summary.n, chi.dropped_error, chi.dropped_missing) == (5, 2, 3)
    assert (chi.summary.median, chi.summary.ci_low, chi.summary.ci_high) == (0.5, 0.5, 0.5)
    assert chi.summary.wins == 0 and chi.summary.losses == 5
    gamma = _cell(comp, "x", "e_gamma_itae")
    assert (gamma.summary.n, gamma.dropped_error, gamma.dropped_missing) == (7, 2, 1)
    assert [s.metric for s in comp.stats] == list(PAIRED_METRICS)


def test_parts_are_paired_within_and_pooled_with_a_resample_per_part():
    shift = {"a": -0.25, "b": 1.5}
    rows = _rows(
        ["sound_K", "x"],
        9,
        lambda p, v, c, m: 2.0 * c + (shift[p] if v == "x" else 0.0) + (100.0 if p == "b" else 0.0),
        parts=["a", "b"],
    )
    comp = paired_against(rows, "sound_K", metrics=("e_chi_itae",), n_resamples=400)
    assert comp.parts == ("a", "b")
    assert [s.part for s in comp.stats] == ["a", "b", None]
    for p, c in shift.items():
        s = _cell(comp, "x", "e_chi_itae", p).summary
        assert (s.n, s.median, s.ci_low, s.ci_high) == (9, c, c, c)
    pooled = _cell(comp, "x", "e_chi_itae").summary
    # 9 wins of −0.25 and 9 losses of +1.5; a resample keeps 9 of each part, so the median stays in between
    assert (pooled.n, pooled.wins, pooled.losses, pooled.sign_p) == (18, 9, 9, 1.0)
    assert -0.25 <= pooled.ci_low <= pooled.median <= pooled.ci_high <= 1.5


def test_same_rows_give_the_same_numbers_whatever_their_order():
    rng = np.random.default_rng(5)
    table = {(v, c, m): float(rng.normal()) for v in ("sound_K", "x", "y") for c in range(15) for m in PAIRED_METRICS}
    rows = _rows(["sound_K", "x", "y"], 15, lambda p, v, c, m: table.get((v, c, m), 0.0))
    a = paired_against(rows, n_resamples=500, seed=4)
    b = paired_against(list(reversed(rows)), variants=["sound_K", "x", "y"], n_resamples=500, seed=4)
    assert repr(a) == repr(b)
    # a cell's stream is named by its content: leaving out a variant does not move another's interval
    only_y = paired_against(rows, variants=["sound_K", "y"], n_resamples=500, seed=4)
    assert repr([s for s in a.stats if s.variant == "y"]) == repr(list(only_y.stats))
    # and the seed does matter
    other = paired_against(rows, n_resamples=500, seed=5)
    assert [s.summary.ci_low for s in other.stats] != [s.summary.ci_low for s in a.stats]


def test_absent_reference_gives_no_stats():
    rows = _rows(["paper_K", "x"], 3, lambda p, v, c, m: 1.0)
    comp = paired_against(rows, "sound_K")
    assert not comp.reference_present and comp.stats == ()


def _report(tmp_path, text, value, outs=("out",), part=None, plots=True):
    """write_report of synthetic rows (value(variant, case, metric)) into each of outs; the first summary.md.
    part(case) → the case's `part` cell, as a multi-part sweep's table has it; plots: write_report's."""
    path = tmp_path / "sweep.toml"
    path.write_text(text, encoding="utf-8")
    spec = sweep.load_sweep(path)
    rows = []
    for run in sweep.plan_runs(spec):
        r = {c: "" for c in sweep.table_columns(spec)}
        r.update({"run_index": str(run.run_index), "case_index": str(run.case_index), "variant": run.variant.name})
        r.update({k: str(v) for k, v in run.inputs})
        for m in sweep.METRIC_COLUMNS:
            r[m] = repr(value(run.variant.name, run.case_index, m))
        r["converged"] = "true"
        if part is not None:
            r["part"] = part(run.case_index)
        rows.append(r)
    for name in outs:
        out = tmp_path / name
        out.mkdir()
        outcome = sweep.SweepOutcome(out, len(rows), len(rows), 0, 0, 1.0)
        sweep.write_report(out, spec, rows, outcome, n_resamples=300, plots=plots)
    return tmp_path / outs[0], (tmp_path / outs[0] / "summary.md").read_text(encoding="utf-8")


def _synthetic(v, c, m):
    # sound_K+online_dK is better by 0.5 on every case; decoupled_PID worse by 1 on odd cases only
    base = 3.0 + 0.125 * c if m != "certified_fraction" else 0.75
    if v == "sound_K+online_dK":
        return base - 0.5 if m != "certified_fraction" else 0.875
    if v == "decoupled_PID":
        return base + (1.0 if c % 2 else 0.0)
    return base + (4.0 if v == "paper_K" else 0.0)


@pytest.mark.usefixtures("matplotlib_agg")
def test_write_report_writes_the_paired_section_and_plot_and_without_plots_the_same_tables(tmp_path):
    out, md = _report(tmp_path, SWEEP, _synthetic, outs=("out", "again"))
    assert (out / "paired.png").stat().st_size > 5000
    heads = [line for line in md.splitlines() if line.startswith("## ")]
    assert heads[:2] == ["## Paired against sound_K", "## Worst cases"]
    assert md.index("| variant | runs |") < md.index("## Paired against sound_K")
    assert "| sound_K+online_dK | ITAE e_χ | 12 | -0.5 [-0.5, -0.5] | 1.00 (12/0/0) | 0.00049 | 0 / 0 |" in md
    assert "| decoupled_PID | overshoot e_γ | 12 | 0.5 pp [" in md and "| 0.25 (0/6/6) | 0.031 |" in md
    assert "| paper_K | final \\|e_γ\\| | 12 | 229° [229, 229] |" in md
    assert 'each variant\'s "certified %" is checked against its own Lyapunov matrix P' in md
    # certified shares are compared only where K and P are the reference's
    assert "| sound_K+online_dK | all | 12 | 12.5 pp [12.5, 12.5] | 12/0/0 | 0.00049 |" in md
    assert "| decoupled_PID | all |" not in md and "`paired.png`" in md
    # the same rows give the same bytes
    for name in ("summary.md", "paired.png"):
        assert (tmp_path / "again" / name).read_bytes() == (out / name).read_bytes()
    # plots=False: no PNG, and every section but the file list is the plotted report's, byte for byte
    bare, bare_md = _report(tmp_path, SWEEP, _synthetic, outs=("bare",), plots=False)
    assert sorted(p.name for p in out.iterdir()) == ["boxplots.png", "cdfs.png", "paired.png", "summary.md"]
    assert sorted(p.name for p in bare.iterdir()) == ["summary.md"]
    head, files = md.split("## Files and timing")
    bare_head, bare_files = bare_md.split("## Files and timing")
    assert bare_head == head
    assert "`results.csv` (one row per run), `boxplots.png`, `cdfs.png`, `paired.png`. This invocation" in files
    assert "`results.csv` (one row per run). This invocation" in bare_files
    assert not any(f"`{png}`" in bare_md for png in ("boxplots.png", "cdfs.png", "paired.png"))


@pytest.mark.usefixtures("matplotlib_agg")
def test_report_says_so_when_the_reference_did_not_fly(tmp_path):
    text = SWEEP.replace('"sound_K", "sound_K+online_dK", ', "")
    out, md = _report(tmp_path, text, _synthetic)
    assert "The reference variant sound_K is not in this sweep" in md
    assert not (out / "paired.png").exists() and "`paired.png`" not in md


@pytest.mark.usefixtures("matplotlib_agg")
def test_report_of_a_sweep_with_parts_has_a_table_per_part_and_one_pooled(tmp_path):
    out, md = _report(tmp_path, SWEEP, _synthetic, part=lambda c: "kinematic" if c < 8 else "jsbsim_turbulent")
    section = md[md.index("## Paired against sound_K") : md.index("## Worst cases")]
    heads = [line for line in section.splitlines() if line.startswith("### ")]
    assert heads == ["### Part `kinematic`", "### Part `jsbsim_turbulent`", "### All parts pooled"]
    assert "the pooled table resamples within each part" in section
    tables = section.split("### ")[1:]
    assert "| sound_K+online_dK | ITAE e_χ | 8 | -0.5 [-0.5, -0.5] |" in tables[0]
    assert "| sound_K+online_dK | ITAE e_χ | 4 | -0.5 [-0.5, -0.5] |" in tables[1]
    assert "| sound_K+online_dK | ITAE e_χ | 12 | -0.5 [-0.5, -0.5] |" in tables[2]
    assert "| sound_K+online_dK | jsbsim_turbulent | 4 | 12.5 pp [12.5, 12.5] |" in section
    assert (out / "paired.png").stat().st_size > 5000
