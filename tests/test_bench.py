"""Smoke test of tools/bench.py: the quick run finishes and its JSON has every key (no timing assertions)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from support.processes import fcbridge_run

ROOT = Path(__file__).resolve().parents[1]
STAGE2_METHODS = ("rebuild", "dpp", "clarabel_direct", "default", "fast")
REGION_METHODS = ("rebuild", "dpp", "clarabel_direct", "fast")


@pytest.mark.loopback
# xdist: one worker runs the CPU-bound child-process tests (bench, floods) one after another
@pytest.mark.xdist_group("cpu_bound_loopback")
@pytest.mark.timeout(300)
def test_quick_bench_emits_json_with_every_key(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "bench.py"), "--quick", "--json", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=280,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "stage-2 solve + verify" in proc.stdout  # the readable table
    doc = json.loads(out.read_text(encoding="utf-8"))
    for method in STAGE2_METHODS:
        for key in ("p50_ms", "p99_ms", "max_ms"):
            assert isinstance(doc["stage2"][method][key], float)
    assert set(doc["ratios"]) >= {"rebuild_over_default", "clarabel_direct_over_default"}
    assert "region stage 2 + verify" in proc.stdout
    for method in REGION_METHODS:
        r = doc["stage2_region"][method]
        for key in ("p50_ms", "p99_ms", "max_ms", "verified_fraction", "solver_fraction"):
            assert isinstance(r[key], float)
        assert 0.0 <= r["verified_fraction"] <= 1.0
    assert set(doc["ratios_region"]) >= {"rebuild_over_fast", "dpp_over_fast", "clarabel_direct_over_fast"}
    seq = doc["stage2_region"]["fast"]["sequential"]  # the fast policy alone, in trajectory order
    assert 0.0 < seq["p50_ms"] <= seq["p99_ms"] <= seq["max_ms"]
    assert isinstance(doc["region_fast_over_frozen_fast_p50"], float)
    # every backend solved the same problems: the compiled and Clarabel answers agree with cvxpy's
    assert doc["tau_agreement_region"] <= 1e-5
    assert doc["region_states"] >= 50
    assert isinstance(doc["tau_agreement"], float)
    assert "tracking horizon" in proc.stdout
    for objective in ("cost_to_go", "horizon"):
        r = doc[f"stage2_tracking_{objective}"]
        for method in ("cvxpy", "clarabel_direct", "fast", "decay_fast"):
            assert isinstance(r[method]["p50_ms"], float) and isinstance(r[method]["solve_only_p99_ms"], float)
        assert r["fast"]["state_p99_ms"] > 0.0 and r["decay_fast"]["state_p99_ms"] > 0.0  # best of 3 per state
        for method in ("fast", "decay_fast"):  # each alone, in trajectory order
            seq = r[method]["sequential"]
            assert 0.0 < seq["p50_ms"] <= seq["p99_ms"] <= seq["max_ms"]
        assert set(r["ratios"]) == {"cvxpy_over_fast", "clarabel_direct_over_fast", "fast_over_decay_fast"}
        assert max(r["objective_agreement_rel_vs_cvxpy"].values()) <= 1e-6
        assert r["fast_native"] is True and r["fast_native_failures"] == 0
    assert set(doc["tick"]) >= {"p50_ms", "p99_ms"}
    assert set(doc["tick_tracking_horizon"]) >= {"p50_ms", "p99_ms"} and doc["tick_tracking_over_decay_p50"] > 0
    assert set(doc["tick_decay_fast"]) >= {"p50_ms", "p99_ms"}
    assert isinstance(doc["stage1_s"], float)
    assert set(doc["lockstep"]) >= {"kinematic_rtf", "jsbsim_rtf"}  # a value, or null with a note
    assert isinstance(doc["lockstep"]["kinematic_rtf"], float)
    # the replayed daemon core sends exactly the run's targets: a deterministic lockstep tick cost
    replay = doc["lockstep"]["kinematic_daemon_replay"]
    assert replay["targets_identical"] is True and replay["daemon_replay_targets"] > 100
    assert replay["daemon_cpu_ms_per_tick"] > 0
    flown = doc["lockstep"]["kinematic_flown"]  # the run's own percentiles, as summary.json has them
    assert 0.0 < flown["tick_ms"]["p50"] <= flown["tick_ms"]["p99"]
    assert 0.0 < flown["solve_ms"]["p50"] <= flown["solve_ms"]["p99"]
    # the stage-2 step holds the solve: objective and verification come on top
    assert flown["solve_ms"]["p50"] < flown["stage2_ms"]["p50"] <= flown["stage2_ms"]["p99"] < flown["tick_ms"]["p99"]
    for rate in ("100", "200"):
        assert set(doc["realtime"][rate]) >= {"achieved_hz", "miss_fraction", "latency_p50_ms", "latency_p99_ms"}


@pytest.mark.loopback
@pytest.mark.xdist_group("cpu_bound_loopback")
@pytest.mark.timeout(200)
def test_the_daemon_replay_tells_a_different_controller_from_the_one_flown(tmp_path: Path) -> None:
    # the identity check can fail: replaying a kinematic run with another gain set sends other targets
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        import bench
    finally:
        sys.path.remove(str(ROOT / "tools"))
    run = tmp_path / "run"
    proc = fcbridge_run(run, "--duration", "2", "--gcs", "none", cwd=ROOT)
    _, err = proc.communicate(timeout=150)
    assert proc.returncode == 0, err[-2000:]
    same = bench.bench_daemon_replay(run, "kinematic", [], repeats=1)
    assert same["targets_identical"] is True and same["daemon_replay_targets"] >= 200
    other = bench.bench_daemon_replay(run, "kinematic", ["--set", "controller.compensation=off"], repeats=1)
    assert other["targets_identical"] is False


def _bench_module():
    import importlib.util

    spec = importlib.util.spec_from_file_location("fcbridge_tools_bench", ROOT / "tools" / "bench.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_sweep_section_sets_a_key_in_this_checkouts_runs_only(tmp_path: Path) -> None:
    from sim.sweep.spec import load_sweep

    bench = _bench_module()
    base = (ROOT / "config" / "paper.toml").as_posix()
    plain, pinned = tmp_path / "plain.toml", tmp_path / "pinned.toml"
    plain.write_text(bench.sweep_spec(base, 3, 20.0))
    pinned.write_text(bench.sweep_spec(base, 3, 20.0, ("compensation.objective=decay", "scenario.duration_s=5")))
    a, b = load_sweep(plain), load_sweep(pinned)
    assert dict(a.fixed) == {"scenario.duration_s": 20.0, "scenario.disturbance_level": 0.5}
    assert dict(b.fixed) == {
        "scenario.duration_s": 5,
        "scenario.disturbance_level": 0.5,
        "compensation.objective": "decay",
    }
    assert a.samples == b.samples == 3 and [v.name for v in a.variants] == list(bench.SWEEP_VARIANTS)
    assert a.random == b.random


@pytest.mark.parametrize("bad", ["objective=decay", "compensation.objective", "a.b.c=1"])
def test_a_malformed_sweep_set_is_refused_before_anything_runs(bad: str, capsys) -> None:
    bench = _bench_module()
    with pytest.raises(SystemExit) as exc:
        bench.main(["--sweep-only", "--sweep-set", bad])
    assert exc.value.code == 2 and "--set" in capsys.readouterr().err


def test_the_sweep_section_notes_a_side_that_ran_without_its_compiled_libraries(tmp_path: Path) -> None:
    import warnings

    from fcbridge.control.stage2.backends.native import (
        REGION_LIBRARY,
        FastSolverUnavailable,
        load_native,
        warn_unavailable_once,
    )

    bench = _bench_module()
    with pytest.raises(FastSolverUnavailable) as exc:
        load_native(REGION_LIBRARY, tmp_path / "missing.so")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        warn_unavailable_once("region stage-2", str(exc.value))
        # a problem the barrier method cannot start is a per-problem fallback, not a missing library
        warn_unavailable_once("stage-2", f"‖K‖₂ is at the norm bound ({tmp_path.name})")
    stderr = "".join(warnings.formatwarning(w.message, w.category, w.filename, w.lineno) for w in caught)
    found = bench._unavailable_solvers(stderr.encode())
    assert len(caught) == 2 and len(found) == 1
    assert "missing.so" in found[0] and "FastSolverFallbackWarning" in found[0]
    assert bench._unavailable_solvers(b"") == []
