"""Paired statistics of a sweep: a variant against a reference on the same cases (median difference with an exact
distribution-free interval, win rate, exact sign test, Holm's correction over a family, effect in % and a power note)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction
from statistics import NormalDist

import numpy as np

__all__ = [
    "PAIRED_METRICS",
    "RESOLVE_FRACTION",
    "DiffSummary",
    "PairedStat",
    "PairedComparison",
    "sign_test_p",
    "median_interval",
    "holm",
    "cases_needed",
    "summarise_differences",
    "paired_against",
    "paired_pairs",
    "with_holm",
]

# lower is better for every one of them, so d < 0 is a win for the variant
PAIRED_METRICS = (
    "e_chi_itae",
    "e_gamma_itae",
    "e_chi_overshoot_pct",
    "e_gamma_overshoot_pct",
    "e_chi_final_abs_rad",
    "e_gamma_final_abs_rad",
)

# the power note: how many cases the observed spread needs to resolve a difference of this fraction of the
# reference's median
RESOLVE_FRACTION = 0.10
_POWER = 0.80


@dataclass(frozen=True, slots=True)
class DiffSummary:
    """What a vector of paired differences d_i = metric(variant)_i − metric(reference)_i says.

    n : pairs; median : median(d); ci_low, ci_high : the exact distribution-free interval of the median
    (median_interval) at `level`, coverage : its exact coverage (≥ level; ±inf ends when n is too small for
    any order-statistic interval); ref_median : the median of the reference's values over the same pairs (the
    effect in % is 100 · median / |ref_median|); wins, ties, losses : #(d_i < 0), #(d_i = 0), #(d_i > 0);
    win_rate : (wins + ties/2) / n; sign_p : exact two-sided sign test, ties dropped; holm_p : sign_p after
    Holm's correction over the family it was reported in (with_holm; NaN until then); n_needed : cases_needed
    for RESOLVE_FRACTION · |ref_median|. NaN where n = 0.
    """

    n: int
    median: float
    ci_low: float
    ci_high: float
    level: float
    coverage: float
    ref_median: float
    wins: int
    ties: int
    losses: int
    win_rate: float
    sign_p: float
    holm_p: float
    n_needed: float

    @property
    def median_pct(self) -> float:
        """100 · median / |ref_median| (NaN for a zero or missing reference median)."""
        return _pct(self.median, self.ref_median)

    @property
    def ci_pct(self) -> tuple[float, float]:
        return _pct(self.ci_low, self.ref_median), _pct(self.ci_high, self.ref_median)


def _pct(x: float, ref: float) -> float:
    if not math.isfinite(ref) or ref == 0.0 or math.isnan(x):
        return math.nan
    return 100.0 * x / abs(ref)


@dataclass(frozen=True, slots=True)
class PairedStat:
    """One (part, variant, reference, metric) cell. part : the sweep part, None for the pooled cell (over the
    parts in PairedComparison.pooled); dropped_error : cases with an error row on either side;
    dropped_missing : cases with no row or no finite value on either side."""

    part: str | None
    variant: str
    reference: str
    metric: str
    summary: DiffSummary
    dropped_error: int
    dropped_missing: int


@dataclass(frozen=True, slots=True)
class PairedComparison:
    """Variants against references. reference : the common reference (or a label for mixed pairs);
    reference_present : whether it flew (if not, stats is empty); parts : the sweep's parts in table order
    (() when it has a single part); pooled : the parts whose cases the pooled cells hold (distinct cases)."""

    reference: str
    reference_present: bool
    variants: tuple[str, ...]
    parts: tuple[str, ...]
    metrics: tuple[str, ...]
    stats: tuple[PairedStat, ...]
    pooled: tuple[str, ...] = ()


def sign_test_p(wins: int, losses: int) -> float:
    """Exact two-sided sign-test p-value for `wins` negative and `losses` positive differences (ties dropped).

    Under H0 (median difference 0) the number of wins of n = wins + losses non-tied pairs is K ~ Bin(n, 1/2), so

        p = min(1, 2 · Σ_{k=0}^{min(wins, losses)} C(n, k) / 2ⁿ)

    (the binomial is symmetric, so doubling the smaller tail equals summing every outcome no likelier than the
    observed one). p = 1 for n = 0. Exact in integers, one rounding at the end.
    """
    if wins < 0 or losses < 0:
        raise ValueError(f"wins and losses must be ≥ 0, got {wins}, {losses}")
    n = wins + losses
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, k) for k in range(min(wins, losses) + 1))
    return min(1.0, 2 * tail / 2**n)


def median_interval(d: np.ndarray, level: float = 0.95) -> tuple[float, float, float]:
    """The exact distribution-free interval of the median of d : (n,), from its order statistics.

    With d_(1) ≤ … ≤ d_(n) and B ~ Bin(n, 1/2), P(d_(k) ≤ m ≤ d_(n+1−k)) = 1 − 2·P(B ≤ k − 1) for the true
    median m of any continuous distribution; k is the largest with 2·P(B ≤ k − 1) ≤ 1 − level. Returns
    (d_(k), d_(n+1−k), coverage = 1 − 2·P(B ≤ k − 1)), the coverage computed in integers. When even k = 1
    covers less than `level` (n ≤ 5 at 95 %) the interval is (−inf, inf) with coverage 1; (nan, nan, nan) for n = 0.
    """
    d = np.sort(np.asarray(d, dtype=float))
    if d.ndim != 1:
        raise ValueError(f"d must be a vector (n,), got shape {d.shape}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    n = d.size
    if n == 0:
        return (math.nan, math.nan, math.nan)
    # 2·Σ_{j<k} C(n, j) ≤ (1 − level)·2ⁿ, compared exactly (level as the binary fraction it is)
    alpha = (1 - Fraction(level)) * 2**n
    k, tail = 0, 0
    while k < (n + 1) // 2 and 2 * (tail + math.comb(n, k)) <= alpha:
        tail += math.comb(n, k)
        k += 1
    if k == 0:
        return (-math.inf, math.inf, 1.0)
    return (float(d[k - 1]), float(d[n - k]), float(1 - Fraction(2 * tail, 2**n)))


def holm(p: Sequence[float]) -> list[float]:
    """Holm's step-down adjustment of a family of m p-values, in the input order.

    With p_(1) ≤ … ≤ p_(m): p̃_(i) = max_{j ≤ i} min(1, (m − j + 1)·p_(j)). Rejecting p̃ ≤ α controls the
    family-wise error rate at α under any dependence. NaN entries are left out of the family and stay NaN.
    """
    idx = [i for i, x in enumerate(p) if not math.isnan(x)]
    m = len(idx)
    out = [math.nan] * len(p)
    running = 0.0
    for rank, i in enumerate(sorted(idx, key=lambda i: (p[i], i))):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out


def cases_needed(d: np.ndarray, delta: float, level: float = 0.95, power: float = _POWER) -> float:
    """The cases a paired median comparison needs to resolve a shift `delta` at the spread d : (n,) shows.

    A normal approximation of the sample median with a robust spread: σ̂ = 1.4826·MAD(d), se(median) ≈
    1.2533·σ̂/√n, so n ≥ ((z_{1−(1−level)/2} + z_power) · 1.2533·σ̂ / |delta|)², and never below the smallest n
    whose exact interval is bounded at `level` (6 at 95 %). NaN for delta = 0 or non-finite, or n < 2.
    """
    d = np.asarray(d, dtype=float)
    if d.size < 2 or not math.isfinite(delta) or delta == 0.0:
        return math.nan
    sigma = 1.4826 * float(np.median(np.abs(d - np.median(d))))
    z = NormalDist().inv_cdf(1.0 - (1.0 - level) / 2) + NormalDist().inv_cdf(power)
    n_min = next(n for n in range(1, 64) if 2 / 2**n <= 1.0 - level)
    return float(max(n_min, math.ceil((z * 1.2533 * sigma / abs(delta)) ** 2)))


def summarise_differences(d: np.ndarray, ref: np.ndarray | None = None, level: float = 0.95) -> DiffSummary:
    """Median, exact interval (median_interval), wins/ties/losses, win rate, sign-test p and power note of d : (n,);
    ref : (n,) the reference's values on the same pairs (for the effect in % and the power note)."""
    d = np.asarray(d, dtype=float)
    if not np.all(np.isfinite(d)):
        raise ValueError("paired differences must be finite (drop the missing pairs first)")
    ref_a = np.asarray(ref if ref is not None else [], dtype=float)
    if ref is not None and ref_a.shape != d.shape:
        raise ValueError(f"ref must have the shape of d {d.shape}, got {ref_a.shape}")
    wins, ties = int(np.sum(d < 0)), int(np.sum(d == 0))
    losses = d.size - wins - ties
    lo, hi, cov = median_interval(d, level)
    ref_med = float(np.median(ref_a)) if ref_a.size else math.nan
    return DiffSummary(
        n=int(d.size),
        median=float(np.median(d)) if d.size else math.nan,
        ci_low=lo,
        ci_high=hi,
        level=level,
        coverage=cov,
        ref_median=ref_med,
        wins=wins,
        ties=ties,
        losses=losses,
        win_rate=(wins + 0.5 * ties) / d.size if d.size else math.nan,
        sign_p=sign_test_p(wins, losses),
        holm_p=math.nan,
        n_needed=cases_needed(d, RESOLVE_FRACTION * abs(ref_med), level) if math.isfinite(ref_med) else math.nan,
    )


