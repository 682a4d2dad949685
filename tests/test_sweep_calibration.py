"""sim.sweep calibration: calibration cases never share a seed with evaluation cases, a calibrated sweep writes the
same bytes on the local and the Dask executors and resumes without flying its calibration again, and the two
calibrations compute what they claim (the time-mean of online ΔK; the least-ITAE PID inside the gain bound)."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from fcbridge.config import apply_overrides, config_from_dict
from fcbridge.plant import GRAVITY_M_S2
from sim import sweep
from sim.sweep.seeds import CALIBRATION_TAG, case_seed
from support.sweep_files import read_table, run_seed, write_sweep

ROOT = Path(__file__).resolve().parents[1]
BASE = (ROOT / "config" / "paper.toml").as_posix()

# 2 calibration cases (1 online-ΔK run and 2 PID candidates each) and 2 evaluation cases × 3 variants, 2 s each
CAL = f"""
[sweep]
base = "{BASE}"
seed = 7
samples = 2
variants = ["sound_K", "sound_K+mean_dK", "tuned_decoupled_PID"]

[calibration]
seed = 11
samples = 2
pid_omega_n = [0.85]
pid_zeta = [0.8]

[set.scenario]
duration_s = 2.0

[random.scenario]
course0_deg = [-90.0, 90.0]
airspeed_m_s = [20.0, 30.0]
"""


def _any_calibration(spec: sweep.SweepSpec) -> dict[tuple[str, str], tuple[str, ...]]:
    """Stand-in calibrated overrides: the plan's cases and seeds do not depend on them."""
    return {(p.name, v.name): () for p in spec.parts for v in spec.calibrated_variants}


def _default_sweep_with_calibration(tmp_path: Path, table: str) -> Path:
    text = (ROOT / "config" / "sweep.toml").read_text(encoding="utf-8")
    text = text.replace('base = "paper.toml"', f'base = "{BASE}"')
    text = text.replace('"decoupled_PID"]', '"decoupled_PID", "sound_K+mean_dK", "tuned_decoupled_PID"]', 1)
    return write_sweep(tmp_path, text + "\n" + table, "default_cal.toml")


@pytest.mark.parametrize(
    "table",
    ["[calibration]\nsamples = 5\n", "[calibration]\nseed = 20240602\nsamples = 3\n", "[calibration]\nseed = 0\n"],
)
def test_calibration_cases_never_share_a_seed_with_the_evaluation_cases(tmp_path, table):
    spec = sweep.load_sweep(_default_sweep_with_calibration(tmp_path, table))
    evaluation = {run_seed(r.overrides) for r in sweep.plan_runs(spec, _any_calibration(spec))}
    calibration = sweep.plan_calibration(spec)
    cal_seeds = {run_seed(c.run.overrides) for c in calibration}
    assert len(evaluation) == spec.n_cases and len(cal_seeds) == spec.calibration.samples * 2
    assert not evaluation & cal_seeds
    # the same distributions: every calibration draw lies in the file's ranges, on the file's grid
    for c in calibration:
        inputs = dict(c.run.inputs)
        assert inputs["disturbance_level"] in (0.5, 1.0)
        for key, lo, hi in spec.random:
            assert lo <= inputs[key.removeprefix("scenario.")] <= hi


