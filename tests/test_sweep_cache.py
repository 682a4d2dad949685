"""sim.sweep.design_cache: a design is reused only for identical design inputs (changing one gives a new design,
never a stale one), a torn file is recomputed, and a sweep writes the same results.csv bytes with the cache, without
it, and resumed from a folder whose cache holds every design."""

from pathlib import Path

import numpy as np
import pytest

from fcbridge.config import apply_overrides, config_from_dict
from fcbridge.gains import resolve_gains
from sim import sweep
from sim.sweep.design_cache import CACHE_FOLDER, DesignCache, design_key
from support.sweep_files import read_table, write_sweep

ROOT = Path(__file__).resolve().parents[1]
BASE = (ROOT / "config" / "paper.toml").as_posix()

SMALL = f"""
[sweep]
base = "{BASE}"
seed = 3
samples = 2
variants = ["sound_K", "sound_K+online_dK", "decoupled_PID"]

[set.scenario]
duration_s = 1.0

[random.scenario]
course0_deg = [-90.0, 90.0]
airspeed_m_s = [20.0, 30.0]
"""


def _config(*overrides):
    return config_from_dict(apply_overrides({}, list(overrides)))


def test_the_key_changes_with_every_design_input_and_not_with_the_disturbance_seed():
    base = design_key(_config(), "design")
    assert design_key(_config("scenario.seed=99", "scenario.duration_s=3.0"), "design") == base
    for changed in (
        "scenario.airspeed_m_s=27.5",
        "limits.roll_max_deg=50.0",
        "design.k_max=4.0",
        "scenario.course0_deg=10.0",
        "scenario.disturbance_level=0.25",
    ):
        assert design_key(_config(changed), "design") != base, changed
    assert design_key(_config(), "lqr") != base


def test_a_changed_input_gets_a_new_design_and_an_unchanged_one_the_same(tmp_path):
    cache = DesignCache(tmp_path)
    a = cache.gains(_config("scenario.airspeed_m_s=22.0"), "decoupled")
    b = cache.gains(_config("scenario.airspeed_m_s=31.0"), "decoupled")
    assert not np.array_equal(a.K, b.K)  # the PID's gains scale with V: a stale design would repeat a's K
    fresh = resolve_gains(_config("scenario.airspeed_m_s=31.0"), "decoupled")
    assert np.array_equal(b.K, fresh.K) and np.array_equal(b.region.P, fresh.region.P)
    assert (cache.hits, cache.misses) == (0, 2) and len(list(tmp_path.glob("*.pickle"))) == 2
    # a new process (a new cache on the same folder) reads the file: the same arrays, bit for bit
    again = DesignCache(tmp_path).gains(_config("scenario.airspeed_m_s=22.0", "scenario.seed=5"), "decoupled")
    assert np.array_equal(again.K, a.K) and np.array_equal(again.region.P, a.region.P)


def test_a_torn_or_foreign_cache_file_is_recomputed(tmp_path):
    config = _config("scenario.airspeed_m_s=24.0")
    path = tmp_path / f"{design_key(config, 'decoupled')}.pickle"
    path.write_bytes(b"\x80\x05not a pickle")
    cache = DesignCache(tmp_path)
    gains = cache.gains(config, "decoupled")
    assert cache.misses == 1 and np.array_equal(gains.K, resolve_gains(config, "decoupled").K)
    assert DesignCache(tmp_path).gains(config, "decoupled").K.tobytes() == gains.K.tobytes()


class _Runs:
    """A pickle that, loaded by pickle.load, would run a shell command (it writes the marker file)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        import os

        return (os.system, (f"touch {self.marker}",))


def test_a_cache_file_naming_anything_but_a_gain_set_is_never_run_only_recomputed(tmp_path):
    # the --out folder is outside input: a planted pickle must not execute
    import pickle

    config = _config("scenario.airspeed_m_s=26.0")
    marker = tmp_path / "ran"
    key = design_key(config, "decoupled")
    (tmp_path / f"{key}.pickle").write_bytes(pickle.dumps({"key": key, "gains": _Runs(marker)}))
    cache = DesignCache(tmp_path)
    gains = cache.gains(config, "decoupled")
    assert not marker.exists(), "the planted pickle ran a command"
    assert cache.misses == 1 and np.array_equal(gains.K, resolve_gains(config, "decoupled").K)


@pytest.mark.loopback
@pytest.mark.timeout(300)
def test_a_sweep_writes_the_same_bytes_with_and_without_the_cache_and_resumed_from_it(tmp_path):
    spec = sweep.load_sweep(write_sweep(tmp_path, SMALL))
    plain = sweep.run_sweep(spec, tmp_path / "plain", workers=2, progress=False, plots=False, design_cache=False)
    cached = sweep.run_sweep(spec, tmp_path / "cached", workers=2, progress=False, plots=False)
    assert plain.errors == cached.errors == 0
    assert not (tmp_path / "plain" / CACHE_FOLDER).exists()
    # 2 cases: sound_K and its online ΔK share one design, decoupled_PID has its own
    assert len(list((tmp_path / "cached" / CACHE_FOLDER).glob("*.pickle"))) == 4
    table = (tmp_path / "plain" / "results.csv").read_bytes()
    assert (tmp_path / "cached" / "results.csv").read_bytes() == table
    (tmp_path / "cached" / "results.csv").unlink()
    resumed = sweep.run_sweep(spec, tmp_path / "cached", workers=1, progress=False, plots=False)
    assert resumed.ran == spec.n_runs and (tmp_path / "cached" / "results.csv").read_bytes() == table
    rows = read_table(tmp_path / "cached" / "results.csv")
    # every applied gain keeps the bound
    assert all(float(r["gain_norm_2_max"]) <= float(r["k_max"]) * (1 + 1e-9) for r in rows)
