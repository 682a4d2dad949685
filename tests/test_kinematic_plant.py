"""The kinematic aircraft's float RK4 is the array form of rk4_step with FixedWingKinematic.f, double for double."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcbridge.plant import FixedWingKinematic
from fcbridge.units import wrap_angle
from sim.plants.aircraft import AttitudeCommand
from sim.plants.kinematic import KinematicAircraft, KinematicAircraftConfig, rk4_step


def _array_step(model: FixedWingKinematic, x: np.ndarray, pos: np.ndarray, u: np.ndarray, d: np.ndarray, dt: float):
    """The step as arrays: s = (χ, γ, north, east, down), ṡ = (f(x, u) + d, V (cos γ cos χ, cos γ sin χ, −sin γ))."""
    V = model.airspeed_m_s

    def dyn(s: np.ndarray) -> np.ndarray:
        xdot = model.f(s[:2], u) + d
        cg = math.cos(s[1])
        return np.array([xdot[0], xdot[1], V * cg * math.cos(s[0]), V * cg * math.sin(s[0]), -V * math.sin(s[1])])

    s = rk4_step(dyn, np.concatenate([x, pos]), dt)
    return s, model.f(s[:2], u) + d


@pytest.mark.parametrize("seed", [1, 7, 12345])
def test_step_is_the_array_rk4_bit_for_bit(seed: int) -> None:
    cfg = KinematicAircraftConfig(disturbance_level=0.8, seed=seed)
    ac = KinematicAircraft(cfg)
    model = ac.model
    rng = np.random.default_rng(seed)  # the aircraft's own draws, replayed for the reference
    cmd_rng = np.random.default_rng(seed + 1)
    st = ac.state()
    x = np.array([st.course_rad, st.flight_path_rad])
    x[0] = cfg.course0_rad  # the course is integrated unwrapped; the state reports it wrapped
    pos = np.array([st.north_m, st.east_m, st.down_m])
    u_prev = np.array([st.roll_rad, st.load_factor])
    for _ in range(300):
        u = np.array([cmd_rng.uniform(-1.2, 1.2), cmd_rng.uniform(-1.0, 3.5)])
        dt = float(cmd_rng.choice([0.01, 0.002, 0.02]))
        d = rng.uniform(-0.4, 0.4, size=2)
        s_ref, xdot_end = _array_step(model, x, pos, u, d, dt)
        st = ac.step(AttitudeCommand(roll_rad=float(u[0]), load_factor=float(u[1]), airspeed_m_s=25.0), dt)
        np.testing.assert_array_equal(ac.last_disturbance, d)
        assert st.flight_path_rad == s_ref[1] and st.pitch_rad == s_ref[1]
        assert st.course_rad == wrap_angle(float(s_ref[0]))
        assert (st.north_m, st.east_m, st.down_m) == tuple(s_ref[2:])
        assert st.pitch_rate_rad_s == xdot_end[1] and st.yaw_rate_rad_s == xdot_end[0]
        assert st.roll_rate_rad_s == (u[0] - u_prev[0]) / dt
        assert (st.roll_rad, st.load_factor) == (u[0], u[1])
        x, pos, u_prev = s_ref[:2], s_ref[2:], u


def test_step_without_disturbance_holds_course_rate() -> None:
    ac = KinematicAircraft(KinematicAircraftConfig(disturbance_level=0.0, roll0_rad=0.0))
    st = ac.step(AttitudeCommand(roll_rad=0.3, load_factor=1.0, airspeed_m_s=25.0), 0.01)
    model = ac.model
    assert st.yaw_rate_rad_s == model.gravity_m_s2 / model.airspeed_m_s * float(np.tan(0.3))
    np.testing.assert_array_equal(ac.last_disturbance, np.zeros(2))


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_step_refuses_non_finite_command(bad: float) -> None:
    ac = KinematicAircraft(KinematicAircraftConfig())
    with pytest.raises(ValueError, match="non-finite"):
        ac.step(AttitudeCommand(roll_rad=bad, load_factor=1.0, airspeed_m_s=25.0), 0.01)
    with pytest.raises(ValueError, match="non-finite"):
        ac.step(AttitudeCommand(roll_rad=0.0, load_factor=bad, airspeed_m_s=25.0), 0.01)


def _body_axes(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """The body-to-NED rotation of the Euler angles (yaw ψ, pitch θ, roll φ: ZYX); columns are the body axes."""
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


@pytest.mark.parametrize("load_factor", [2.5, 3.0])
def test_a_loop_is_reported_as_the_flown_velocity_and_orientation(load_factor: float) -> None:
    # pulling n_z > 1 from a steep climb takes the model's γ over the vertical and round a loop: every reported
    # state keeps |γ| ≤ π/2, χ and γ of the velocity, and an Euler triple whose orientation moves continuously
    ac = KinematicAircraft(
        KinematicAircraftConfig(airspeed_m_s=14.0, flight_path0_rad=1.2, roll0_rad=0.1, disturbance_level=0.0)
    )
    cmd = AttitudeCommand(roll_rad=0.1, load_factor=load_factor, airspeed_m_s=14.0)
    st = ac.state()
    R_prev, inverted, upright_again = _body_axes(st.roll_rad, st.pitch_rad, st.yaw_rad), 0, 0
    for _ in range(700):
        st = ac.step(cmd, 0.01)
        assert abs(st.flight_path_rad) <= math.pi / 2 and st.pitch_rad == st.flight_path_rad
        v = np.array([st.v_north_m_s, st.v_east_m_s, st.v_down_m_s])
        assert st.flight_path_rad == pytest.approx(math.atan2(-v[2], math.hypot(v[0], v[1])), abs=1e-9)
        if math.hypot(v[0], v[1]) > 1e-3:
            assert math.cos(st.course_rad - math.atan2(v[1], v[0])) == pytest.approx(1.0, abs=1e-9)
        R = _body_axes(st.roll_rad, st.pitch_rad, st.yaw_rad)
        np.testing.assert_allclose(R[:, 0], v / np.linalg.norm(v), atol=1e-9)  # nose along the velocity (α = β = 0)
        assert np.max(np.abs(R - R_prev)) < 0.1  # no jump where the Euler triple flips
        R_prev = R
        inverted += abs(st.roll_rad) > math.pi / 2
        upright_again += inverted > 0 and abs(st.roll_rad) < math.pi / 2
        assert st.yaw_rad == st.course_rad and st.load_factor == load_factor
    assert inverted > 0 and upright_again > 0  # over the top inverted, and out of the loop upright