def _value(row: Mapping[str, str], metric: str) -> float | None:
    cell = row.get(metric, "")
    if cell == "" or cell is None:
        return None
    try:
        v = float(cell)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


_Table = Mapping[tuple[str, str, int], Mapping[str, str]]


def _pair(
    table: _Table, part: str, cases: Sequence[int], variant: str, reference: str, metric: str
) -> tuple[np.ndarray, np.ndarray, int, int]:
    """(d, reference values) : (n,) over the cases of `part` both sides flew without error and with finite
    values, in case order; the cases dropped for an error on either side, and for a missing row or value."""
    diffs: list[float] = []
    refs: list[float] = []
    errored = missing = 0
    for c in cases:
        a, b = table.get((part, variant, c)), table.get((part, reference, c))
        if a is None and b is None:
            continue  # neither side flew this case (another variant's row): nothing to pair or drop
        if a is None or b is None:
            missing += 1
        elif a.get("error") or b.get("error"):
            errored += 1
        else:
            x, y = _value(a, metric), _value(b, metric)
            if x is None or y is None:
                missing += 1
            else:
                diffs.append(x - y)
                refs.append(y)
    return np.array(diffs, dtype=float), np.array(refs, dtype=float), errored, missing


def _table(rows: Sequence[Mapping[str, str]]) -> dict[tuple[str, str, int], Mapping[str, str]]:
    table: dict[tuple[str, str, int], Mapping[str, str]] = {}
    for r in rows:
        key = (r.get("part", "") or "", r["variant"], int(r["case_index"]))
        if key in table:
            raise ValueError(f"two rows for part {key[0]!r}, variant {key[1]!r}, case {key[2]}")
        table[key] = r
    return table


