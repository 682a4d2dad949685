"""Tests for the fcbridge CLI: design JSON (paper and sound), config show, errors and exit codes."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fcbridge.gains import load_gains
from fcbridge.plant import FixedWingKinematic

pytestmark = pytest.mark.loopback  # every test runs the command line as a child process


def _fcb(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "fcbridge.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=120
    )


def test_design_paper_json_reports_no_negative_lambda_with_reason(tmp_path):
    r = _fcb("design", "--mode", "paper", "--json", "--gains-out", str(tmp_path / "g.json"))
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["mode"] == "paper" and doc["lambda"] >= -1e-6 and not doc["negative_lambda_exists"]
    assert "identically zero" in doc["zero_block_reason"]
    assert doc["certificate_ok"] is False
    assert len(doc["K"]) == 2 and len(doc["K"][0]) == 4


def test_design_sound_json_certifies_and_writes_loadable_gains(tmp_path):
    out = tmp_path / "gains.json"
    r = _fcb("design", "--json", "--gains-out", str(out), "--set", "design.k_max=5")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["mode"] == "sound" and doc["alpha"] >= 0.7 and doc["certificate_ok"]
    K, P = np.array(doc["K"]), np.array(doc["P"])
    J = np.block([[-9.81 / 25 * K[:, :2], -9.81 / 25 * K[:, 2:]], [np.eye(2), np.zeros((2, 2))]])
    assert np.linalg.eigvalsh(J.T @ P + P @ J + 2 * doc["alpha"] * P)[-1] <= 1e-6
    assert all(re < 0 for re, _ in doc["eigenvalues"])
    gs = load_gains(out, FixedWingKinematic())
    np.testing.assert_allclose(gs.K, K)


def test_tampered_gains_file_is_rejected(tmp_path):
    out = tmp_path / "gains.json"
    assert _fcb("design", "--gains-out", str(out)).returncode == 0
    doc = json.loads(out.read_text())
    doc["K"] = [[-1, 0, -1, 0], [0, -1, 0, -1]]
    out.write_text(json.dumps(doc))
    from fcbridge.config import ConfigError

    with pytest.raises(ConfigError):
        load_gains(out, FixedWingKinematic())


def test_a_gains_file_nested_too_deeply_is_rejected_cleanly(tmp_path):
    from fcbridge.config import ConfigError

    out = tmp_path / "deep.json"
    out.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ConfigError, match="nests too deeply"):
        load_gains(out, FixedWingKinematic())


def test_config_show_prints_effective_config_with_overrides():
    r = _fcb("config", "show", "--set", "scenario.seed=7")
    assert r.returncode == 0 and "seed = 7" in r.stdout


def test_config_show_prints_a_plants_own_scenario_loadable_again(tmp_path):
    from fcbridge.config import load_config
    from fcbridge.orchestrate.sim_entry import default_scenario

    r = _fcb("config", "show", "--sim", "jsbsim")
    assert r.returncode == 0, r.stderr
    mine = tmp_path / "mine.toml"
    mine.write_text(r.stdout)
    assert load_config(mine) == load_config(default_scenario("jsbsim"))
    assert load_config(mine) != load_config(None)  # not the paper scenario
    assert _fcb("config", "show", "--sim", "kinematic").stdout == _fcb("config", "show").stdout


def test_bad_override_is_a_usage_error_naming_the_key():
    r = _fcb("design", "--set", "design.k_max=-1")
    assert r.returncode == 2 and "design.k_max" in r.stderr


def _first_flight_path_deg(sock, proc, timeout_s: float) -> float:
    """γ of the first GLOBAL_POSITION_INT in flight: the vehicle is armed first (disarmed it reports itself parked)."""
    import math
    import time

    from fcbridge.link.framing import MavCodec

    rx = MavCodec(255, 190)
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end and proc.poll() is None:
        try:
            data, addr = sock.recvfrom(65536)
        except TimeoutError:
            continue
        for m in rx.decode(data):
            if m.get_type() == "HEARTBEAT" and not m.base_mode & 128:
                sock.sendto(rx.encode(rx.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)), addr)
            if m.get_type() == "GLOBAL_POSITION_INT" and (m.vx, m.vy, m.vz) != (0, 0, 0):
                return math.degrees(math.atan2(-m.vz, math.hypot(m.vx, m.vy)))
    raise AssertionError("no GLOBAL_POSITION_INT from the vehicle")


@pytest.mark.jsbsim
@pytest.mark.loopback
@pytest.mark.parametrize("plant, gamma0_deg", [("jsbsim", 4.0), ("kinematic", 45.0)])
def test_sim_without_config_flies_the_plants_own_scenario(tmp_path, plant, gamma0_deg):
    # `fcbridge sim --plant jsbsim` used to fly the paper's γ0 = 45° instead of its own scenario
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(0.5)
        gcs = f"udpout:127.0.0.1:{sock.getsockname()[1]}"
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "fcbridge.cli",
                "sim",
                "--plant",
                plant,
                "--realtime",
                "--listen",
                "udpin:127.0.0.1:0",
                "--gcs",
                gcs,
                "--duration",
                "20",
            ],
            cwd=tmp_path,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            gamma = _first_flight_path_deg(sock, proc, 60.0)
        finally:
            proc.terminate()
            _, err = proc.communicate(timeout=30)
    assert gamma == pytest.approx(gamma0_deg, abs=1.0), err[-500:]


def test_cli_plant_choices_are_the_registry(tmp_path):
    from sim.plants.registry import plant_names

    r = _fcb("sim", "--help")
    assert r.returncode == 0
    assert "{" + ",".join(plant_names()) + "}" in r.stdout
    r = _fcb("run", "--sim", "no-such-plant")
    assert r.returncode == 2 and "invalid choice" in r.stderr


@pytest.mark.jsbsim
def test_offline_run_flies_the_chosen_plant_from_its_own_scenario(tmp_path):
    r = _fcb(
        "run", "--sim", "jsbsim", "--offline", "--out", str(tmp_path), "--no-plot", "--duration", "3", cwd=tmp_path
    )
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["plant"] == "jsbsim-offline" and s["ticks"] == 300
    rec = np.genfromtxt(tmp_path / "record.csv", delimiter=",", names=True)
    # the jsbsim scenario starts at γ0 = 4°, not the paper's 45°
    assert np.degrees(rec["flight_path_rad"][0]) == pytest.approx(4.0, abs=1.0)


def _region_recheck(region: dict, K: np.ndarray, g: float = 9.81) -> None:
    """Re-check every LMI of a design JSON's region with numpy and the plant equations alone."""
    P, T, G, c = np.array(region["P"]), np.array(region["T"]), np.array(region["G"]), region["level"]
    r = np.array(region["rate_limits"])
    H = np.array(region["value_constraints"]["rows"])
    b = np.array(region["value_constraints"]["bounds"])
    d_bar = np.array(region["iss"]["d_bar"])
    assert np.all(np.linalg.eigvalsh(P) > 0) and np.all(T > 0) and c > 0
    Pinv = np.linalg.inv(P)
    for i in range(2):
        row = K[i] - G[i]
        assert np.sqrt(c * row @ Pinv @ row) + np.abs(row[:2]) @ d_bar <= r[i] * (1 + 1e-9)
    for h, bj in zip(H, b):
        assert np.sqrt(c * h @ Pinv @ h) <= bj * (1 + 1e-9)
    for v in region["vertices"]:
        k = g / v["airspeed_m_s"]
        # χ̇ = g tan φ / V, γ̇ = g (n_z cos φ − cos γ) / V differentiated: A, B at the corner
        A = np.array([[0.0, 0.0], [0.0, k * v["sin_gamma"]]])
        B = np.array([[k * v["sec2_phi"], 0.0], [-k * v["nz_sin_phi"], k * v["cos_phi"]]])
        J = np.block([[A - B @ K[:, :2], -B @ K[:, 2:]], [np.eye(2), np.zeros((2, 2))]])
        L2 = np.vstack([-B, np.zeros((2, 2))])
        C = -P @ L2 + G.T * T
        S = np.block([[J.T @ P + P @ J + region["beta"] * P, C], [C.T, -2 * np.diag(T)]])
        assert np.linalg.eigvalsh(0.5 * (S + S.T))[-1] <= 1e-9


