"""sim.sweep: the Dask and local executors write identical tables, resume skips finished runs, a failing run
becomes an error row, and a malformed sweep file fails with an error naming the file, key and value."""

import importlib.util
import shutil
from pathlib import Path

import pytest

from fcbridge import cli
from sim import sweep
from sim.sweep.build import build_identity, claim_out_folder
from support.sweep_files import read_table, write_sweep

ROOT = Path(__file__).resolve().parents[1]
BASE = (ROOT / "config" / "paper.toml").as_posix()

# 2 cases × 4 variants of 2 s each: the whole sweep is a few seconds of CPU
TINY = f"""
[sweep]
base = "{BASE}"
seed = 7
samples = 2
variants = ["paper_K", "sound_K", "sound_K+online_dK", "decoupled_PID"]

[set.scenario]
duration_s = 2.0

[grid.scenario]
disturbance_level = [0.5]

[random.scenario]
course0_deg = [-90.0, 90.0]
airspeed_m_s = [20.0, 30.0]
"""


# the tests of the module-scoped local_sweep share one xdist worker, so the sweep runs once, not once per worker
_ONE_SWEEP = pytest.mark.xdist_group("test_sweep_local_sweep")


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep_local")
    spec = sweep.load_sweep(write_sweep(tmp, TINY))
    outcome = sweep.run_sweep(spec, tmp / "out", executor="local", workers=2, progress=False)
    return spec, outcome


@pytest.mark.loopback
@_ONE_SWEEP
def test_local_sweep_writes_one_row_per_run_and_the_report(local_sweep):
    spec, outcome = local_sweep
    rows = read_table(outcome.out_dir / "results.csv")
    assert (outcome.total_runs, outcome.ran, outcome.errors) == (8, 8, 0)
    assert [int(r["run_index"]) for r in rows] == list(range(8))
    assert all(r["error"] == "" and float(r["e_chi_itae"]) > 0 for r in rows)
    # paired inputs: every variant of a case flies the same seed and initial course
    for case in ("0", "1"):
        same = {(r["seed"], r["course0_deg"], r["airspeed_m_s"]) for r in rows if r["case_index"] == case}
        assert len(same) == 1
    assert {r["variant"] for r in rows} == {v.name for v in spec.variants}
    for name in ("summary.md", "boxplots.png", "cdfs.png"):
        assert (outcome.out_dir / name).stat().st_size > 500
    assert "| sound_K+online_dK | 2 | 0 |" in (outcome.out_dir / "summary.md").read_text(encoding="utf-8")


@pytest.mark.loopback
@pytest.mark.timeout(90)
@_ONE_SWEEP
def test_dask_local_cluster_table_equals_local_table(local_sweep, tmp_path):
    spec, local = local_sweep
    outcome = sweep.run_sweep(spec, tmp_path / "dask", executor="dask", workers=2, progress=False)
    assert outcome.ran == 8
    assert (outcome.out_dir / "results.csv").read_bytes() == (local.out_dir / "results.csv").read_bytes()


@pytest.mark.loopback
@_ONE_SWEEP
def test_resume_runs_only_missing_rows_and_reproduces_the_table(local_sweep, tmp_path):
    spec, local = local_sweep
    out = tmp_path / "resume"
    shutil.copytree(local.out_dir, out)
    full = (local.out_dir / "results.csv").read_text(encoding="utf-8").splitlines(keepends=True)
    # drop three finished rows and leave a line cut short, as a killed sweep would
    partial = full[:1] + full[1:4] + full[7:] + [full[4][:25]]
    (out / "results.csv").write_text("".join(partial), encoding="utf-8")
    outcome = sweep.run_sweep(spec, out, executor="local", workers=2, progress=False)
    assert (outcome.ran, outcome.resumed) == (3, 5)
    assert (out / "results.csv").read_bytes() == (local.out_dir / "results.csv").read_bytes()
    again = sweep.run_sweep(spec, out, executor="local", workers=1, progress=False)
    assert (again.ran, again.resumed) == (0, 8)


@pytest.mark.loopback
@_ONE_SWEEP
def test_table_from_another_sweep_is_refused(local_sweep, tmp_path):
    spec, local = local_sweep
    out = tmp_path / "foreign"
    shutil.copytree(local.out_dir, out)
    text = (out / "results.csv").read_text(encoding="utf-8")
    first_id = read_table(out / "results.csv")[0]["run_id"]
    (out / "results.csv").write_text(text.replace(first_id, "0123456789abcdef"), encoding="utf-8")
    with pytest.raises(sweep.SweepConfigError, match="not in this sweep"):
        sweep.run_sweep(spec, out, progress=False)


