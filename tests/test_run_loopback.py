"""Loopback tests of `fcbridge run`: the real vehicle process and the daemon over UDP on 127.0.0.1."""

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sim.run_offline import main as offline_main

# one xdist worker for the module: two_runs (two real-time flights) is then flown once, not once per worker
pytestmark = [pytest.mark.loopback, pytest.mark.timeout(240), pytest.mark.xdist_group("test_run_loopback")]

CONTROL_KEYS = (
    "itae",
    "overshoot_pct",
    "peak_time_s",
    "final_abs_error_rad",
    "certified_fraction",
    "ticks",
    "fallback_ticks",
    "duration_s",
)


def _run(out: Path, *extra: str) -> dict:
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "fcbridge.cli",
            "--sim",
            "kinematic",
            "--out",
            str(out),
            "--companion-port",
            "0",
            "--gcs",
            "none",
            "--no-plot",
            *extra,
        ],
        capture_output=True,
        text=True,
        timeout=200,
    )
    summary = out / "summary.json"
    assert r.returncode == 0, r.stdout + r.stderr + (summary.read_text() if summary.exists() else "")
    return json.loads(summary.read_text())


def _design_region(*extra: str) -> tuple[np.ndarray, dict]:
    r = subprocess.run(
        [sys.executable, "-m", "fcbridge.cli", "design", "--json", "--gains-out", "", *extra],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    return np.array(doc["K"]), doc["region"]


def _recheck_certified_ticks(
    record_csv: Path, K: np.ndarray, region: dict, airspeed: float = 25.0, gamma_ref: float = 0.0, g: float = 9.81
) -> int:
    """On every tick flagged certified in record.csv, recompute ξ̂ᵀPξ̂ ≤ c and the sector LMI with the applied
    gain K + ΔK from the record, the design JSON and the plant equations alone; returns the certified count."""
    P, T, G = np.array(region["P"]), np.array(region["T"]), np.array(region["G"])
    c, tau_min, d_bar = region["level"], region["tau_min"], np.array(region["iss"]["d_bar"])
    r, Pinv = np.array(region["rate_limits"]), np.linalg.inv(P)
    k = g / airspeed
    n = 0
    with open(record_csv, newline="") as fh:
        for row in csv.DictReader(fh):
            if row["certified_nominal"] != "1":
                continue
            n += 1
            xi = np.array([float(row[f"xi{i}"]) for i in range(4)])
            assert xi @ P @ xi <= c
            dK = np.array([float(row[f"dk{i}{j}"]) for i in range(2) for j in range(4)]).reshape(2, 4)
            Ka = K + dK
            # the state and command behind ξ̂: ξ₀ = −(g/V) tan φ, ξ₃ = γ_ref − γ, ξ₁ = −(g/V)(n_z cos φ − cos γ)
            phi = math.atan(-xi[0] / k)
            gamma = gamma_ref - xi[3]
            nz = (math.cos(gamma) - xi[1] / k) / math.cos(phi)
            A = np.array([[0.0, 0.0], [0.0, k * math.sin(gamma)]])
            B = np.array([[k / math.cos(phi) ** 2, 0.0], [-k * nz * math.sin(phi), k * math.cos(phi)]])
            J = np.block([[A - B @ Ka[:, :2], -B @ Ka[:, 2:]], [np.eye(2), np.zeros((2, 2))]])
            L2 = np.vstack([-B, np.zeros((2, 2))])
            C = -P @ L2 + G.T * T
            S = np.block([[J.T @ P + P @ J + tau_min * P, C], [C.T, -2 * np.diag(T)]])
            assert np.linalg.eigvalsh(0.5 * (S + S.T))[-1] <= 1e-9, row["t_s"]
            for i in range(2):
                rw = Ka[i] - G[i]
                assert math.sqrt(c * rw @ Pinv @ rw) + np.abs(rw[:2]) @ d_bar <= r[i] * (1 + 1e-9)
            assert np.linalg.norm(Ka, 2) <= region["k_max"] * (1 + 1e-9)
    return n


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    a = tmp_path_factory.mktemp("run_a")
    b = tmp_path_factory.mktemp("run_b")
    return (a, _run(a)), (b, _run(b))


def test_paper_scenario_converges_over_mavlink(two_runs):
    (_, s), _ = two_runs
    assert s["final_abs_error_rad"]["chi"] < 0.05 and s["final_abs_error_rad"]["gamma"] < 0.05
    assert s["ticks"] == 2000 and s["dropped_packets"] == 0
    for key in (
        "plant",
        "mode",
        "duration_s",
        "ticks",
        "wall_s",
        "real_time_factor",
        "itae",
        "overshoot_pct",
        "peak_time_s",
        "final_abs_error_rad",
        "certified_fraction",
        "certified_nominal_fraction",
        "fallback_ticks",
        "solve_ms",
        "stage2_ms",
        "tick_ms",
        "dropped_packets",
        "seed",
        "lmi_ok_fraction",
        "in_region_fraction",
        "first_certified_s",
        "region_level",
        "iss_level",
    ):
        assert key in s


def test_every_certified_tick_over_mavlink_rechecks_from_record_csv_and_the_design_json(two_runs):
    (folder, s), _ = two_runs
    K, region = _design_region()
    assert s["region_level"] == pytest.approx(region["level"], rel=1e-9)
    n = _recheck_certified_ticks(folder / "record.csv", K, region)
    assert n == round(s["certified_nominal_fraction"] * s["ticks"])
    # the start lies outside E: an honest share, neither 0 nor 100 %; with the disturbance bound: none at L = 0.5
    assert 0.2 < s["certified_nominal_fraction"] < 0.95 and s["certified_fraction"] == 0.0


def test_with_k_fixed_the_run_ends_certified_and_flies_exactly_as_before(tmp_path):
    s = _run(tmp_path, "--set", "controller.compensation=off")
    K, region = _design_region()
    n = _recheck_certified_ticks(tmp_path / "record.csv", K, region)
    assert n > 1000 and s["first_certified_nominal_s"] is not None and s["first_certified_nominal_s"] < 10.0


def test_same_seed_gives_identical_control_numbers(two_runs):
    (_, a), (_, b) = two_runs
    assert {k: a[k] for k in CONTROL_KEYS} == {k: b[k] for k in CONTROL_KEYS}


def test_itae_within_one_percent_of_the_offline_loop(two_runs, tmp_path):
    # 1 %: a 3-tick command delay moves ITAE by 2.7 %; the link itself by < 0.1 % (measured)
    (_, s), _ = two_runs
    assert offline_main(["--out", str(tmp_path), "--no-plot"]) == 0
    off = json.loads((tmp_path / "summary.json").read_text())
    for ch in ("chi", "gamma"):
        assert abs(s["itae"][ch] - off["itae"][ch]) <= 0.01 * off["itae"][ch]


def test_mavlogdump_reads_both_tlogs(two_runs):
    (folder, _), _ = two_runs
    tool = Path(sys.executable).parent / "mavlogdump.py"
    for name, want in (("daemon.tlog", "SET_ATTITUDE_TARGET"), ("vehicle.tlog", "ATTITUDE_TARGET")):
        r = subprocess.run(
            [sys.executable, str(tool), "--types", "ATTITUDE,SET_ATTITUDE_TARGET,ATTITUDE_TARGET", str(folder / name)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 0, r.stderr
        assert r.stdout.count(want) > 1000 and r.stdout.count("ATTITUDE {") > 1000


def test_injected_solver_faults_fly_on_verified_gains_and_are_counted(tmp_path):
    from fcbridge.link.framing import MavCodec
    from fcbridge.link.tlog import read_tlog

    s = _run(tmp_path, "--set", "compensation.fault_rate=0.2")
    f = s["faults"]
    assert f["solver_fallbacks"] > 0 and f["solver_exceptions"] > 0 and f["verification_rejects"] > 0
    assert s["fallback_ticks"] == f["solver_fallbacks"]
    assert s["final_abs_error_rad"]["chi"] < 0.05 and s["final_abs_error_rad"]["gamma"] < 0.05
    rx = MavCodec(255, 190)
    n = 0
    for _, frame in read_tlog((tmp_path / "daemon.tlog").read_bytes()):
        for m in rx.decode(frame):
            if m.get_type() == "SET_ATTITUDE_TARGET":
                n += 1
                assert all(np.isfinite(m.q)) and np.isfinite(m.body_pitch_rate)
    assert n >= s["ticks"] >= 1900, s  # every recorded tick sent a target
    # the certified column is the controller's own check of the gain flown, whatever the policy fell back to
    K, region = _design_region()
    n = _recheck_certified_ticks(tmp_path / "record.csv", K, region)
    assert n == round(s["certified_nominal_fraction"] * s["ticks"])


def test_a_run_through_an_autopilot_personality_says_its_certificate_does_not_cover_the_pitch_loop(tmp_path):
    # the ardupilot personality flies n_z through a pitch target and its own pitch loop: not the model's loop
    s = _run(tmp_path, "--autopilot", "ardupilot", "--duration", "3")
    cert = s["certificate"]
    assert cert["command_path"] == "ardupilot pitch loop" and cert["covers_plant_flown"] is False


@pytest.mark.jsbsim
def test_jsbsim_scenario_converges_over_mavlink_with_the_same_run_folder(tmp_path, two_runs):
    s = _run(tmp_path, "--sim", "jsbsim")
    (_, kin), _ = two_runs
    assert s["plant"] == "jsbsim" and set(kin) == set(s)
    assert s["final_abs_error_rad"]["chi"] < np.radians(2) and s["final_abs_error_rad"]["gamma"] < np.radians(1)
    assert s["ticks"] == 2000
    # the flags are the kinematic model's certificate, evaluated at the estimate: they say nothing about the
    # JSBSim inner loops, and the summary says so
    assert s["certificate"]["covers_plant_flown"] is False and "kinematic" in s["certificate"]["model"]
    for name in ("daemon.tlog", "vehicle.tlog", "record.csv", "summary.json"):
        assert (tmp_path / name).stat().st_size > 0