def test_design_sound_json_region_rechecks_with_numpy_from_the_json_alone(tmp_path):
    r = _fcb("design", "--json", "--gains-out", str(tmp_path / "g.json"))
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    region = doc["region"]
    assert region["exists"] and region["check_ok"] and len(region["vertices"]) == 16
    K = np.array(doc["K"])
    _region_recheck(region, K)
    # the paper start lies outside E, and the JSON says how far the largest region reaches
    assert region["start"]["inside"] is False and 0 < region["start"]["scale"] < 1
    assert region["iss"]["level"] == pytest.approx(region["iss"]["mu"] * sum(d * d for d in region["iss"]["d_bar"]))
    assert region["iss"]["inside"] == (region["iss"]["level"] <= region["level"])
    # the gains file carries the same region, re-checked on load
    gs = load_gains(tmp_path / "g.json", FixedWingKinematic())
    assert gs.region is not None and gs.region.level == pytest.approx(region["level"])


def test_a_perturbed_region_fails_the_json_recheck(tmp_path):
    r = _fcb("design", "--json", "--gains-out", "")
    region = json.loads(r.stdout)["region"]
    K = np.array(json.loads(r.stdout)["K"])
    bigger = dict(region, level=1.05 * region["level"])  # one inclusion or value row is tight
    with pytest.raises(AssertionError):
        _region_recheck(bigger, K)
    faster = dict(region, beta=region["beta_star"] * 1.2)  # beyond β* no common certificate exists
    with pytest.raises(AssertionError):
        _region_recheck(faster, K)