@pytest.mark.loopback
def test_failing_run_becomes_an_error_row_not_a_crashed_sweep(tmp_path):
    # each value is valid on its own, but no stabilising K exists under both bounds: stage 1 raises
    text = TINY.replace(
        'variants = ["paper_K", "sound_K", "sound_K+online_dK", "decoupled_PID"]', 'variants = ["paper_K", "sound_K"]'
    ).replace("samples = 2", "samples = 1")
    path = write_sweep(tmp_path, text + "\n[set.design]\nk_max = 0.5\nkappa = 1.1\n")
    rc = sweep.main(["--config", str(path), "--out", str(tmp_path / "out"), "--workers", "1", "--no-progress"])
    assert rc == 0
    rows = {r["variant"]: r for r in read_table(tmp_path / "out" / "results.csv")}
    assert rows["paper_K"]["error"] == "" and rows["paper_K"]["design.k_max"] == "0.5"
    assert rows["sound_K"]["error"].startswith("ConfigError: stage-1 design failed")
    assert rows["sound_K"]["e_chi_itae"] == "" and rows["sound_K"]["converged"] == ""
    summary = (tmp_path / "out" / "summary.md").read_text(encoding="utf-8")
    assert "1 of 2 runs failed" in summary and "| sound_K | 1 | 1 | 0% (0/1) |" in summary


@pytest.mark.parametrize(
    "edit, message",
    [
        (("[sweep]", "[sweep]\nsamples_per_case = 3"), "sweep.samples_per_case is not a known key"),
        (('"decoupled_PID"]', '"decoupled_pid"]'), "sweep.variants must be one of paper_K, "),
        (
            ("course0_deg = [-90.0, 90.0]", "course0_deg = [90.0, -90.0]"),
            "random.scenario.course0_deg must be [low, high]",
        ),
        (
            ("disturbance_level = [0.5]", "disturbance_level = [0.5, 11.0]"),
            "grid.scenario.disturbance_level[1] = 11.0 is not a valid scenario.disturbance_level",
        ),
        (("[set.scenario]", "[set.scenario]\nseed = 3"), "set.scenario.seed cannot be set"),
        (("[set.scenario]", "[set.scenario]\nroll_zero_deg = 3.0"), "set.scenario.roll_zero_deg is not a known key"),
        (
            ("[grid.scenario]", "[grid.limits]\nroll_max_deg = 50.0\n[grid.scenario]"),
            "grid.limits.roll_max_deg must be a non-empty list",
        ),
        (("seed = 7", "seed = -7"), "sweep.seed must be an integer in [0, 2^63), got -7"),
        (("[sweep]", '[sweep]\nplant = "glider"'), "sweep.plant must be one of kinematic, jsbsim, got 'glider'"),
        (("[sweep]", "[sweep]\nconverged_deg = 0"), "sweep.converged_deg must be > 0 deg, got 0"),
        # a drawn period (4 decimals) is not a whole number of ms, though both ends are
        (
            ("[random.scenario]", "[random.scenario]\ndt_s = [0.01, 0.02]"),
            "random.scenario.dt_s must be [low, high] with low = high",
        ),
        # draws are rounded to 4 decimals: the low end flies as τ_min = 0, outside (0, 10]
        (
            ("[random.scenario]", "[random.compensation]\ntau_min = [0.00001, 0.5]\n[random.scenario]"),
            "random.compensation.tau_min[0] = 0.0 is not a valid compensation.tau_min",
        ),
    ],
)
def test_sweep_file_errors_name_the_file_key_and_value(tmp_path, edit, message):
    old, new = edit
    assert old in TINY
    path = write_sweep(tmp_path, TINY.replace(old, new, 1))
    with pytest.raises(sweep.SweepConfigError) as err:
        sweep.load_sweep(path)
    assert str(path) in str(err.value) and message in str(err.value)


def test_a_sweep_file_or_base_nested_too_deeply_is_a_clear_error(tmp_path):
    deep = "[" * 3000 + "]" * 3000
    with pytest.raises(sweep.SweepConfigError, match="nests too deeply"):
        sweep.load_sweep(write_sweep(tmp_path, TINY.replace("seed = 7", f"seed = {deep}", 1)))
    (tmp_path / "deep_base.toml").write_text(f"[scenario]\nseed = {deep}\n")
    assert f'base = "{BASE}"' in TINY
    text = TINY.replace(f'base = "{BASE}"', 'base = "deep_base.toml"', 1)
    with pytest.raises(sweep.SweepConfigError, match="scenario .*deep_base.toml nests too deeply"):
        sweep.load_sweep(write_sweep(tmp_path, text))