def test_a_calibration_seed_chosen_to_replay_the_evaluation_stream_is_refused(tmp_path):
    # SeedSequence splits a seed into 32-bit words: [5 + TAG·2³², grid, sample] is [5, TAG, grid, sample]
    hostile = CALIBRATION_TAG * 2**32 + 5
    assert case_seed(hostile, 0, 1) == case_seed(5, 0, 1, calibration=True)
    text = CAL.replace("seed = 7", f"seed = {hostile}").replace("seed = 11", "seed = 5")
    path = write_sweep(tmp_path, text)
    with pytest.raises(sweep.SweepConfigError) as err:
        sweep.load_sweep(path)
    assert str(path) in str(err.value)
    assert "calibration.seed = 5 draws calibration cases whose scenario.seed equals an evaluation case's" in str(
        err.value
    )
    # one calibration seed further on, the streams part
    assert (
        sweep.load_sweep(write_sweep(tmp_path, text.replace("seed = 5", "seed = 6"), "ok.toml")).calibration.seed == 6
    )


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            ("[calibration]\nseed = 11\nsamples = 2\npid_omega_n = [0.85]\npid_zeta = [0.8]\n", ""),
            "sweep.variants includes sound_K+mean_dK, tuned_decoupled_PID",
        ),
        (("samples = 2\npid", "samples = 2\nrepeats = 3\npid"), "calibration.repeats is not a known key"),
        (("pid_zeta = [0.8]", "pid_zeta = [0.01]"), "calibration.pid_zeta[0] must be in [0.05, 5]"),
        (("pid_omega_n = [0.85]", "pid_omega_n = []"), "calibration.pid_omega_n must be a non-empty list"),
        (("seed = 11", "seed = -1"), "calibration.seed must be an integer in [0, 2^63)"),
        # fixing the disturbance seed would make calibration and evaluation fly one seed
        (("[set.scenario]", "[set.scenario]\nseed = 3"), "set.scenario.seed cannot be set"),
    ],
)
def test_calibration_errors_name_the_file_and_the_key(tmp_path, edit, message):
    old, new = edit
    assert old in CAL
    path = write_sweep(tmp_path, CAL.replace(old, new, 1))
    with pytest.raises(sweep.SweepConfigError) as err:
        sweep.load_sweep(path)
    assert str(path) in str(err.value) and message in str(err.value)
    if "includes" in message:
        assert "[calibration]" in str(err.value)


def test_calibration_settings_enter_only_the_calibrated_variants_run_ids(tmp_path):
    a = sweep.load_sweep(write_sweep(tmp_path, CAL, "a.toml"))
    b = sweep.load_sweep(write_sweep(tmp_path, CAL.replace("seed = 11", "seed = 12"), "b.toml"))
    ra, rb = sweep.plan_runs(a, _any_calibration(a)), sweep.plan_runs(b, _any_calibration(b))
    for x, y in zip(ra, rb):
        assert (x.run_id == y.run_id) == (x.variant.calibration is None)
    # the calibrated overrides are part of the run, so of its id
    other = {k: ("baseline.zeta=0.7",) for k in _any_calibration(a)}
    rc = sweep.plan_runs(a, other)
    assert all((x.run_id == y.run_id) == (x.variant.calibration is None) for x, y in zip(ra, rc))
    assert all(y.overrides[-1] == "baseline.zeta=0.7" for y in rc if y.variant.calibration is not None)
    with pytest.raises(ValueError, match="needs its calibration"):
        sweep.plan_runs(a)


# the tests sharing the calibrated sweep stay on one xdist worker, so it is flown once
_ONE_SWEEP = pytest.mark.xdist_group("test_sweep_calibration_calibrated")


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep_cal")
    spec = sweep.load_sweep(write_sweep(tmp, CAL))
    outcome = sweep.run_sweep(spec, tmp / "out", executor="local", workers=2, progress=False)
    return spec, outcome


@pytest.mark.loopback
@_ONE_SWEEP
def test_a_calibrated_sweep_flies_its_calibration_first_and_its_overrides_after(calibrated):
    spec, outcome = calibrated
    out = outcome.out_dir
    cal_rows = read_table(out / "calibration.csv")
    assert len(cal_rows) == 6 and all(r["error"] == "" for r in cal_rows)
    assert [r["calibrates"] for r in cal_rows] == ["sound_K+mean_dK"] * 2 + ["tuned_decoupled_PID"] * 4
    assert {r["variant"] for r in cal_rows} == {"sound_K+online_dK", "scheduled_decoupled_PID"}
    rows = read_table(out / "results.csv")
    assert (outcome.total_runs, outcome.errors) == (6, 0) and "part" not in rows[0]
    doc = json.loads((out / "calibration.json").read_text(encoding="utf-8"))
    main = doc["parts"]["main"]
    runs = sweep.plan_runs(spec, {("main", v): tuple(main[v]["overrides"]) for v in main})
    assert [r.run_id for r in runs] == [r["run_id"] for r in rows]
    # the evaluation cases are the plan's cases, whatever was calibrated
    assert [run_seed(r.overrides) for r in runs[:: len(spec.variants)]] == [
        run_seed(c.overrides) for c in sweep.plan_cases(spec)
    ]


