"""The evidence study asks the tracking question directly: config/evidence.toml flies sound_K+tracking_dK and its own
time-mean held fixed, summary.md pairs each online ΔK with its own time-mean first, and every sign test it reports
(against sound_K, the direct pairs, the certified shares) is one Holm family whose size the text states."""

import re
from pathlib import Path

import pytest

from sim import sweep
from sim.sweep.report_paired import direct_pairs

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = ["sound_K", "sound_K+online_dK", "sound_K+mean_dK", "sound_K+tracking_dK", "sound_K+mean_tracking_dK"]
SWEEP = f"""
[sweep]
base = "{(ROOT / "config" / "paper.toml").as_posix()}"
seed = 5
samples = 9
variants = {VARIANTS!r}

[calibration]
seed = 6

[set.scenario]
duration_s = 2.0
""".replace("'", '"')


def test_the_evidence_file_flies_both_online_sources_and_their_own_time_means():
    spec = sweep.load_sweep(ROOT / "config" / "evidence.toml")
    names = [v.name for v in spec.variants]
    assert set(VARIANTS) <= set(names)
    pairs = direct_pairs(spec)
    # each online ΔK against its own time-mean first, then against the other's
    assert pairs[:2] == [("sound_K+online_dK", "sound_K+mean_dK"), ("sound_K+tracking_dK", "sound_K+mean_tracking_dK")]
    assert set(pairs[2:]) == {
        ("sound_K+online_dK", "sound_K+mean_tracking_dK"),
        ("sound_K+tracking_dK", "sound_K+mean_dK"),
    }


def _value(v, c, m):
    # tracking better than sound_K by 1 on every case, and better than its own mean on 7 of 9 cases
    if m in ("certified_fraction", "certified_nominal_fraction"):
        return 0.5
    base = 4.0 + 0.25 * c
    return base - {"sound_K+tracking_dK": 1.0, "sound_K+mean_tracking_dK": 0.5 if c < 7 else 1.5}.get(v, 0.0)


@pytest.mark.usefixtures("matplotlib_agg")
def test_summary_reports_the_tracking_pair_with_holm_over_the_family_it_states(tmp_path):
    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP, encoding="utf-8")
    spec = sweep.load_sweep(path)
    calibrated = {("", v.name): () for v in spec.variants if v.calibration is not None}
    calibrated = {(spec.parts[0].name, v): o for (_, v), o in calibrated.items()}
    rows = []
    for run in sweep.plan_runs(spec, calibrated):
        r = {c: "" for c in sweep.table_columns(spec)}
        r.update({"run_index": str(run.run_index), "case_index": str(run.case_index), "variant": run.variant.name})
        r.update({m: repr(_value(run.variant.name, run.case_index, m)) for m in sweep.METRIC_COLUMNS})
        r["converged"] = "true"
        rows.append(r)
    outcome = sweep.SweepOutcome(tmp_path, len(rows), len(rows), 0, 0, 1.0)
    sweep.write_report(tmp_path, spec, rows, outcome, plots=False)
    md = (tmp_path / "summary.md").read_text(encoding="utf-8")
    direct = md.split("## Online ΔK against its time-mean held fixed")[1].split("## ")[0]
    # n = 9: 7 wins of 2 losses on the tracking pair's ITAE sum, sign-test p = 2·P(B ≤ 2) = 2·46/512
    line = next(
        s for s in direct.splitlines() if s.startswith("| sound_K+tracking_dK | sound_K+mean_tracking_dK | ITAE sum |")
    )
    assert "| 0.78 (7/0/2) | 0.18 |" in line
    # the family: every sign-test cell of the summary, counted from its tables
    family = int(re.search(r"family of all (\d+) sign tests", md).group(1))
    paired = md.split("## Paired against sound_K")[1].split("## Worst cases")[0]
    cells = [s for s in paired.splitlines() if re.match(r"\| sound_K\S* \|", s)]
    assert family == len(cells) > 0