def paired_pairs(
    rows: Sequence[Mapping[str, str]],
    pairs: Sequence[tuple[str, str]],
    *,
    metrics: Sequence[str] = PAIRED_METRICS,
    level: float = 0.95,
    pooled: Sequence[str] | None = None,
) -> tuple[tuple[str, ...], tuple[str, ...], tuple[PairedStat, ...]]:
    """(parts shown, parts pooled, cells) of each (variant, reference) pair, paired by (part, case_index).

    rows : results.csv rows (strings; `variant`, `case_index`, `error` and the metric columns; a `part` column
    if the sweep has parts). For each pair, metric m and part p, over the cases of p where both rows exist,
    neither has an error and both values are finite: d_i = m(variant)_i − m(reference)_i, summarised by
    summarise_differences; the other cases are dropped and counted. With more than one part, a pooled cell
    (part None) follows the per-part cells, over the parts in `pooled` only (default all): parts that fly the
    same cases must not be pooled as if independent. A pair whose side is absent from rows gives no cells.
    Cells come in the order pair, metric, part. Same rows → the same numbers, whatever the row order.
    """
    table = _table(rows)
    parts = tuple(dict.fromkeys(p for p, _, _ in table))
    seen = {v for _, v, _ in table}
    shown = parts if len(parts) > 1 else ()
    pool = tuple(parts if pooled is None else [p for p in parts if p in pooled])
    cases = {p: sorted({c for q, _, c in table if q == p}) for p in parts}
    stats: list[PairedStat] = []
    for v, ref in pairs:
        if v not in seen or ref not in seen:
            continue
        for m in metrics:
            paired = {p: _pair(table, p, cases[p], v, ref, m) for p in parts}
            for p in shown:
                d, y, err, miss = paired[p]
                stats.append(PairedStat(p, v, ref, m, summarise_differences(d, y, level), err, miss))
            d_all = np.concatenate([paired[p][0] for p in pool]) if pool else np.zeros(0)
            y_all = np.concatenate([paired[p][1] for p in pool]) if pool else np.zeros(0)
            err, miss = sum(paired[p][2] for p in pool), sum(paired[p][3] for p in pool)
            stats.append(PairedStat(None, v, ref, m, summarise_differences(d_all, y_all, level), err, miss))
    return shown, (pool if shown else ()), tuple(stats)


def paired_against(
    rows: Sequence[Mapping[str, str]],
    reference: str = "sound_K",
    *,
    metrics: Sequence[str] = PAIRED_METRICS,
    variants: Sequence[str] | None = None,
    level: float = 0.95,
    pooled: Sequence[str] | None = None,
) -> PairedComparison:
    """Every variant against `reference` (paired_pairs over (v, reference) for each v ≠ reference);
    variants : the variants and their order (default: as they first appear in rows)."""
    seen = tuple(dict.fromkeys(r["variant"] for r in rows))
    others = tuple(v for v in (seen if variants is None else variants) if v != reference)
    if reference not in seen:
        parts = tuple(dict.fromkeys(r.get("part", "") or "" for r in rows))
        return PairedComparison(reference, False, others, parts if len(parts) > 1 else (), tuple(metrics), ())
    shown, pool, stats = paired_pairs(
        rows, [(v, reference) for v in others], metrics=metrics, level=level, pooled=pooled
    )
    return PairedComparison(reference, True, others, shown, tuple(metrics), stats, pool)


def with_holm(comparisons: Sequence[PairedComparison]) -> list[PairedComparison]:
    """The comparisons with holm_p set: Holm's correction (holm) over every sign test of all of them, one family."""
    flat = [st for c in comparisons for st in c.stats]
    adjusted = iter(holm([st.summary.sign_p if st.summary.n else math.nan for st in flat]))
    out = []
    for c in comparisons:
        stats = tuple(
            dataclasses.replace(st, summary=dataclasses.replace(st.summary, holm_p=next(adjusted))) for st in c.stats
        )
        out.append(dataclasses.replace(c, stats=stats))
    return out
