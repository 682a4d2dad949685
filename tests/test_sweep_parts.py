"""sim.sweep multi-part files: each [[part]] plans its own cases on top of the file's tables, case_index counts over the
file, results.csv gains a part column (only then), each part draws its own cases unless it says `same_cases_as`, and
errors name the part."""

import csv
from pathlib import Path

import pytest

from sim import sweep
from support.sweep_files import run_seed, write_sweep

ROOT = Path(__file__).resolve().parents[1]
BASE = (ROOT / "config" / "paper.toml").as_posix()

PARTS = f"""
[sweep]
base = "{BASE}"
seed = 7
samples = 2
variants = ["sound_K", "decoupled_PID"]

[set.scenario]
duration_s = 1.0

[random.scenario]
course0_deg = [-90.0, 90.0]

[[part]]
name = "slow"
[part.random.scenario]
airspeed_m_s = [20.0, 22.0]

[[part]]
name = "fast"
samples = 1
[part.set.scenario]
duration_s = 1.5
[part.grid.scenario]
disturbance_level = [0.5, 1.0]
[part.random.scenario]
airspeed_m_s = [30.0, 32.0]
[part.set.limits]
roll_max_deg = 50.0
"""


def test_each_part_plans_its_cases_on_top_of_the_files_tables(tmp_path):
    spec = sweep.load_sweep(write_sweep(tmp_path, PARTS))
    assert spec.multipart and [(p.name, p.n_cases) for p in spec.parts] == [("slow", 2), ("fast", 2)]
    runs = sweep.plan_runs(spec)
    assert len(runs) == spec.n_runs == 8
    assert [r.case_index for r in runs] == [0, 0, 1, 1, 2, 2, 3, 3]  # unique over the file, not per part
    assert [r.part for r in runs] == ["slow"] * 4 + ["fast"] * 4
    assert len({r.run_id for r in runs}) == 8
    cols = sweep.table_columns(spec)
    assert cols[:5] == ["run_index", "case_index", "run_id", "part", "variant"]
    inputs = [dict(r.inputs) for r in runs]
    # the part's [set] replaces the file's duration; its own keys get columns, the other part shows its base value
    assert [i["duration_s"] for i in inputs] == [1.0] * 4 + [1.5] * 4
    assert [i["limits.roll_max_deg"] for i in inputs] == [60.0] * 4 + [50.0] * 4
    assert [i["disturbance_level"] for i in inputs[4:]] == [0.5, 0.5, 1.0, 1.0]
    assert all(20.0 <= i["airspeed_m_s"] <= 22.0 for i in inputs[:4])
    assert all(30.0 <= i["airspeed_m_s"] <= 32.0 for i in inputs[4:])
    # a stream per part: no disturbance seed is shared between the parts, and they are pooled as distinct
    assert not {run_seed(r.overrides) for r in runs[:4]} & {run_seed(r.overrides) for r in runs[4:]}
    assert spec.distinct_parts == ("slow", "fast")
    assert runs[0].plant == runs[4].plant == "kinematic"


SHARED = f"""
[sweep]
base = "{BASE}"
seed = 7
samples = 3
variants = ["sound_K"]

[random.scenario]
course0_deg = [-90.0, 90.0]

[[part]]
name = "plain"

[[part]]
name = "through"
same_cases_as = "plain"
[part.set.scenario]
duration_s = 1.5
[part.random.actuation]
pitch_time_constant_s = [0.3, 0.8]
"""


def test_a_part_that_flies_another_parts_cases_says_so_and_is_not_pooled_with_it(tmp_path):
    spec = sweep.load_sweep(write_sweep(tmp_path, SHARED))
    assert [p.cases_of for p in spec.parts] == ["plain", "plain"] and spec.distinct_parts == ("plain",)
    cases = sweep.plan_cases(spec)
    plain, through = [dict(c.inputs) for c in cases[:3]], [dict(c.inputs) for c in cases[3:]]
    assert [c.seed for c in cases[:3]] == [c.seed for c in cases[3:]]
    assert [i["course0_deg"] for i in plain] == [i["course0_deg"] for i in through]
    # its own key is drawn from its own stream, inside its range, and does not move the shared draws
    taus = [i["actuation.pitch_time_constant_s"] for i in through]
    assert all(0.3 <= t <= 0.8 for t in taus) and len(set(taus)) == 3
    alone = sweep.load_sweep(write_sweep(tmp_path, SHARED.split('[[part]]\nname = "through"')[0], "alone.toml"))
    assert [c.seed for c in sweep.plan_cases(alone)] == [c.seed for c in cases[:3]]


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        ('same_cases_as = "plain"', 'same_cases_as = "nowhere"'),
        ("[part.set.scenario]\nduration_s = 1.5", "samples = 2\n[part.set.scenario]\nduration_s = 1.5"),
    ],
)
def test_same_cases_as_must_name_an_earlier_part_with_the_same_draws(tmp_path, edit, message):
    with pytest.raises(sweep.SweepConfigError, match="same_cases_as"):
        sweep.load_sweep(write_sweep(tmp_path, SHARED.replace(edit, message)))