def test_design_says_when_no_region_contains_the_start_and_how_large_the_largest_is():
    r = _fcb("design", "--gains-out", "")
    assert r.returncode == 0, r.stderr
    assert "NO region containing the scenario's start" in r.stdout and "% of the way to ξ₀" in r.stdout
    assert "it would stay inside for d̄ ≤" in r.stdout


def test_a_gains_file_whose_region_was_tampered_with_is_rejected(tmp_path):
    out = tmp_path / "gains.json"
    assert _fcb("design", "--gains-out", str(out)).returncode == 0
    doc = json.loads(out.read_text())
    doc["region"]["level"] *= 1.05
    out.write_text(json.dumps(doc))
    from fcbridge.config import ConfigError

    with pytest.raises(ConfigError, match="region"):
        load_gains(out, FixedWingKinematic())


def test_design_says_so_when_no_region_exists_at_all():
    # d̄ = L/2 = 0.5 rad/s: Kp d̄ alone exceeds the roll-rate limit, so the sector rows cannot hold
    args = ("--set", "scenario.disturbance_level=1.0", "--set", "scenario.airspeed_m_s=18", "--gains-out", "")
    r = _fcb("design", "--json", *args)
    assert r.returncode == 0, r.stderr
    region = json.loads(r.stdout)["region"]
    assert region["exists"] is False and not region["check_ok"] and region["status"] == "no_level"
    # the report gives the reason, not only the status
    text = _fcb("design", *args).stdout
    assert "region: NONE (no_level)" in text and "leaves no sector region" in text, text


def test_a_file_region_checked_on_fewer_vertices_than_the_envelope_is_replaced(tmp_path):
    from fcbridge.config import load_config
    from fcbridge.gains import resolve_gains

    out = tmp_path / "gains.json"
    assert _fcb("design", "--gains-out", str(out)).returncode == 0
    doc = json.loads(out.read_text())
    beta = doc["region"]["beta"]
    # 1.5 β holds at the first corner (sec²φ = 1 there) but not on the whole envelope
    doc["region"]["vertices"] = doc["region"]["vertices"][:1]
    doc["region"]["beta"] = 1.5 * beta
    out.write_text(json.dumps(doc))
    cfg = load_config(None, ["controller.gains=file", f"controller.gains_file={out}"])
    gs = load_gains(out, FixedWingKinematic())
    assert gs.region.beta == pytest.approx(1.5 * beta)  # it does pass on the vertex it names
    gs = resolve_gains(cfg)
    assert gs.region is not None and gs.region.beta == pytest.approx(beta, rel=1e-6)  # redesigned
    assert gs.region_vertices.shape == (16, 5)


