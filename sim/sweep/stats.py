"""Paired statistics of a sweep: each variant against a reference on the same cases (median difference, bootstrap interval, win rate, sign test)."""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "PAIRED_METRICS",
    "DiffSummary",
    "PairedStat",
    "PairedComparison",
    "sign_test_p",
    "bootstrap_median_interval",
    "summarise_differences",
    "paired_against",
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

# bootstrap index draws are made in blocks of about this many cells, so memory stays bounded for big sweeps
_BLOCK_CELLS = 1 << 20


@dataclass(frozen=True, slots=True)
class DiffSummary:
    """What a vector of paired differences d_i = metric(variant)_i − metric(reference)_i says.

    n : pairs; median : median(d); ci_low, ci_high : percentile-bootstrap interval of the median at `level`;
    wins, ties, losses : #(d_i < 0), #(d_i = 0), #(d_i > 0); win_rate : (wins + ties/2) / n (a tie is half
    a win); sign_p : exact two-sided sign-test p-value with the ties dropped. NaN where n = 0.
    """

    n: int
    median: float
    ci_low: float
    ci_high: float
    level: float
    wins: int
    ties: int
    losses: int
    win_rate: float
    sign_p: float


@dataclass(frozen=True, slots=True)
class PairedStat:
    """One (part, variant, metric) cell. part : the sweep part, None for all parts pooled; dropped_error : cases
    with an error row on either side; dropped_missing : cases with no row or no finite value on either side."""

    part: str | None
    variant: str
    reference: str
    metric: str
    summary: DiffSummary
    dropped_error: int
    dropped_missing: int


@dataclass(frozen=True, slots=True)
class PairedComparison:
    """Every variant against the reference. reference_present : whether the reference flew in the sweep (if not,
    stats is empty); parts : the sweep's parts in table order (() when it has a single part)."""

    reference: str
    reference_present: bool
    variants: tuple[str, ...]
    parts: tuple[str, ...]
    metrics: tuple[str, ...]
    n_resamples: int
    stats: tuple[PairedStat, ...]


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


