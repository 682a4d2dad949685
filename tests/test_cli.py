"""Tests for the fcbridge CLI: design JSON (paper and sound), config show, errors and exit codes."""

import json
import subprocess
import sys

import numpy as np
import pytest

from fcbridge.gains import load_gains
from fcbridge.plant import FixedWingKinematic


def _fcb(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "fcbridge.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=120)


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


def test_config_show_prints_effective_config_with_overrides():
    r = _fcb("config", "show", "--set", "scenario.seed=7")
    assert r.returncode == 0 and "seed = 7" in r.stdout


def test_bad_override_is_a_usage_error_naming_the_key():
    r = _fcb("design", "--set", "design.k_max=-1")
    assert r.returncode == 2 and "design.k_max" in r.stderr
