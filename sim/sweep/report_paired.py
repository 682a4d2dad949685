"""The paired sections of summary.md: every variant against the reference, each online ΔK against the time-means
held fixed (its own first), the certified shares of the variants with the reference's K and P; one Holm family."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from sim.sweep.columns import PAIRED_LABELS, printed
from sim.sweep.spec_types import SweepSpec
from sim.sweep.stats import (
    PAIRED_METRICS,
    RESOLVE_FRACTION,
    PairedComparison,
    PairedStat,
    paired_against,
    paired_pairs,
    with_holm,
)

__all__ = ["ITAE_SUM", "comparisons", "direct_pairs", "paired_section", "with_itae_sum"]

# ITAE(e_χ) + ITAE(e_γ): the one number the direct comparisons are about, computed from the two columns
ITAE_SUM = "e_itae_sum"
_METRICS = (*PAIRED_METRICS, ITAE_SUM)
# the certified shares compared between variants with the same K and P: under the disturbance bound d̄ (ISS test
# included), and nominal (d = 0), which is the informative one where the ISS level exceeds c
_CERTIFIED = ("certified_fraction", "certified_nominal_fraction")
_SHARE = {"certified_fraction": "under d̄", "certified_nominal_fraction": "nominal (d = 0)"}


def with_itae_sum(rows: Sequence[Mapping[str, str]]) -> list[dict[str, str]]:
    """The rows with ITAE_SUM = e_chi_itae + e_gamma_itae ("" where either is missing)."""
    out = []
    for r in rows:
        try:
            total = repr(float(r["e_chi_itae"]) + float(r["e_gamma_itae"]))
        except (KeyError, ValueError):
            total = ""
        out.append({**r, ITAE_SUM: total})
    return out


def direct_pairs(spec: SweepSpec) -> list[tuple[str, str]]:
    """(online variant, time-mean variant) pairs: each mean ΔK held fixed against the online ΔK it is the
    time-mean of (Variant.mean_of), then every other online source against it."""
    names = [v.name for v in spec.variants]
    means = [v for v in spec.variants if v.mean_of is not None and v.mean_of in names]
    onlines = list(dict.fromkeys(v.mean_of for v in means if v.mean_of is not None))
    pairs = [(m.mean_of, m.name) for m in means if m.mean_of is not None]
    pairs += [(o, m.name) for o in onlines for m in means if (o, m.name) not in pairs]
    return pairs


def comparisons(
    spec: SweepSpec, rows: Sequence[Mapping[str, str]], reference: str
) -> tuple[PairedComparison, PairedComparison, PairedComparison | None]:
    """(every variant against `reference`, the direct online-vs-time-mean pairs, the certified shares of the
    variants with the reference's K and P or None), with Holm's correction over all their sign tests together.
    Pooled cells hold only the parts that draw their own cases (SweepSpec.distinct_parts)."""
    rows = with_itae_sum(rows)
    names = [v.name for v in spec.variants]
    pool = spec.distinct_parts if spec.multipart else None
    comp = paired_against(rows, reference, metrics=_METRICS, variants=names, pooled=pool)
    pairs = direct_pairs(spec)
    shown, pooled, stats = paired_pairs(rows, pairs, metrics=(ITAE_SUM, *PAIRED_METRICS), pooled=pool)
    label = "its time-mean"
    direct = PairedComparison(label, bool(stats), tuple(v for v, _ in pairs), shown, _METRICS, stats, pooled)
    same = _same_k_and_p(spec, reference)
    certified = (
        paired_against(rows, reference, metrics=_CERTIFIED, variants=[reference, *same], pooled=pool)
        if same and comp.reference_present
        else None
    )
    adjusted = with_holm([c for c in (comp, direct, certified) if c is not None])
    return adjusted[0], adjusted[1], (adjusted[2] if certified is not None else None)


def _same_k_and_p(spec: SweepSpec, reference: str) -> list[str]:
    """The variants flown with the reference's K (hence its stage-1 P): their certified shares are comparable."""
    ref = next((v for v in spec.variants if v.name == reference), None)
    if ref is None:
        return []
    return [v.name for v in spec.variants if v.name != reference and v.gains == ref.gains]


def _interval(lo: float, hi: float, scale: float = 1.0) -> str:
    if math.isinf(lo) or math.isinf(hi):
        return "[unbounded]"
    return f"[{printed(lo * scale)}, {printed(hi * scale)}]"


def _rows(stats: Sequence[PairedStat], with_reference: bool = False) -> list[str]:
    head = "| variant | " + ("against | " if with_reference else "")
    md = [
        head + "metric | n | median diff [95 % CI] (coverage) | in % of the reference's median [CI] | "
        "win rate (W/T/L) | sign-test p | Holm p | n for ±10 % | dropped (error / missing) |",
        "|---|" + ("---|" if with_reference else "") + "---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for st in stats:
        label, scale, unit = PAIRED_LABELS.get(st.metric, (st.metric, 1.0, ""))
        s = st.summary
        lo, hi = s.ci_pct
        md.append(
            f"| {st.variant} | " + (f"{st.reference} | " if with_reference else "") + f"{label} | {s.n} | "
            f"{printed(s.median * scale)}{unit} {_interval(s.ci_low, s.ci_high, scale)} ({printed(s.coverage, '.3f')}) | "
            f"{printed(s.median_pct, '+.1f')} % {_interval(lo, hi)} | "
            f"{printed(s.win_rate, '.2f')} ({s.wins}/{s.ties}/{s.losses}) | {printed(s.sign_p, '.2g')} | "
            f"{printed(s.holm_p, '.2g')} | {printed(s.n_needed, '.0f')} | {st.dropped_error} / {st.dropped_missing} |"
        )
    return md


def _by_part(comp: PairedComparison, with_reference: bool = False) -> list[str]:
    by: dict[str | None, list[PairedStat]] = {}
    for st in comp.stats:
        by.setdefault(st.part, []).append(st)
    md: list[str] = []
    for part in [*comp.parts, None]:
        if comp.parts:
            pooled = ", ".join(f"`{p}`" for p in comp.pooled)
            md += [f"### Part `{part}`" if part is not None else f"### Pooled over distinct cases ({pooled})", ""]
        md += [*_rows(by.get(part, []), with_reference), ""]
    return md


def _method(spec: SweepSpec, ref: str, family: int) -> str:
    shared = [p for p in spec.parts if not p.owns_cases]
    return (
        f"d = metric(variant) − metric(reference) case by case on the same cases (same inputs and disturbance "
        "seed); lower is better for every metric here, so d < 0 is a win. *median diff*: the median of d with its "
        "exact distribution-free 95 % interval (the order statistics d_(k), d_(n+1−k), k from Bin(n, 1/2)); "
        "*coverage* is that interval's exact coverage (≥ 0.95; unbounded when n ≤ 5). *in %*: the same, in % of "
        "the reference's median over the paired cases. *win rate*: (wins + ties/2) / n. *sign-test p*: exact "
        "two-sided binomial sign test, ties dropped. *Holm p*: the sign-test p after Holm's correction over the "
        f"family of all {family} sign tests in this summary (the paired tables against {ref}, the online-vs-"
        "time-mean tables and the certified-share table, per part and pooled): the family-wise error rate stays "
        "at 5 % for Holm p ≤ 0.05. *n for ±10 %*: the cases the observed spread needs to resolve a difference of "
        f"{100 * RESOLVE_FRACTION:.0f} % of the reference's median at 80 % power (normal approximation of the "
        "median, σ̂ = 1.4826·MAD(d)). Overshoot differences are in percentage points, final-error differences in "
        "degrees; ITAE sum is ITAE e_χ + ITAE e_γ. A case with an error or without a finite value on either side "
        "is left out of that pair and counted under *dropped*."
        + (
            " Pooled tables hold each case once: "
            + "; ".join(f"`{p.name}` flies the cases of `{p.cases_of}`" for p in shared)
            + ", so it is left out of the pooled rows (its cases are not independent of those)."
            if shared
            else ""
        )
    )


def paired_section(
    spec: SweepSpec, comp: PairedComparison, direct: PairedComparison, certified: PairedComparison | None
) -> list[str]:
    """The "Paired against REF" section, "Online ΔK against its time-mean held fixed", and the certified shares."""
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
    family = sum(1 for c in (comp, direct, certified) if c is not None for st in c.stats if st.summary.n)
    md += [_method(spec, ref, family), "", *_by_part(comp)]
    if direct.stats:
        md += [
            "## Online ΔK against its time-mean held fixed",
            "",
            "The direct test of *online*: each online ΔK against its own time-mean (calibrated on the "
            "calibration cases, never on these) held fixed on the same K, then against the other time-means. "
            "d < 0: being online pays. Columns as above.",
            "",
            *_by_part(direct, with_reference=True),
        ]
    md.append(
        '**Certified %** is left out of these tables and of any ranking: each variant\'s "certified %" is '
        "checked against its own Lyapunov matrix P, so the shares of variants with different K and P measure "
        f"different things. They are compared only between variants with the same K and P, the ones flown with "
        f"{ref}'s gains, in two shares: *under d̄* (the `certified` flag, which also needs the ISS level within c) "
        "and *nominal* (d = 0: the rate, the sampled rate and the state inside E; where μ‖d̄‖² > c the first is 0 "
        "and the nominal share is the informative one)"
        + (":" if certified is not None and certified.stats else "; this sweep has no such pair.")
    )
    if certified is not None and certified.stats:
        md += [
            "",
            f"| variant (same K and P as {ref}) | part | certified | n | certified % diff, median [95 % CI] | "
            "higher / tied / lower | sign-test p | Holm p |",
            "|---|---|---|---:|---:|---:|---:|---:|",
        ]
        for st in certified.stats:
            s = st.summary
            md.append(
                f"| {st.variant} | {'pooled' if st.part is None else st.part} | {_SHARE[st.metric]} | {s.n} | "
                f"{printed(100 * s.median)} pp {_interval(s.ci_low, s.ci_high, 100.0)} | "
                f"{s.losses}/{s.ties}/{s.wins} | {printed(s.sign_p, '.2g')} | {printed(s.holm_p, '.2g')} |"
            )
    return md
