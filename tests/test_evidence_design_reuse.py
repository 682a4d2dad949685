"""fcbridge.control.region.design: one compiled region problem serves every design of its shape, and a design
solved on the reused problem is the design a freshly compiled problem gives (bit for bit), never the previous
case's; the parameters of a case reach every constraint (a changed V, start or limit changes the design)."""

import numpy as np

from fcbridge.config import apply_overrides, config_from_dict
from fcbridge.control.region import design
from fcbridge.gains import _resolve_gains, envelope_from_config, region_settings_from_config, start_xi


def _inputs(*overrides):
    config = config_from_dict(apply_overrides({}, list(overrides)))
    gains = _resolve_gains(config, "design")
    return gains.K, envelope_from_config(config), region_settings_from_config(config), start_xi(config)


def _same(a, b):
    ra, rb = a.region, b.region
    return (
        a.status == b.status
        and np.array_equal(ra.P, rb.P)
        and np.array_equal(ra.T, rb.T)
        and np.array_equal(ra.G, rb.G)
        and ra.level == rb.level
        and ra.mu == rb.mu
        and ra.mu_split == rb.mu_split
        and a.beta_star == b.beta_star
        and a.start_scale == b.start_scale
    )


def test_a_reused_problem_gives_the_fresh_design_and_never_the_previous_cases():
    cases = [
        _inputs(),
        _inputs("scenario.airspeed_m_s=30.0", "certificate.airspeed_max_m_s=32.0"),
        _inputs("scenario.course0_deg=20.0", "limits.roll_max_deg=50.0"),
    ]
    fresh = []
    for case in cases:
        design._compiled.cache_clear()
        fresh.append(design.design_region(*case))
    design._compiled.cache_clear()
    reused = [design.design_region(*case) for case in cases + cases[:1]]
    assert design._compiled.cache_info().misses == len(
        {(c[0].shape, len(design.envelope_vertices(c[1]))) for c in cases}
    )
    for want, got in zip(fresh + fresh[:1], reused):
        assert want.region is not None and _same(want, got)
    for i in range(len(cases)):
        for j in range(i):
            assert not np.array_equal(fresh[i].region.P, fresh[j].region.P), (i, j)


def test_the_design_still_passes_its_own_numpy_check():
    res = design.design_region(*_inputs("scenario.airspeed_m_s=24.0"))
    assert res.check_ok and res.region is not None
    ok, worst = design.region_checks(
        res.region, _inputs("scenario.airspeed_m_s=24.0")[0], res.vertices, res.region.beta
    )
    assert ok and worst <= 1e-9
    # ISS computed once, for the pass that was kept: finite and consistent with its own d̄ scale
    assert np.isfinite(res.region.mu) and np.isfinite(res.region.mu_split) and res.region.iss_beta > 0