@pytest.mark.loopback
@pytest.mark.timeout(180)
@_ONE_SWEEP
def test_dask_local_cluster_writes_the_calibrated_sweep_byte_for_byte(calibrated, tmp_path):
    spec, local = calibrated
    outcome = sweep.run_sweep(spec, tmp_path / "dask", executor="dask", workers=2, progress=False)
    assert outcome.ran == 6
    for name in ("calibration.csv", "calibration.json", "results.csv"):
        assert (outcome.out_dir / name).read_bytes() == (local.out_dir / name).read_bytes(), name


@pytest.mark.loopback
@_ONE_SWEEP
def test_resume_does_not_fly_the_calibration_again(calibrated, tmp_path):
    spec, local = calibrated
    out = tmp_path / "resume"
    shutil.copytree(local.out_dir, out)
    again = sweep.run_calibration(spec, out, workers=1, progress=False)
    assert (again.total_runs, again.ran, again.resumed) == (6, 0, 6)
    # a calibration killed after 5 of its runs flies the sixth only, and computes the same values
    lines = (out / "calibration.csv").read_text(encoding="utf-8").splitlines(keepends=True)
    (out / "calibration.csv").write_text("".join(lines[:-1]), encoding="utf-8")
    partial = sweep.run_calibration(spec, out, workers=1, progress=False)
    assert (partial.ran, partial.resumed) == (1, 5)
    for name in ("calibration.csv", "calibration.json"):
        assert (out / name).read_bytes() == (local.out_dir / name).read_bytes(), name
    outcome = sweep.run_sweep(spec, out, workers=1, progress=False)
    assert (outcome.ran, outcome.resumed) == (0, 6)
    assert (out / "results.csv").read_bytes() == (local.out_dir / "results.csv").read_bytes()


@pytest.mark.loopback
@_ONE_SWEEP
def test_mean_dk_is_the_time_mean_of_the_online_dk_flown_on_the_calibration_cases(calibrated):
    from sim.closed_loop import VARIANTS, fly

    spec, outcome = calibrated
    doc = json.loads((outcome.out_dir / "calibration.json").read_text(encoding="utf-8"))
    entry = doc["parts"]["main"]["sound_K+mean_dK"]
    part = spec.parts[0]
    flown = [
        fly(config_from_dict(apply_overrides(part.base_data, c.overrides)), VARIANTS["sound_K+online_dK"])
        for c in sweep.plan_cases(spec, calibration=True)
    ]
    # only the runs that had a region enter the mean (without one the online ΔK never moves)
    recorded = [f.record for f in flown if f.gains.region is not None]
    assert (entry["used"], entry["without_region"], entry["failed"]) == (len(recorded), 2 - len(recorded), 0)
    delta_k = np.concatenate([r.delta_k for r in recorded])
    assert entry["ticks"] == delta_k.shape[0] == 200 * len(recorded) > 0
    assert np.abs(delta_k).max() > 0  # the online ΔK moved: a mean of zeros would prove nothing
    np.testing.assert_allclose(entry["delta_k_fixed"], delta_k.mean(axis=0), rtol=1e-12, atol=1e-15)
    assert entry["overrides"] == [f"controller.delta_k_fixed={entry['delta_k_fixed']!r}"]


