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


def test_the_settings_file_is_toml_the_config_accepts_with_the_best_worst_part():
    import tomllib

    tool = _tool()
    cases = [{"part": p, "seed": s, "itae": 10.0} for p in ("a", "b") for s in (1, 2, 3)]
    ref = {"cases": cases, "certified_mean": 0.0, "certified_nominal_mean": 0.7}
    results = []
    for k, cand in enumerate(tool.CANDIDATES[:3]):
        rows = [dict(r, itae=r["itae"] * (1.0 + (0.01 * k if r["part"] == "a" else -0.02))) for r in cases]
        results.append(
            {"overrides": list(cand), "cases": rows, "parts": tool.part_medians(rows, cases), "admitted": True}
        )
    assert results[1]["parts"] == pytest.approx({"a": 0.01, "b": -0.02})
    best = min(results, key=lambda r: max(r["parts"].values()))
    assert best is results[0]
    text = tool.settings_text("spec.toml", ref, results, best)
    chosen = tomllib.loads(text)["compensation"]
    cfg = with_overrides(
        config_from_dict({}), tuple(f"compensation.{k}={v}" for k, v in chosen.items() if k != "objective")
    )
    assert cfg.compensation.tracking_input_weights == tuple(chosen["tracking_input_weights"])
    assert config_from_dict({"compensation": chosen}).compensation.objective == "horizon"
