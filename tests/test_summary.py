"""Run summaries and the per-tick recorder: nothing is summarised from a truncated record; the strict flags."""

import math

import numpy as np
import pytest

from fcbridge.summary import (
    BOOL_COLUMNS,
    RECORD_COLUMNS,
    TickRecorder,
    read_record_csv,
    summarise,
)


def _row(k: int, certified: bool = True) -> tuple:
    vals = {c: (False if c in BOOL_COLUMNS else 0.0) for c in RECORD_COLUMNS}
    vals.update(t_s=0.01 * k, e_chi_rad=math.exp(-0.01 * k), e_gamma_rad=0.5 * math.exp(-0.01 * k))
    for c in ("certified", "lmi_ok", "in_region"):
        if c in vals:
            vals[c] = certified
    return tuple(vals[c] for c in RECORD_COLUMNS)


def test_a_recorder_without_a_file_summarises_every_tick_of_a_long_run():
    rec = TickRecorder()
    n = 7000  # longer than any fixed in-memory tail
    for k in range(n):
        rec.append(_row(k))
    arrays = rec.arrays()
    assert arrays["t_s"].size == n and arrays["t_s"][0] == 0.0
    s = summarise(arrays, plant="p", mode="m", seed=0, wall_s=1.0)
    assert s["ticks"] == n and s["duration_s"] == pytest.approx(0.01 * (n - 1))


def test_a_recorder_with_a_bounded_tail_refuses_to_summarise_a_truncated_run():
    rec = TickRecorder(keep_last=100)
    for k in range(150):
        rec.append(_row(k))
    with pytest.raises(ValueError, match="truncated"):
        rec.arrays()


def test_file_and_memory_records_agree(tmp_path):
    a, b = TickRecorder(tmp_path / "r.csv", flush_every=7), TickRecorder()
    for k in range(50):
        a.append(_row(k, k % 3 == 0)), b.append(_row(k, k % 3 == 0))
    a.close()
    fa, fb = read_record_csv(tmp_path / "r.csv"), b.arrays()
    for c in RECORD_COLUMNS:
        np.testing.assert_array_equal(fa[c], fb[c])


def test_first_certified_is_when_every_later_tick_is_certified():
    from fcbridge.summary import first_certified_s

    t = np.arange(6) * 0.5
    assert first_certified_s(t, np.array([0, 1, 0, 1, 1, 1], dtype=bool)) == 1.5
    assert first_certified_s(t, np.ones(6, dtype=bool)) == 0.0
    assert first_certified_s(t, np.array([1, 1, 1, 1, 1, 0], dtype=bool)) is None


def test_the_summary_reports_the_strict_fractions_and_the_region_levels():
    from fcbridge.control.region.certificate import SaturationRegion

    rec = TickRecorder()
    flags = [(True, True), (False, True), (True, False), (True, True)]
    for k, (lmi, inside) in enumerate(flags):
        row = dict(zip(RECORD_COLUMNS, _row(k)))
        row.update(lmi_ok=lmi, in_region=inside, certified=lmi and inside)
        rec.append(tuple(row[c] for c in RECORD_COLUMNS))
    reg = SaturationRegion(
        P=np.eye(4),
        level=0.5,
        beta=0.2,
        T=np.ones(2),
        G=np.zeros((2, 4)),
        rate_limits=np.ones(2),
        value_rows=np.zeros((0, 4)),
        value_bounds=np.zeros(0),
        d_bar=np.array([0.1, 0.1]),
        mu=10.0,
        k_max=5.0,
    )
    s = summarise(rec.arrays(), plant="jsbsim", mode="m", seed=0, wall_s=1.0, region=reg)
    assert s["certified_fraction"] == 0.5 and s["lmi_ok_fraction"] == 0.75 and s["in_region_fraction"] == 0.75
    assert s["first_certified_s"] == pytest.approx(0.03)
    assert s["region_level"] == 0.5 and s["iss_level"] == pytest.approx(0.2) and s["iss_inside"] is True
    assert s["certificate"]["covers_plant_flown"] is False
    direct = summarise(rec.arrays(), plant="kinematic", mode="m", seed=0, wall_s=1.0, region=reg)
    assert direct["certificate"]["covers_plant_flown"] is True
    ap = summarise(rec.arrays(), plant="kinematic", mode="m", seed=0, wall_s=1.0, command_path="px4 pitch loop")
    assert ap["certificate"]["covers_plant_flown"] is False