def test_cases_do_not_depend_on_key_order_or_sample_count(tmp_path):
    a = sweep.plan_runs(sweep.load_sweep(write_sweep(tmp_path, TINY, "a.toml")))
    reordered = TINY.replace(
        "course0_deg = [-90.0, 90.0]\nairspeed_m_s = [20.0, 30.0]",
        "airspeed_m_s = [20.0, 30.0]\ncourse0_deg = [-90.0, 90.0]",
    )
    assert reordered != TINY
    b = sweep.plan_runs(sweep.load_sweep(write_sweep(tmp_path, reordered, "b.toml")))
    c = sweep.plan_runs(sweep.load_sweep(write_sweep(tmp_path, TINY.replace("samples = 2", "samples = 3"), "c.toml")))
    assert [r.run_id for r in a] == [r.run_id for r in b] == [r.run_id for r in c[:8]]
    assert len({r.run_id for r in c}) == 12


def test_default_sweep_file_is_valid_and_has_at_least_200_runs():
    spec = sweep.load_sweep(ROOT / "config" / "sweep.toml")
    assert spec.n_runs >= 200
    assert [v.name for v in spec.variants] == list(sweep.DEFAULT_VARIANTS)


def test_sweep_and_reproduce_paper_compare_the_same_variants():
    mod_spec = importlib.util.spec_from_file_location("reproduce_paper", ROOT / "tools" / "reproduce_paper.py")
    mod = importlib.util.module_from_spec(mod_spec)
    mod_spec.loader.exec_module(mod)
    assert mod.VARIANTS is sweep.VARIANTS
    assert set(sweep.DEFAULT_VARIANTS) <= set(sweep.VARIANTS)


@pytest.mark.loopback
def test_cli_sweep_runs_the_engine_and_passes_its_config_error_exit_code(tmp_path, capfd):
    path = write_sweep(tmp_path, TINY.replace("samples = 2", "samples = 0"))
    assert cli.main(["sweep", "--config", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "sweep.samples must be an integer in [1, 1e+06], got 0" in capfd.readouterr().err


@pytest.mark.jsbsim
def test_a_jsbsim_sweep_flies_the_registered_plant_from_its_own_scenario(tmp_path):
    text = (
        f'[sweep]\nbase = "{(ROOT / "sim" / "plants" / "jsbsim.toml").as_posix()}"\nplant = "jsbsim"\nseed = 3\n'
        'variants = ["sound_K"]\n[set.scenario]\nduration_s = 2.0\n'
    )
    spec = sweep.load_sweep(write_sweep(tmp_path, text))
    row = sweep.run_one(sweep.plan_runs(spec)[0])
    assert row["error"] == "" and row["plant"] == "jsbsim"
    kin = sweep.run_one(
        sweep.plan_runs(sweep.load_sweep(write_sweep(tmp_path, text.replace('plant = "jsbsim"\n', ""), "kin.toml")))[0]
    )
    # the same scenario, another plant: different dynamics, so different numbers
    assert kin["error"] == "" and kin["e_chi_itae"] != row["e_chi_itae"]


def test_every_planned_run_of_the_default_sweep_is_a_config_the_loader_accepts():
    from fcbridge.config import apply_overrides, config_from_dict

    runs = sweep.plan_runs(sweep.load_sweep(ROOT / "config" / "sweep.toml"))
    for run in runs[:: max(1, len(runs) // 100)]:
        config_from_dict(apply_overrides(run.base_data, run.overrides))


@pytest.mark.loopback
def test_cli_sweep_no_plot_writes_the_table_and_summary_but_no_png(tmp_path):
    text = TINY.replace('"paper_K", "sound_K", "sound_K+online_dK", "decoupled_PID"', '"sound_K"')
    path = write_sweep(tmp_path, text.replace("samples = 2", "samples = 1"))
    out = tmp_path / "out"
    argv = ["sweep", "--config", str(path), "--out", str(out), "--workers", "1", "--no-progress", "--no-plot"]
    assert cli.main(argv) == 0
    assert read_table(out / "results.csv") and "## Failures" in (out / "summary.md").read_text(encoding="utf-8")
    assert not list(out.glob("*.png"))


def test_a_table_in_the_out_folder_that_is_not_csv_text_is_refused_before_any_run(tmp_path):
    spec = sweep.load_sweep(write_sweep(tmp_path, TINY))
    out = tmp_path / "out"
    claim_out_folder(out, build_identity())  # this build's folder: the table itself is what is refused
    (out / "results.csv").write_bytes(bytes(range(128, 256)) * 8)  # not UTF-8
    with pytest.raises(sweep.SweepConfigError, match="not a CSV table"):
        sweep.run_sweep(spec, out, executor="local", workers=1, progress=False)
    assert sorted(p.name for p in out.iterdir()) == ["build.json", "results.csv"]  # nothing flown, nothing written