def bootstrap_median_interval(
    d: np.ndarray,
    rng: np.random.Generator,
    n_resamples: int = 2000,
    level: float = 0.95,
    strata: np.ndarray | None = None,
) -> tuple[float, float]:
    """Percentile-bootstrap interval of median(d).

    d : (n,). For b = 1..B (B = n_resamples): draw n indices with replacement (within each stratum, as many as
    the stratum has, when strata : (n,) labels is given: the parts of a sweep are fixed by design, not drawn),
    m_b = median(d[idx_b]); the interval is the (1 − level)/2 and (1 + level)/2 quantiles of m_1..m_B
    (numpy's linear interpolation). For a constant d = c every m_b is c, so the interval is exactly [c, c].
    Deterministic for a given rng state and input. (nan, nan) for n = 0.
    """
    d = np.asarray(d, dtype=float)
    if d.ndim != 1:
        raise ValueError(f"d must be a vector (n,), got shape {d.shape}")
    if n_resamples < 1:
        raise ValueError(f"n_resamples must be ≥ 1, got {n_resamples}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    n = d.size
    if n == 0:
        return (math.nan, math.nan)
    labels = np.zeros(n, dtype=int) if strata is None else np.asarray(strata)
    if labels.shape != (n,):
        raise ValueError(f"strata must have shape ({n},), got {labels.shape}")
    groups = [np.flatnonzero(labels == s) for s in dict.fromkeys(labels.tolist())]
    medians = np.empty(n_resamples)
    block = max(1, _BLOCK_CELLS // n)
    for start in range(0, n_resamples, block):
        rows = min(block, n_resamples - start)
        # idx : (rows, n), stratum by stratum so each resample keeps every stratum's size
        idx = np.concatenate([g[rng.integers(0, g.size, size=(rows, g.size))] for g in groups], axis=1)
        medians[start : start + rows] = np.median(d[idx], axis=1)
    alpha = 1.0 - level
    lo, hi = np.quantile(medians, [alpha / 2, 1.0 - alpha / 2])
    return (float(lo), float(hi))


def summarise_differences(
    d: np.ndarray,
    rng: np.random.Generator,
    n_resamples: int = 2000,
    level: float = 0.95,
    strata: np.ndarray | None = None,
) -> DiffSummary:
    """Median, bootstrap interval (bootstrap_median_interval), wins/ties/losses, win rate and sign-test p of d : (n,)."""
    d = np.asarray(d, dtype=float)
    if not np.all(np.isfinite(d)):
        raise ValueError("paired differences must be finite (drop the missing pairs first)")
    wins, ties = int(np.sum(d < 0)), int(np.sum(d == 0))
    losses = d.size - wins - ties
    lo, hi = bootstrap_median_interval(d, rng, n_resamples, level, strata)
    return DiffSummary(
        n=int(d.size),
        median=float(np.median(d)) if d.size else math.nan,
        ci_low=lo,
        ci_high=hi,
        level=level,
        wins=wins,
        ties=ties,
        losses=losses,
        win_rate=(wins + 0.5 * ties) / d.size if d.size else math.nan,
        sign_p=sign_test_p(wins, losses),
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


def _cell_rng(seed: int, part: str | None, variant: str, metric: str) -> np.random.Generator:
    # one stream per cell, named by content: a cell's interval does not depend on which other cells are computed
    tag = hashlib.sha256("\0".join(("*" if part is None else f"={part}", variant, metric)).encode()).digest()
    return np.random.default_rng(np.random.SeedSequence([seed, int.from_bytes(tag[:16], "little")]))


def _pair(
    table: Mapping[tuple[str, str, int], Mapping[str, str]],
    part: str,
    cases: Sequence[int],
    variant: str,
    reference: str,
    metric: str,
) -> tuple[np.ndarray, int, int]:
    """d : (n,) over the cases of `part` both sides flew without error and with finite values, in case order;
    the number of cases dropped for an error on either side, and for a missing row or value on either side."""
    diffs: list[float] = []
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
    return np.array(diffs, dtype=float), errored, missing


def paired_against(
    rows: Sequence[Mapping[str, str]],
    reference: str = "sound_K",
    *,
    metrics: Sequence[str] = PAIRED_METRICS,
    variants: Sequence[str] | None = None,
    n_resamples: int = 2000,
    level: float = 0.95,
    seed: int = 0,
) -> PairedComparison:
    """Every variant against `reference`, paired by (part, case_index), per part and over all parts.

    rows : results.csv rows (strings; `variant`, `case_index`, `error` and the metric columns; a `part` column
    if the sweep has parts, absent → one part). For each variant v ≠ reference, metric m and part p, over the
    cases i of p where both rows exist, neither has an error and both values are finite:
    d_i = m(v)_i − m(reference)_i, summarised by summarise_differences. The other cases are dropped and counted.
    With more than one part, a pooled cell (part None) follows the per-part cells; its bootstrap resamples
    within each part. variants : the variants and their order (default: as they first appear in rows).
    Cells come in the order variant, metric, part. Same rows and seed → the same numbers, whatever the row order.
    """
    if n_resamples < 1:
        raise ValueError(f"n_resamples must be ≥ 1, got {n_resamples}")
    table: dict[tuple[str, str, int], Mapping[str, str]] = {}
    for r in rows:
        key = (r.get("part", "") or "", r["variant"], int(r["case_index"]))
        if key in table:
            raise ValueError(f"two rows for part {key[0]!r}, variant {key[1]!r}, case {key[2]}")
        table[key] = r
    parts = tuple(dict.fromkeys(p for p, _, _ in table))
    seen = tuple(dict.fromkeys(v for _, v, _ in table))
    others = tuple(v for v in (seen if variants is None else variants) if v != reference)
    shown_parts = parts if len(parts) > 1 else ()
    if reference not in seen:
        return PairedComparison(reference, False, others, shown_parts, tuple(metrics), n_resamples, ())
    cases = {p: sorted({c for q, _, c in table if q == p}) for p in parts}
    stats: list[PairedStat] = []
    for v in others:
        for m in metrics:
            pairs = [_pair(table, p, cases[p], v, reference, m) for p in parts]
            if shown_parts:
                for p, (d, err, miss) in zip(parts, pairs):
                    s = summarise_differences(d, _cell_rng(seed, p, v, m), n_resamples, level)
                    stats.append(PairedStat(p, v, reference, m, s, err, miss))
            d_all = np.concatenate([d for d, _, _ in pairs])
            strata = np.concatenate([np.full(d.size, i) for i, (d, _, _) in enumerate(pairs)])
            s = summarise_differences(d_all, _cell_rng(seed, None, v, m), n_resamples, level, strata)
            err, miss = sum(e for _, e, _ in pairs), sum(x for _, _, x in pairs)
            stats.append(PairedStat(None, v, reference, m, s, err, miss))
    return PairedComparison(reference, True, others, shown_parts, tuple(metrics), n_resamples, tuple(stats))