def test_the_printed_table_says_from_when_the_flags_hold_to_the_end():
    from fcbridge.summary_report import print_summary

    def table(flags):
        rec = TickRecorder()
        for k, ok in enumerate(flags):
            row = dict(zip(RECORD_COLUMNS, _row(k, ok)))
            row.update(sampled_ok=ok, certified_nominal=ok)
            rec.append(tuple(row[c] for c in RECORD_COLUMNS))
        return print_summary(summarise(rec.arrays(), plant="kinematic", mode="m", seed=0, wall_s=1.0))

    held = table([False, True, True]).splitlines()
    lost = table([True, True, False]).splitlines()
    for line in ("certified (with d)", "certified (d = 0)"):
        assert "all from 0.01 s on" in next(r for r in held if r.startswith(line))
        assert "the last tick not certified" in next(r for r in lost if r.startswith(line))


def test_the_disturbance_flag_line_says_when_the_regions_iss_level_lies_outside_it():
    from fcbridge.summary_report import print_summary

    rec = TickRecorder()
    for k in range(3):
        rec.append(_row(k, False))
    summary = summarise(rec.arrays(), plant="kinematic", mode="m", seed=0, wall_s=1.0)

    def line(**region):
        return next(r for r in print_summary({**summary, **region}).splitlines() if r.startswith("certified (with d)"))

    assert "μ‖d̄‖²" not in line()  # no region: nothing to say
    outside = line(iss_inside=False, iss_level=39.0, region_level=0.00116)
    assert "μ‖d̄‖² = 39 > c = 0.00116" in outside and "the last tick not certified" in outside
    assert "μ‖d̄‖²" not in line(iss_inside=True, iss_level=1e-4, region_level=0.00116)
    assert "μ‖d̄‖²" not in line(iss_inside=False, iss_level=None, region_level=0.00116)  # no μ: no claim


def test_the_printed_table_says_how_many_ticks_the_stall_guard_flew_only_when_it_flew():
    from fcbridge.summary_report import print_summary

    rec = TickRecorder()
    for k in range(3):
        rec.append(_row(k, True))
    summary = summarise(rec.arrays(), plant="kinematic", mode="m", seed=0, wall_s=1.0)
    assert "stall guard" not in print_summary(summary) and "certificate" not in print_summary(summary)
    summary["certificate"] = {
        "covers_plant_flown": False,
        "plant_flown": "kinematic",
        "command_path": "ardupilot pitch loop",
    }
    assert "it does not cover the ardupilot pitch loop\n" in print_summary(summary)
    # JSBSim through an autopilot: both stand outside the model
    summary["certificate"].update(plant_flown="jsbsim", command_path="px4 pitch loop")
    assert "it does not cover the jsbsim airframe and its inner loops nor the px4 pitch loop" in print_summary(summary)
    summary["certificate"].update(command_path="direct")
    assert "it does not cover the jsbsim airframe and its inner loops\n" in print_summary(summary)
    summary["faults"] = {"stall_guard_ticks": 2}
    line = next(r for r in print_summary(summary).splitlines() if r.startswith("stall guard ticks"))
    assert "2 (wings level, not K + ΔK: uncertified)" in line


def _record_file(tmp_path, n: int = 5):
    rec = TickRecorder(tmp_path / "r.csv")
    for k in range(n):
        rec.append(_row(k, k % 2 == 0))
    rec.close()
    return tmp_path / "r.csv"


def test_a_record_is_read_by_its_header_names_whatever_the_column_order(tmp_path):
    path = _record_file(tmp_path)
    rows = path.read_text().splitlines()
    cells = [r.split(",") for r in rows]
    order = list(reversed(range(len(cells[0]))))
    path.write_text("\n".join(",".join(r[i] for i in order) for r in cells) + "\n")
    got, want = read_record_csv(path), read_record_csv(_record_file(tmp_path / "again"))
    assert set(got) == set(RECORD_COLUMNS)
    for c in RECORD_COLUMNS:
        np.testing.assert_array_equal(got[c], want[c])


