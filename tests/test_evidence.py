"""The evidence sweep (config/evidence.toml), reduced to one short case per part (its plan: tests/test_sweep_parts.py): it flies every part
and variant without errors on the local pool, writes the paired statistics, and a Dask LocalCluster gives the
same bytes."""

import csv
import re
from pathlib import Path

import pytest

from sim import sweep

CONFIG = Path(__file__).resolve().parents[1] / "config"


def _reduced(tmp_path: Path) -> Path:
    """config/evidence.toml with one case per part, one calibration case, two PID and one LQR candidate, 1.5 s flights."""
    text = (CONFIG / "evidence.toml").read_text(encoding="utf-8")
    text = re.sub(r"(?m)^samples = \d+", "samples = 1", text)
    text = re.sub(r"(?m)^duration_s = [0-9.]+", "duration_s = 1.5", text)
    text = re.sub(r"(?m)^pid_omega_n = \[.*\]", "pid_omega_n = [0.8]", text)
    text = re.sub(r"(?m)^pid_zeta = \[.*\]", "pid_zeta = [0.9]", text)
    text = re.sub(r"(?m)^lqr_error_max_deg = \[.*\]", "lqr_error_max_deg = [30.0]", text)
    text = re.sub(r'(?m)^base = "([^"]+)"', lambda m: f'base = "{(CONFIG / m.group(1)).as_posix()}"', text)
    path = tmp_path / "evidence.toml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.loopback
@pytest.mark.timeout(900)
def test_the_reduced_evidence_sweep_flies_every_part_and_dask_gives_the_same_bytes(tmp_path):
    spec = sweep.load_sweep(_reduced(tmp_path))
    local = sweep.run_sweep(spec, tmp_path / "local", workers=2, progress=False)
    assert local.errors == 0 and local.ran == len(spec.parts) * len(spec.variants)
    summary = (local.out_dir / "summary.md").read_text(encoding="utf-8")
    assert "Paired against sound_K" in summary
    for part in spec.parts:  # a per-variant table per study (plants differ: never pooled) and a paired table
        assert f"### Study `{part.name}`" in summary and f"### Part `{part.name}`" in summary
    assert "## Online ΔK against its time-mean held fixed" in summary and "Holm p" in summary
    # the autopilot studies fly the cases of the study above them: left out of the pooled rows, and said so
    assert "### Pooled over distinct cases (`kinematic`, `jsbsim`, `jsbsim+turbulence`)" in summary
    assert "`kinematic+autopilot` flies the cases of `kinematic`" in summary
    assert (local.out_dir / "paired.png").stat().st_size > 1000
    # no variant, in any run, applies a gain beyond the bound
    rows = list(csv.DictReader((local.out_dir / "results.csv").open(encoding="utf-8")))
    over = [
        (r["part"], r["variant"], r["gain_norm_2_max"])
        for r in rows
        if float(r["gain_norm_2_max"]) > float(r["k_max"]) * (1 + 1e-9)
    ]
    assert over == []
    dask = sweep.run_sweep(spec, tmp_path / "dask", executor="dask", workers=2, progress=False)
    assert dask.errors == 0
    for name in ("calibration.csv", "calibration.json", "results.csv"):
        assert (dask.out_dir / name).read_bytes() == (local.out_dir / name).read_bytes(), name