@pytest.mark.loopback
@_ONE_SWEEP
def test_the_tuned_pid_has_the_least_itae_on_the_calibration_cases_inside_the_gain_bound(calibrated):
    spec, outcome = calibrated
    entry = json.loads((outcome.out_dir / "calibration.json").read_text(encoding="utf-8"))["parts"]["main"][
        "tuned_decoupled_PID"
    ]
    rows = [r for r in read_table(outcome.out_dir / "calibration.csv") if r["calibrates"] == "tuned_decoupled_PID"]
    itae: dict[str, float] = {}
    for r in rows:
        itae[r["trial"]] = itae.get(r["trial"], 0.0) + (float(r["e_chi_itae"]) + float(r["e_gamma_itae"]))
    configured = "baseline.omega_n=0.6 baseline.zeta=0.9"
    chosen = " ".join(entry["overrides"])
    assert set(itae) == {configured, "baseline.omega_n=0.85 baseline.zeta=0.8"}
    assert itae[chosen] == min(itae.values()) <= itae[configured]
    assert entry["chosen"]["itae"] == itae[chosen] and entry["configured"]["itae"] == itae[configured]
    # every candidate flown keeps ‖K‖₂ within the sound K's bound up to the largest airspeed of the part
    assert all(c["k_norm_2_max"] <= 5.0 for c in entry["candidates"]) and entry["excluded"] == []
    # the evaluation runs of the tuned variant fly the chosen pair
    tuned = [
        r
        for r in sweep.plan_runs(
            spec, {("main", "tuned_decoupled_PID"): tuple(entry["overrides"]), ("main", "sound_K+mean_dK"): ()}
        )
        if r.variant.name == "tuned_decoupled_PID"
    ]
    assert all(r.overrides[-2:] == tuple(entry["overrides"]) for r in tuned)


def test_a_pid_candidate_beyond_the_gain_bound_is_scheduled_down_to_it_at_each_airspeed(tmp_path):
    # K = (V/g)(2ζω_n I | ω_n² I): ω_n = 1, ζ = 0.75 stays inside ‖K‖₂ ≤ 5 at 20 m/s, not at 30 m/s
    spec = sweep.load_sweep(
        write_sweep(
            tmp_path,
            CAL.replace("pid_omega_n = [0.85]", "pid_omega_n = [1.0]").replace("pid_zeta = [0.8]", "pid_zeta = [0.75]"),
        )
    )
    from fcbridge.config import apply_overrides, config_from_dict
    from sim.sweep.calibrate import pid_candidates
    from sim.sweep.schedule import pid_gain_norm, scheduled_pid

    cases = sweep.plan_cases(spec, calibration=True)
    admissible, excluded = pid_candidates(spec, spec.parts[0], cases)
    assert [(w, z) for w, z, _ in admissible] == [(0.6, 0.9), (1.0, 0.75)] and excluded == []
    assert all(k <= 5.0 for _, _, k in admissible)
    trials = {c.trial for c in sweep.plan_calibration(spec) if c.calibrates == "tuned_decoupled_PID"}
    assert ("baseline.omega_n=1.0", "baseline.zeta=0.75") in trials
    for v, lowered in ((20.0, False), (30.0, True)):
        cfg = config_from_dict(
            apply_overrides({}, [f"scenario.airspeed_m_s={v}", "baseline.omega_n=1.0", "baseline.zeta=0.75"])
        )
        flown = scheduled_pid(cfg)
        assert (flown.baseline.omega_n < 1.0) == lowered and flown.baseline.zeta == 0.75
        norm = pid_gain_norm(flown, flown.baseline.omega_n, 0.75)
        assert norm <= 5.0 and (not lowered or norm == pytest.approx(5.0, rel=1e-9))
    # the closed form at 30 m/s: (V/g)·√((2ζω)² + ω⁴) = 5 at the scheduled ω
    w = scheduled_pid(
        config_from_dict(
            apply_overrides({}, ["scenario.airspeed_m_s=30.0", "baseline.omega_n=1.0", "baseline.zeta=0.75"])
        )
    ).baseline.omega_n
    assert (30.0 / GRAVITY_M_S2) * np.hypot(2 * 0.75 * w, w**2) == pytest.approx(5.0, rel=1e-6)