def test_a_single_part_file_keeps_its_table_and_a_one_part_file_draws_on_its_parts_stream(tmp_path):
    head = PARTS.split("[[part]]")[0]
    single = head.replace("course0_deg = [-90.0, 90.0]", "course0_deg = [-90.0, 90.0]\nairspeed_m_s = [20.0, 22.0]")
    one = PARTS.split('[[part]]\nname = "fast"')[0]
    a = sweep.load_sweep(write_sweep(tmp_path, single, "single.toml"))
    b = sweep.load_sweep(write_sweep(tmp_path, one, "one.toml"))
    assert not a.multipart and b.multipart and [p.name for p in a.parts] == ["main"]
    assert "part" not in sweep.table_columns(a) and "part" in sweep.table_columns(b)
    ra, rb = sweep.plan_runs(a), sweep.plan_runs(b)
    keys = [[o.split("=")[0] for o in r.overrides] for r in ra]
    assert keys == [[o.split("=")[0] for o in r.overrides] for r in rb]
    assert not {run_seed(r.overrides) for r in ra} & {run_seed(r.overrides) for r in rb}
    # the part's name is in its run ids (two parts may fly identical runs), a single-part file's are as always
    assert not {r.run_id for r in ra} & {r.run_id for r in rb}


def test_two_identical_parts_still_have_distinct_run_ids(tmp_path):
    text = PARTS.replace('name = "fast"', 'name = "fast_copy"')
    again = text[text.index('[[part]]\nname = "fast_copy"') :].replace("fast_copy", "fast_again")
    text += again.replace('name = "fast_again"', 'name = "fast_again"\nsame_cases_as = "fast_copy"')
    spec = sweep.load_sweep(write_sweep(tmp_path, text))
    runs = sweep.plan_runs(spec)
    copy = [r for r in runs if r.part == "fast_copy"]
    again = [r for r in runs if r.part == "fast_again"]
    assert [r.overrides for r in copy] == [r.overrides for r in again]
    assert len({r.run_id for r in runs}) == len(runs)


def test_each_part_is_calibrated_on_cases_from_its_own_distributions(tmp_path):
    text = PARTS.replace('"decoupled_PID"]', '"decoupled_PID", "tuned_decoupled_PID"]')
    text = text.replace(
        "[set.scenario]", "[calibration]\nsamples = 2\npid_omega_n = [0.5]\npid_zeta = [0.9]\n\n[set.scenario]"
    )
    spec = sweep.load_sweep(write_sweep(tmp_path, text))
    cal = sweep.plan_calibration(spec)
    by_part: dict[str, list] = {}
    for c in cal:
        by_part.setdefault(c.run.part, []).append(dict(c.run.inputs))
    assert all(20.0 <= i["airspeed_m_s"] <= 22.0 for i in by_part["slow"])
    assert all(30.0 <= i["airspeed_m_s"] <= 32.0 and i["duration_s"] == 1.5 for i in by_part["fast"])
    # fast: 2 grid points × 2 calibration samples × 2 candidates; slow: 1 × 2 × 2
    assert (len(by_part["slow"]), len(by_part["fast"])) == (4, 8)
    evaluation = {
        run_seed(r.overrides) for r in sweep.plan_runs(spec, {(p.name, "tuned_decoupled_PID"): () for p in spec.parts})
    }
    assert not evaluation & {run_seed(c.run.overrides) for c in cal}