def test_design_writes_no_file_unless_asked(tmp_path):
    # it used to drop gains.json into whatever directory it was run from
    r = _fcb("design", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert list(tmp_path.iterdir()) == []
    assert json.loads(r.stdout)["gains_file"] is None


@pytest.mark.parametrize(
    "make_args",
    [
        lambda d: ["run", "--no-plot", "--out", str(d / "a-file")],  # a file where the run folder should be
        lambda d: ["run", "--no-plot", "--out", str(d / "a-file" / "run")],  # a folder under a file
        lambda d: ["run", "--no-plot", "--out", str(d / "run"), "--summary-json", str(d)],  # a folder, not a file
        lambda d: ["run", "--no-plot", "--out", str(d / "run"), "--summary-json", str(d / "a-file" / "s.json")],
        lambda d: ["design", "--gains-out", str(d)],
        lambda d: ["design", "--gains-out", str(d / "a-file" / "gains.json")],
        lambda d: ["sweep", "--config", "config/sweep.toml", "--out", str(d / "a-file")],
        lambda d: ["daemon", "--heartbeat-wait", "1", "--tlog", str(d)],
        lambda d: ["daemon", "--heartbeat-wait", "1", "--out", str(d / "a-file")],
        lambda d: ["sim", "--listen", "udpin:127.0.0.1:0", "--gcs", "none", "--tlog", str(d / "a-file" / "t.tlog")],
    ],
    ids=[
        "run-out-file",
        "run-out-under-file",
        "summary-json-folder",
        "summary-json-under-file",
        "gains-out-folder",
        "gains-out-under-file",
        "sweep-out-file",
        "daemon-tlog-folder",
        "daemon-out-file",
        "sim-tlog-under-file",
    ],
)
def test_an_output_path_that_cannot_be_written_is_one_line_before_any_work(tmp_path, make_args):
    (tmp_path / "a-file").write_text("not a folder\n")
    root = Path(__file__).resolve().parents[1]
    r = _fcb(*make_args(tmp_path), cwd=root)
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
    last = r.stderr.strip().splitlines()[-1]
    assert str(tmp_path) in last and ("folder" in last or "file" in last), last
    # refused before anything flew or was designed: no run folder, no vehicle log, the file untouched
    assert not (tmp_path / "run").exists()
    assert (tmp_path / "a-file").read_text() == "not a folder\n"


def _limited_memory() -> None:
    # a child that reads /dev/zero without end must fail here, not take the test machine's memory
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))


@pytest.mark.skipif(not Path("/dev/zero").exists(), reason="needs /dev/zero")
@pytest.mark.parametrize(
    "make_args, named",
    [
        (lambda d: ["config", "show", "--config", "/dev/zero"], "larger than"),
        (lambda d: ["sweep", "--config", "/dev/zero"], "larger than"),
        (
            lambda d: [
                "run",
                "--no-plot",
                "--out",
                str(d / "r"),
                "--set",
                "controller.gains=file",
                "--set",
                "controller.gains_file=/dev/zero",
            ],
            "larger than",
        ),
        (lambda d: ["daemon", "--heartbeat-wait", "1", "--signing-passphrase-file", "/dev/zero"], "larger than"),
        (lambda d: ["verify", str(_folder_with(d, "design.json"))], "larger than"),
        (lambda d: ["verify", str(_folder_with(d, "record.csv"))], "not a regular file"),
        (lambda d: ["sweep", "--config", "config/sweep.toml", "--out", str(_sweep_out_with_zero_table(d))], "regular"),
    ],
    ids=["config", "sweep-file", "gains-file", "passphrase", "design-json", "record-csv", "sweep-table"],
)
def test_an_input_file_that_never_ends_is_refused_with_one_line(tmp_path, make_args, named):
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run(
        [sys.executable, "-m", "fcbridge.cli", *make_args(tmp_path)],
        capture_output=True,
        text=True,
        cwd=root,
        timeout=120,
        preexec_fn=_limited_memory,
    )
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr and named in r.stderr.strip().splitlines()[-1], r.stderr[-2000:]


def _folder_with(tmp_path, name):
    """A run folder of the default scenario's design (design.json, record.csv) with `name` pointing at /dev/zero."""
    folder = tmp_path / "run"
    assert _fcb("run", "--offline", "--no-plot", "--duration", "0.2", "--out", str(folder)).returncode == 0
    (folder / name).unlink()
    (folder / name).symlink_to("/dev/zero")
    return folder


def _sweep_out_with_zero_table(tmp_path):
    """A sweep folder of this build whose results.csv (the table a sweep resumes from) points at /dev/zero."""
    from sim.sweep.build import build_identity, claim_out_folder

    out = tmp_path / "sweep"
    claim_out_folder(out, build_identity())
    (out / "results.csv").symlink_to("/dev/zero")
    return out


@pytest.mark.parametrize("where", ["override", "file"])
def test_an_integer_past_pythons_digit_limit_is_a_config_error(tmp_path, where):
    # tomllib reads it with int(), which refuses more than 4300 digits with a plain ValueError (not TOML's own)
    digits = "9" * 5000
    if where == "override":
        r = _fcb("config", "show", "--set", f"scenario.seed={digits}")
    else:
        (tmp_path / "big.toml").write_text(f"[scenario]\nseed = {digits}\n")
        r = _fcb("config", "show", "--config", str(tmp_path / "big.toml"))
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert "ConfigError" in r.stderr and "digits" in r.stderr.strip().splitlines()[-1]