@pytest.mark.parametrize(
    "edit, named",
    [
        (lambda lines: lines + ["1,2,3"], "line 7: 3 fields"),  # a torn last row
        (lambda lines: lines[:3] + [lines[3] + ",0"] + lines[4:], "line 4"),  # one field too many
        (lambda lines: [lines[0]] + [lines[1].replace("0.0", "zero", 1)] + lines[2:], "not a number|could not convert"),
        (lambda lines: [], "empty"),
        (lambda lines: [lines[0] + "," + lines[0].split(",")[0]] + [r + ",0" for r in lines[1:]], "repeats"),
    ],
)
def test_a_malformed_record_is_refused_naming_where(tmp_path, edit, named):
    path = _record_file(tmp_path)
    path.write_text("\n".join(edit(path.read_text().splitlines())) + "\n")
    with pytest.raises(ValueError, match=named):
        read_record_csv(path)


def test_a_flag_column_holds_only_0_and_1(tmp_path):
    path = _record_file(tmp_path)
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    i = header.index("certified")
    cells = lines[1].split(",")
    cells[i] = "5"
    path.write_text("\n".join([lines[0], ",".join(cells), *lines[2:]]) + "\n")
    with pytest.raises(ValueError, match="column certified: a flag must be 0 or 1"):
        read_record_csv(path)


def test_a_latency_nothing_measured_is_null_and_printed_as_none_not_zero():
    from fcbridge.summary_report import print_summary

    def summary(solve_ms: list[float]) -> dict:
        rec = TickRecorder()
        for k, ms in enumerate(solve_ms):
            row = dict(zip(RECORD_COLUMNS, _row(k)))
            row.update(solve_ms=ms, stage2_ms=2 * ms, tick_ms=0.25)
            rec.append(tuple(row[c] for c in RECORD_COLUMNS))
        return summarise(rec.arrays(), plant="kinematic", mode="m", seed=0, wall_s=1.0)

    def line(s: dict, name: str) -> str:
        return next(r for r in print_summary(s).splitlines() if r.startswith(name))

    solved = summary([0.1, 0.3, 0.2])  # stage 2 solved every tick
    assert solved["solve_ms"]["p50"] == pytest.approx(0.2) and "0.200 /" in line(solved, "solve p50")
    assert solved["stage2_ms"]["p50"] == pytest.approx(0.4) and "0.400 /" in line(solved, "stage 2 p50")
    off = summary([0.0, 0.0, 0.0])  # stage 2 off: no solve was timed
    assert off["solve_ms"] == off["stage2_ms"] == {"p50": None, "p99": None}
    assert "none (no online stage-2 step" in line(off, "stage 2 p50")
    assert "none (no stage-2 solve" in line(off, "solve p50") and "0.250 / 0.250 ms" in line(off, "tick p50")
    empty = summary([])  # a run shorter than one control period
    assert empty["tick_ms"] == {"p50": None, "p99": None} and "none (no tick" in line(empty, "tick p50")


def test_a_record_read_in_chunks_is_the_record_read_whole_and_errors_still_name_their_line(tmp_path, monkeypatch):
    import fcbridge.summary as summary

    path = _record_file(tmp_path, n=10)
    whole = read_record_csv(path)
    monkeypatch.setattr(summary, "_RECORD_CHUNK", 3)  # 10 rows: chunks of 3, 3, 3 and 1
    chunked = read_record_csv(path)
    assert set(chunked) == set(whole)
    for c in whole:
        assert chunked[c].dtype == whole[c].dtype and chunked[c].tobytes() == whole[c].tobytes(), c
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:9] + [lines[9] + ",0"] + lines[10:]) + "\n")  # line 10, in the fourth chunk
    with pytest.raises(ValueError, match="line 10"):
        read_record_csv(path)
    i = lines[0].split(",").index("certified")
    row = lines[8].split(",")
    row[i] = "2"
    path.write_text("\n".join(lines[:8] + [",".join(row)] + lines[9:]) + "\n")  # a flag in the third chunk
    with pytest.raises(ValueError, match="column certified"):
        read_record_csv(path)


@pytest.mark.slow
def test_reading_a_long_record_needs_about_its_arrays_memory_not_its_text_as_strings(tmp_path):
    import tracemalloc

    n = 60_000
    path = _record_file(tmp_path, n=n)
    tracemalloc.start()
    try:
        arrays = read_record_csv(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert len(arrays["t_s"]) == n
    # every row held as strings at once was ≈ 4 kB a row; chunks of rows cost ≈ 1 kB a row here
    assert peak / n < 2000, f"{peak / n:.0f} bytes a row"
