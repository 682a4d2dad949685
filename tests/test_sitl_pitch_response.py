"""The n_z → θ outer loop on the pitch response identified on ArduPlane 4.1 SITL (no SITL needed).

The controller's γ channel is the stage-1 PI on −γ; γ follows θ (the SITL's incidence hardly moves over
a step) and a step of the γ reference starts the flight. The design of the config's defaults (k_γ 2,
τ_p 0.5 s: a first-order 0.5 s pitch loop) oscillates on the identified response, as it did on the
SITL; the ArduPlane design settles.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcbridge.daemon.profiles.pitch_loop import ARDUPLANE_FLIGHT_PATH_GAIN, ARDUPLANE_LEAD_S, PitchLoop, PitchLoopConfig
from sim.vehicle.pitch_loop import ARDUPLANE_41_SITL, PitchResponse, PitchResponseModel

V = 22.0
KP, KI = 3.7739 * 25.0 / V, 2.4903 * 25.0 / V  # the stage-1 γ gains (g/V scaling), per rad


def fly(cfg: PitchLoopConfig, seconds: float = 30.0, gamma_ref: float = math.radians(3.0)) -> np.ndarray:
    """(t, γ) of the PI + PitchLoop + identified response, from level flight toward gamma_ref."""
    dt = 0.01
    loop, pitch = PitchLoop(cfg, airspeed_m_s=V), PitchResponse(ARDUPLANE_41_SITL)
    loop.reset(0.0, 0.0)
    gamma, integral, out = 0.0, 0.0, []
    for k in range(round(seconds / dt)):
        e = gamma_ref - gamma
        integral += dt * e
        n = 1.0 + KP * e + KI * integral
        theta_cmd = loop.step(n, 0.0, pitch.pitch_rad, gamma, dt)
        gamma = pitch.step(theta_cmd, dt)  # γ = θ: no incidence change
        out.append((k * dt, gamma))
    return np.array(out)


def oscillation_deg(run: np.ndarray, after_s: float) -> float:
    g = np.degrees(run[run[:, 0] > after_s, 1])
    return float(g.max() - g.min()) / 2.0


def test_the_old_design_oscillates_on_arduplanes_identified_pitch_response():
    run = fly(PitchLoopConfig(flight_path_gain=2.0, pitch_time_constant_s=0.5))
    assert oscillation_deg(run, 15.0) > 1.0


def test_the_arduplane_design_settles_on_its_identified_pitch_response():
    cfg = PitchLoopConfig(flight_path_gain=ARDUPLANE_FLIGHT_PATH_GAIN, pitch_time_constant_s=ARDUPLANE_LEAD_S)
    run = fly(cfg)
    assert oscillation_deg(run, 15.0) < 0.1
    assert np.degrees(run[-1, 1]) == pytest.approx(3.0, abs=0.2)


def test_the_pitch_response_model_delays_lags_and_rate_limits():
    m = PitchResponseModel(gain=1.0, delay_s=0.2, time_constant_s=0.1, rate_max_rad_s=0.5)
    p = PitchResponse(m)
    thetas = [p.step(0.0 if k == 0 else 0.2, 0.01) for k in range(200)]
    assert max(abs(t) for t in thetas[:19]) == 0.0  # nothing before the delay
    assert max(np.diff(thetas)) <= 0.5 * 0.01 + 1e-12  # the rate limit
    assert thetas[-1] == pytest.approx(0.2, abs=1e-3)
    with pytest.raises(ValueError):
        PitchResponseModel(gain=1.0, delay_s=-0.1, time_constant_s=0.1, rate_max_rad_s=1.0)
