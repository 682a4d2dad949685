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
    cases_needed,
    holm,
    median_interval,
    paired_against,
    sign_test_p,
    summarise_differences,
    with_holm,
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


def test_sign_test_equals_scipys_binomtest():
    scipy_stats = pytest.importorskip("scipy.stats")
    for n in (1, 5, 8, 13, 30, 57):
        for wins in range(0, n + 1, max(1, n // 7)):
            expected = scipy_stats.binomtest(wins, n, 0.5, alternative="two-sided").pvalue
            assert sign_test_p(wins, n - wins) == pytest.approx(expected, rel=1e-9), (n, wins)


def test_median_interval_is_the_order_statistics_the_binomial_picks_by_hand():
    d = np.array([5.0, -1.0, 3.0, 0.5, 2.0, 4.0])  # sorted: -1, 0.5, 2, 3, 4, 5
    # n = 6: P(B ≤ 0) = 1/64, 2/64 ≤ 0.05 < 2·7/64, so k = 1: [d_(1), d_(6)], coverage 1 − 2/64
    assert median_interval(d) == (-1.0, 5.0, 1 - 2 / 64)
    # n = 10: P(B ≤ 1) = 11/1024 (2·11/1024 ≈ 0.021 ≤ 0.05), P(B ≤ 2) = 56/1024 (0.109): k = 2
    lo, hi, cov = median_interval(np.arange(10.0))
    assert (lo, hi) == (1.0, 8.0) and cov == pytest.approx(1 - 22 / 1024, rel=1e-15)
    # n ≤ 5 has no order-statistic interval at 95 % (2/32 > 0.05): unbounded, said so by its coverage
    assert median_interval(np.arange(5.0)) == (-math.inf, math.inf, 1.0)
    assert median_interval(np.arange(5.0), level=0.9) == (0.0, 4.0, 1 - 2 / 32)
    assert all(math.isnan(x) for x in median_interval(np.zeros(0)))
    with pytest.raises(ValueError):
        median_interval(np.arange(4.0), level=1.0)


def test_median_interval_agrees_with_scipys_binomial_quantiles_and_covers_at_least_nominally():
    scipy_stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(1)
    for n in (6, 11, 30, 31, 64, 200):
        d = rng.normal(size=n)
        lo, hi, cov = median_interval(d)
        # k − 1 is the largest j with P(B ≤ j) ≤ α/2, i.e. scipy's ppf(α/2) minus one when the cdf overshoots
        k = int(scipy_stats.binom.ppf(0.025, n, 0.5))
        k = (
            k
            if scipy_stats.binom.cdf(k - 1, n, 0.5) <= 0.025 + 1e-15 and scipy_stats.binom.cdf(k, n, 0.5) > 0.025
            else k + 1
        )
        srt = np.sort(d)
        assert (lo, hi) == (srt[k - 1], srt[n - k]), n
        assert cov == pytest.approx(1 - 2 * scipy_stats.binom.cdf(k - 1, n, 0.5), rel=1e-12) and cov >= 0.95
    # and it does cover: skewed differences with a known median ln 2 − 0.2, 300 repetitions
    true_median = math.log(2.0) - 0.2
    covered = sum(
        lo <= true_median <= hi
        for lo, hi, _ in (median_interval(np.random.default_rng(s).exponential(1.0, 31) - 0.2) for s in range(300))
    )
    assert covered / 300 >= 0.93  # exact coverage at n = 31 is 0.971; 300 draws have a binomial sd of 1 %


def test_holm_equals_the_step_down_rule_by_hand_and_is_monotone():
    p = [0.01, 0.04, 0.03, 0.005, math.nan]
    # sorted 0.005, 0.01, 0.03, 0.04 with m = 4: 4·0.005, 3·0.01, 2·0.03, 1·0.04 → running max 0.02, 0.03, 0.06, 0.06
    got = holm(p)
    assert got[:4] == pytest.approx([0.03, 0.06, 0.06, 0.02], rel=1e-12) and math.isnan(got[4])
    rng = np.random.default_rng(2)
    for _ in range(50):
        q = list(rng.uniform(0, 1, size=int(rng.integers(1, 20))))
        adj = holm(q)
        m = len(q)
        for i, x in enumerate(q):  # p̃_i = max over p_j ≤ p_i of min(1, (m − rank_j) p_j), by brute force
            order = sorted(range(m), key=lambda j: (q[j], j))
            r = order.index(i)
            assert adj[i] == pytest.approx(max(min(1.0, (m - t) * q[order[t]]) for t in range(r + 1)), rel=1e-12)
            assert x <= adj[i] <= 1.0


def test_the_power_note_shrinks_with_the_difference_squared_and_has_the_sign_tests_floor():
    d = np.random.default_rng(3).normal(0.0, 2.0, size=40)
    n1, n2 = cases_needed(d, 1.0), cases_needed(d, 2.0)
    assert n1 == pytest.approx(4 * n2, rel=0.1)
    assert cases_needed(np.zeros(10), 1.0) == 6.0  # no spread: the smallest n whose exact interval is bounded
    assert math.isnan(cases_needed(d, 0.0))


@pytest.mark.parametrize("c", [0.37, -2.5, 0.0, 1e-9])
def test_the_interval_of_a_constant_shift_is_exactly_the_shift(c):
    s = summarise_differences(np.full(17, c), np.full(17, 4.0))
    assert (s.median, s.ci_low, s.ci_high) == (c, c, c)
    assert s.median_pct == pytest.approx(100 * c / 4.0)


def test_ties_count_half_a_win_and_are_dropped_from_the_sign_test():
    d = np.array([-1.0] * 6 + [0.0] * 3 + [2.0])
    s = summarise_differences(d)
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
    comp = paired_against(rows, "sound_K")
    assert comp.reference_present and comp.variants == ("x",) and comp.parts == ()
    chi = _cell(comp, "x", "e_chi_itae")
    assert (chi.summary.n, chi.dropped_error, chi.dropped_missing) == (5, 2, 3)
    # five pairs: no order-statistic interval reaches 95 %, so it is unbounded (and says so)
    assert (chi.summary.median, chi.summary.ci_low, chi.summary.ci_high) == (0.5, -math.inf, math.inf)
    assert chi.summary.wins == 0 and chi.summary.losses == 5
    gamma = _cell(comp, "x", "e_gamma_itae")
    assert (gamma.summary.n, gamma.dropped_error, gamma.dropped_missing) == (7, 2, 1)
    assert [s.metric for s in comp.stats] == list(PAIRED_METRICS)


def test_parts_are_paired_within_and_pooled_only_over_the_distinct_parts():
    shift = {"a": -0.25, "b": 1.5, "a_again": -0.25}
    rows = _rows(
        ["sound_K", "x"],
        9,
        lambda p, v, c, m: 2.0 * c + (shift[p] if v == "x" else 0.0) + (100.0 if p == "b" else 0.0),
        parts=["a", "b", "a_again"],
    )
    comp = paired_against(rows, "sound_K", metrics=("e_chi_itae",), pooled=["a", "b"])
    assert comp.parts == ("a", "b", "a_again") and comp.pooled == ("a", "b")
    assert [s.part for s in comp.stats] == ["a", "b", "a_again", None]
    for p, c in shift.items():
        s = _cell(comp, "x", "e_chi_itae", p).summary
        assert (s.n, s.median, s.ci_low, s.ci_high) == (9, c, c, c)
    pooled = _cell(comp, "x", "e_chi_itae").summary
    # 9 wins of −0.25 and 9 losses of +1.5: the part that repeats a's cases is not counted twice
    assert (pooled.n, pooled.wins, pooled.losses, pooled.sign_p) == (18, 9, 9, 1.0)
    assert (pooled.ci_low, pooled.ci_high) == (-0.25, 1.5)


def test_holm_over_a_family_of_comparisons_is_one_family():
    rows = _rows(["sound_K", "x", "y"], 12, lambda p, v, c, m: c + {"sound_K": 0.0, "x": -1.0, "y": 0.5}[v])
    comp = paired_against(rows, "sound_K", metrics=("e_chi_itae", "e_gamma_itae"))
    (adjusted,) = with_holm([comp])
    raw = [s.summary.sign_p for s in comp.stats]
    assert [s.summary.holm_p for s in adjusted.stats] == pytest.approx(holm(raw))
    assert all(s.summary.holm_p >= s.summary.sign_p for s in adjusted.stats)


def test_same_rows_give_the_same_numbers_whatever_their_order():
    rng = np.random.default_rng(5)
    table = {(v, c, m): float(rng.normal()) for v in ("sound_K", "x", "y") for c in range(15) for m in PAIRED_METRICS}
    rows = _rows(["sound_K", "x", "y"], 15, lambda p, v, c, m: table.get((v, c, m), 0.0))
    a = paired_against(rows)
    b = paired_against(list(reversed(rows)), variants=["sound_K", "x", "y"])
    assert repr(a) == repr(b)
    only_y = paired_against(rows, variants=["sound_K", "y"])
    assert repr([s for s in a.stats if s.variant == "y"]) == repr(list(only_y.stats))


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
        sweep.write_report(out, spec, rows, outcome, plots=plots)
    return tmp_path / outs[0], (tmp_path / outs[0] / "summary.md").read_text(encoding="utf-8")


def _synthetic(v, c, m):
    # sound_K+online_dK is better by 0.5 on every case; decoupled_PID worse by 1 on odd cases only
    share = m in ("certified_fraction", "certified_nominal_fraction")
    base = 3.0 + 0.125 * c if not share else (0.75 if m == "certified_fraction" else 0.5)
    if v == "sound_K+online_dK":
        return base - 0.5 if not share else base + 0.125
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
    # n = 12: k = 3 (2·P(B ≤ 2) = 158/4096 ≤ 0.05), coverage 1 − 158/4096; the reference's median is 3.6875
    assert "| sound_K+online_dK | ITAE e_χ | 12 | -0.5 [-0.5, -0.5] (0.961) | -13.6 % [-13.6, -13.6] | " in md
    assert "| 1.00 (12/0/0) | 0.00049 | " in md and "ITAE sum" in md
    assert "| decoupled_PID | overshoot e_γ | 12 | 0.5 pp [" in md and "| 0.25 (0/6/6) | 0.031 |" in md
    assert "| paper_K | final \\|e_γ\\| | 12 | 229° [229, 229] (0.961) |" in md
    assert 'each variant\'s "certified %" is checked against its own Lyapunov matrix P' in md
    assert "Holm's correction over the family of all" in md
    # certified shares are compared only where K and P are the reference's
    assert "| sound_K+online_dK | pooled | under d̄ | 12 | 12.5 pp [12.5, 12.5] | 12/0/0 | 0.00049 | " in md
    assert "| sound_K+online_dK | pooled | nominal (d = 0) | 12 | 12.5 pp [12.5, 12.5] | 12/0/0 | 0.00049 | " in md
    # the per-variant table shows both shares: nominal 50 % for sound_K, 62.5 % with online ΔK
    assert "| certified % mean (min) | certified nominal % mean (min) |" in md and "| 75.0 (75.0) | 50.0 (50.0) |" in md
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
    assert heads == [
        "### Part `kinematic`",
        "### Part `jsbsim_turbulent`",
        "### Pooled over distinct cases (`kinematic`, `jsbsim_turbulent`)",
    ]
    tables = section.split("### ")[1:]
    assert "| sound_K+online_dK | ITAE e_χ | 8 | -0.5 [-0.5, -0.5] (0.992) |" in tables[0]
    assert "| sound_K+online_dK | ITAE e_χ | 4 | -0.5 [unbounded] (1.000) |" in tables[1]
    assert "| sound_K+online_dK | ITAE e_χ | 12 | -0.5 [-0.5, -0.5] (0.961) |" in tables[2]
    assert "| sound_K+online_dK | jsbsim_turbulent | under d̄ | 4 | 12.5 pp [unbounded] |" in section
    assert (out / "paired.png").stat().st_size > 5000