@pytest.mark.parametrize(
    "edit, message",
    [
        (('name = "fast"', 'name = "slow"'), "part[1].name must be unique among the parts"),
        (('name = "fast"', 'name = "fast lane"'), "part[1].name must be a name of letters, digits"),
        (('name = "fast"\n', ""), "part[1].name must be a name of letters"),
        (('name = "fast"', 'name = "fast"\nrepeats = 2'), "part.fast.repeats is not a known key"),
        (("airspeed_m_s = [30.0, 32.0]", "airspeed_m_s = [32.0, 30.0]"), "part.fast.random.scenario.airspeed_m_s must"),
        (("[part.set.limits]", "[part.set.limtis]"), "part.fast.set.limtis is not a config section"),
        (("roll_max_deg = 50.0", "roll_max_deg = 500.0"), "part.fast.set.limits.roll_max_deg = 500.0 is not a valid"),
        (('name = "fast"', 'name = "fast"\nplant = "glider"'), "part.fast.plant must be one of kinematic, jsbsim"),
        (
            ('name = "fast"', 'name = "fast"\nbase = "nowhere.toml"'),
            "part.fast.base = 'nowhere.toml': cannot read scenario",
        ),
        (
            ("[part.set.scenario]\nduration_s = 1.5", "[part.set.scenario]\nseed = 3"),
            "part.fast.set.scenario.seed cannot",
        ),
        (
            ("airspeed_m_s = [30.0, 32.0]", "airspeed_m_s = [30.0, 32.0]\ndisturbance_level = [0.1, 0.2]"),
            "disturbance_level appears in both [part.fast.grid] and [part.fast.random]",
        ),
    ],
)
def test_part_errors_name_the_file_the_part_and_the_key(tmp_path, edit, message):
    old, new = edit
    assert old in PARTS
    path = write_sweep(tmp_path, PARTS.replace(old, new, 1))
    with pytest.raises(sweep.SweepConfigError) as err:
        sweep.load_sweep(path)
    assert str(path) in str(err.value) and message in str(err.value)


def test_the_evidence_sweep_file_is_valid_and_only_its_autopilot_parts_share_cases():
    spec = sweep.load_sweep(ROOT / "config" / "evidence.toml")
    assert [p.name for p in spec.parts] == [
        "kinematic",
        "kinematic+autopilot",
        "jsbsim",
        "jsbsim+turbulence",
        "jsbsim+turbulence+autopilot",
    ]
    assert [p.plant for p in spec.parts] == ["kinematic", "kinematic", "jsbsim", "jsbsim", "jsbsim"]
    names = [v.name for v in spec.variants]
    assert {"sound_K", "sound_K+online_dK", "sound_K+mean_dK", "tuned_decoupled_PID", "tuned_lqr_PI"} <= set(names)
    runs = sweep.plan_runs(spec, {(p.name, v.name): () for p in spec.parts for v in spec.calibrated_variants})
    assert len({r.run_id for r in runs}) == len(runs) == spec.n_runs
    seeds = {p.name: [run_seed(r.overrides) for r in runs if r.part == p.name] for p in spec.parts}
    assert seeds["kinematic"] == seeds["kinematic+autopilot"]
    assert seeds["jsbsim+turbulence"] == seeds["jsbsim+turbulence+autopilot"]
    assert spec.distinct_parts == ("kinematic", "jsbsim", "jsbsim+turbulence")
    distinct = [set(seeds[p]) for p in spec.distinct_parts]
    assert all(not a & b for i, a in enumerate(distinct) for b in distinct[i + 1 :])
    assert all(p.n_cases >= 30 and len(set(seeds[p.name])) == p.n_cases for p in spec.parts)
    calibration = {run_seed(c.run.overrides) for c in sweep.plan_calibration(spec)}
    assert not set().union(*distinct) & calibration


@pytest.mark.loopback
def test_a_multi_part_sweep_writes_one_table_with_the_part_column(tmp_path):
    text = PARTS.replace('variants = ["sound_K", "decoupled_PID"]', 'variants = ["decoupled_PID"]')
    text = text.replace("samples = 2\n", "samples = 1\n", 1).replace(
        "disturbance_level = [0.5, 1.0]", "disturbance_level = [1.0]"
    )
    spec = sweep.load_sweep(write_sweep(tmp_path, text))
    outcome = sweep.run_sweep(spec, tmp_path / "out", workers=2, progress=False)
    with (tmp_path / "out" / "results.csv").open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert (outcome.total_runs, outcome.errors) == (2, 0)
    assert [(r["part"], r["case_index"], r["duration_s"]) for r in rows] == [("slow", "0", "1.0"), ("fast", "1", "1.5")]
    assert all(float(r["e_chi_itae"]) > 0 for r in rows)
    again = sweep.run_sweep(spec, tmp_path / "out", workers=1, progress=False)
    assert (again.ran, again.resumed) == (0, 2)
