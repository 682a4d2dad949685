"""tools/calibrate_tracking.py flies each candidate's settings, not an objective a variant pins."""

import importlib.util
from pathlib import Path

import pytest

from fcbridge.config import config_from_dict
from sim.closed_loop import VARIANTS, with_overrides

ROOT = Path(__file__).resolve().parents[1]


def _tool():
    spec = importlib.util.spec_from_file_location("calibrate_tracking", ROOT / "tools" / "calibrate_tracking.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("objective", ["cost_to_go", "horizon", "decay"])
@pytest.mark.parametrize("variant", ["sound_K+tracking_dK", "sound_K+online_dK"])
def test_a_candidates_objective_wins_over_the_one_its_variant_pins(variant, objective):
    tool = _tool()
    cand = (f"compensation.objective={objective}", "compensation.tracking_horizon_s=1.5")
    flown = tool.candidate_variant(variant, cand)
    base = VARIANTS[variant]
    assert (flown.name, flown.gains, flown.compensation) == (base.name, base.gains, base.compensation)
    cfg = with_overrides(config_from_dict({}), flown.overrides)
    assert cfg.compensation.objective == objective
    assert cfg.compensation.tracking_horizon_s == 1.5


def test_every_candidate_is_a_valid_override_set():
    tool = _tool()
    assert len(set(tool.CANDIDATES)) == len(tool.CANDIDATES) > 1
    for cand in tool.CANDIDATES:
        cfg = with_overrides(config_from_dict({}), tool.candidate_variant("sound_K+tracking_dK", cand).overrides)
        assert cfg.compensation.objective in ("horizon", "cost_to_go")
