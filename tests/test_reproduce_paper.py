"""Smoke test of tools/reproduce_paper.py: it runs, writes its JSON and figures, and its checks hold."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.loopback, pytest.mark.slow]  # the whole tool, as a child process

ROOT = Path(__file__).resolve().parents[1]


def test_reproduce_paper_writes_results_and_figures(tmp_path):
    r = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "reproduce_paper.py"), "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "results.json").read_text())
    assert set(doc["variants"]) == {
        "paper_K",
        "paper_K+paper_dK_fixed",
        "paper_K+online_dK",
        "sound_K",
        "sound_K+online_dK",
        "decoupled_PID",
    }
    # the strict certificate flag (issue #11): the paper's start lies outside the region, so no variant is
    # certified throughout; the fixed sound K (73 % on the paper seed) is, from about 5 s on; the paper's K
    # has no region at all
    v = doc["variants"]
    assert 0.5 < v["sound_K"]["certified_nominal_fraction"] < 1.0 and v["paper_K"]["certified_nominal_fraction"] == 0.0
    # with the disturbance bound (L = 0.5: the two-channel ISS level exceeds c) no variant is certified
    assert all(v[name]["certified_fraction"] == 0.0 for name in v)
    assert all(doc["checks"]["online_dK_better_than_paper_K"].values())
    for png in ("timeseries.png", "eigenvalues.png"):
        assert (tmp_path / png).stat().st_size > 10_000
