"""Tests of the flight-path EKF (fcbridge.estimate.flight_path) on the kinematic simulator."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from fcbridge.estimate import flight_path as fp
from fcbridge.estimate.flight_path.config import EstimatorConfig
from fcbridge.estimate.flight_path.estimator import FlightPathEstimate, FlightPathEstimator, UpdateStatus
from fcbridge.estimate.flight_path.measurement import FlightPathMeasurement, measurement_from_velocity
from fcbridge.plant import FixedWingKinematic
from fcbridge.units import wrap_angle
from sim.plants.aircraft import AircraftState, AttitudeCommand
from sim.plants.kinematic import KinematicAircraft, KinematicAircraftConfig, rk4_step

DT = 0.01
MODEL = FixedWingKinematic()

# A sound velocity-form PI (docs/design.md §3, k_max = 5) and the §1 limits, so the test trajectories are
# the closed-loop ones the daemon flies, with the estimate in the loop.
KP, KI = 3.774, 2.490
U_MIN, U_MAX = np.array([-math.pi / 3, 0.0]), np.array([math.pi / 3, 3.0])
RATE_MAX = np.array([math.pi / 3, 2.0])

# An open-loop turn that stays physical: n_z cos φ = 0.995 has a stable equilibrium at
# γ = −acos(0.995) ≈ −0.1 rad (a gentle descending turn); from γ₀ = 0 the aircraft settles there
# instead of looping through γ = π/2, where the measured (χ, γ) would flip.
TURN_ROLL = 0.4
TURN_NZ = 0.995 / math.cos(TURN_ROLL)
TURN = AttitudeCommand(TURN_ROLL, TURN_NZ, 25.0)
TURN_START = KinematicAircraftConfig(flight_path0_rad=0.0, roll0_rad=TURN_ROLL, load_factor0=TURN_NZ)


def _measure(st: AircraftState, quantise: bool = False, noise: np.ndarray | None = None) -> FlightPathMeasurement:
    v = np.array([st.v_north_m_s, st.v_east_m_s, st.v_down_m_s])
    if quantise:
        v = np.round(v * 100.0) / 100.0  # GLOBAL_POSITION_INT carries cm/s
    if noise is not None:
        v = v + noise
    return measurement_from_velocity(st.time_s, v[0], v[1], v[2], st.roll_rad, st.load_factor)


def _true_x(st: AircraftState) -> np.ndarray:
    return np.array([st.course_rad, st.flight_path_rad])


def _true_rate(st: AircraftState) -> np.ndarray:
    # the simulator reports ẋ at the end of the step just taken: (χ̇, γ̇) = (yaw rate, pitch rate)
    return np.array([st.yaw_rate_rad_s, st.pitch_rate_rad_s])


def _x_error(est: FlightPathEstimate, st: AircraftState) -> np.ndarray:
    return np.array([wrap_angle(est.state[0] - st.course_rad), est.state[1] - st.flight_path_rad])


@dataclass
class Run:
    t: np.ndarray
    x_err: np.ndarray  # (N, 2) estimate − truth, χ wrapped
    rate_err: np.ndarray  # (N, 2)
    meas_err: np.ndarray  # (N, 2) raw measurement − truth
    states: np.ndarray  # (N, 2) estimated x
    rates: np.ndarray  # (N, 2) estimated ẋ
    nis: np.ndarray  # (N,) NIS of each update
    estimator: FlightPathEstimator


def _fly(
    seconds: float = 20.0,
    config: EstimatorConfig | None = None,
    aircraft: KinematicAircraftConfig | None = None,
    quantise: bool = False,
    velocity_noise_m_s: float = 0.0,
    closed_loop: bool = True,
    seed: int = 7,
) -> Run:
    ac = KinematicAircraft(aircraft or KinematicAircraftConfig())
    st = ac.reset()
    est = FlightPathEstimator(ac.model, config)
    rng = np.random.default_rng(seed)
    u = np.array([st.roll_rad, st.load_factor])
    rows = []
    for _ in range(int(round(seconds / DT))):
        noise = rng.normal(0.0, velocity_noise_m_s, 3) if velocity_noise_m_s > 0 else None
        m = _measure(st, quantise, noise)
        e = est.update(m)
        assert e.valid
        meas_err = [wrap_angle(m.course_rad - st.course_rad), m.flight_path_rad - st.flight_path_rad]
        rows.append((st.time_s, *_x_error(e, st), *(e.rate - _true_rate(st)), *meas_err, *e.state, *e.rate, e.nis))
        if closed_loop:
            err = np.array([wrap_angle(-e.state[0]), -e.state[1]])
            u_dot = np.clip(KI * err - KP * e.rate, -RATE_MAX, RATE_MAX)  # u̇ = Ki e + Kp ė, ė = −ẋ̂
            u = np.clip(u + DT * u_dot, U_MIN, U_MAX)
        st = ac.step(AttitudeCommand(u[0], u[1], 25.0), DT)
    a = np.array(rows)
    return Run(a[:, 0], a[:, 1:3], a[:, 3:5], a[:, 5:7], a[:, 7:9], a[:, 9:11], a[:, 11], est)


def _after(run: Run, t0: float) -> np.ndarray:
    return run.t >= t0


# -- tracking ------------------------------------------------------------------------------------


def test_tracks_paper_scenario_noise_free_to_well_below_a_milliradian() -> None:
    run = _fly()
    late = _after(run, 0.2)
    # measured ≈ 1.5e-5 rad max, 6e-6 rms; the requirement is ≲ 1e-3
    assert np.max(np.abs(run.x_err[late])) < 1e-4
    # ẋ̂ follows the true ẋ, which carries the white ±0.25 rad/s disturbance (σ ≈ 0.144 rad/s,
    # the error of the model rate f alone); measured 0.016 rad/s rms
    rate_rms = np.sqrt(np.mean(run.rate_err[late] ** 2, axis=0))
    assert np.all(rate_rms < 0.03)
    assert run.estimator.gated_count == 0 and run.estimator.rejected_count == 0


def test_tracks_with_one_centimetre_per_second_quantisation() -> None:
    run = _fly(quantise=True)
    late = _after(run, 0.2)
    # measured ≈ 2.8e-4 max, 1.2e-4 rms (the quantisation itself is ≈ 1.2e-4 rad rms)
    assert np.max(np.abs(run.x_err[late])) < 1e-3
    assert np.all(np.sqrt(np.mean(run.x_err[late] ** 2, axis=0)) < 3e-4)
    assert np.all(np.sqrt(np.mean(run.rate_err[late] ** 2, axis=0)) < 0.04)
    assert run.estimator.gated_count == 0


def test_tracks_noisy_velocity_and_beats_the_raw_measurement() -> None:
    sigma = 0.05  # m/s per NED component, ≈ 2e-3 rad at 25 m/s
    cfg = EstimatorConfig(course_std_rad=sigma / 25.0, flight_path_std_rad=sigma / 25.0)
    run = _fly(seconds=10.0, config=cfg, velocity_noise_m_s=sigma)
    late = _after(run, 1.0)
    est_rms = np.sqrt(np.mean(run.x_err[late] ** 2, axis=0))
    meas_rms = np.sqrt(np.mean(run.meas_err[late] ** 2, axis=0))
    assert np.all(est_rms < meas_rms)  # measured 1.7e-3 vs 2.0e-3
    assert np.max(np.abs(run.x_err[late])) < 0.01
    assert np.all(np.sqrt(np.mean(run.rate_err[late] ** 2, axis=0)) < 0.2)
    assert np.all(np.isfinite(run.rates))


def test_innovations_are_consistent_on_the_design_disturbance() -> None:
    run = _fly(quantise=True)
    # χ²(2) has mean 2; the bounded uniform disturbance gives ≈ 1.6 with the default tuning, so
    # the covariance-matching factor stays at 1 on the design case
    assert 1.2 < np.mean(run.nis[1:]) < 2.5
    assert run.estimator.process_noise_scale < 1.5


def test_larger_disturbance_raises_process_noise_instead_of_gating() -> None:
    big = KinematicAircraftConfig(disturbance_level=4.0)  # 8× the paper's
    adaptive = _fly(seconds=8.0, aircraft=big, quantise=True)
    late = _after(adaptive, 2.0)
    assert adaptive.estimator.process_noise_scale > 10.0
    assert np.max(np.abs(adaptive.x_err[late])) < 1e-3
    fixed = _fly(seconds=8.0, aircraft=big, quantise=True, config=EstimatorConfig(adaptive_time_constant_s=0.0))
    # without adaptation the same gate throws good samples away and loses track
    assert fixed.estimator.gated_count > 10 * max(1, adaptive.estimator.gated_count)
    assert np.max(np.abs(fixed.x_err[late])) > 10.0 * np.max(np.abs(adaptive.x_err[late]))


# -- angle wrap ----------------------------------------------------------------------------------


def test_course_crosses_pi_without_a_jump_in_state_or_rate() -> None:
    # a held 60° bank turns at g tan φ / V ≈ 0.68 rad/s: χ crosses ±π several times in 20 s
    run = _fly(aircraft=KinematicAircraftConfig(disturbance_level=0.0), closed_loop=False)
    chi = run.states[:, 0]
    crossings = np.sum(np.abs(np.diff(chi)) > math.pi)
    assert crossings >= 2
    assert np.all(chi > -math.pi) and np.all(chi <= math.pi)
    assert np.max(np.abs(run.x_err[_after(run, 0.2)])) < 1e-4
    # χ̂ advances by χ̇ dt every tick modulo 2π, and ẋ̂ is smooth through every crossing
    step = wrap_angle(np.diff(chi))
    assert np.max(np.abs(step - DT * run.rates[1:, 0])) < 1e-4
    assert np.max(np.abs(np.diff(run.rates[5:], axis=0))) < 1e-3


def test_measurements_either_side_of_pi_are_a_small_innovation() -> None:
    est = FlightPathEstimator(MODEL)
    k = MODEL.gravity_m_s2 / MODEL.airspeed_m_s
    roll = math.atan(0.5 / k)  # χ̇ = 0.5 rad/s, γ̇ = 0 at n_z cos φ = 1
    nz = 1.0 / math.cos(roll)
    chi0 = math.pi - 0.02
    rates = []
    for i in range(8):
        chi = float(wrap_angle(chi0 + 0.5 * DT * i))
        e = est.update(FlightPathMeasurement(i * DT, chi, 0.0, roll, nz))
        assert e.status in (UpdateStatus.INITIALISED, UpdateStatus.UPDATED)
        assert np.all(np.abs(e.innovation) < 1e-6)
        rates.append(e.rate[0])
    assert est.last_estimate.state[0] < 0.0  # it did cross to −π + …
    np.testing.assert_allclose(rates, 0.5, atol=1e-6)


def test_wrap_angle_maps_to_half_open_interval() -> None:
    a = np.array([math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 0.0, 2 * math.pi + 0.1, -0.1])
    w = wrap_angle(a)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    np.testing.assert_allclose(w, [math.pi, math.pi, math.pi, math.pi, 0.0, 0.1, -0.1], atol=1e-12)


# -- bad measurements, gate ----------------------------------------------------------------------


def _settled(seconds: float = 1.0) -> tuple[KinematicAircraft, AircraftState, FlightPathEstimator]:
    ac = KinematicAircraft(TURN_START)
    st = ac.reset()
    est = FlightPathEstimator(ac.model)
    for _ in range(int(round(seconds / DT))):
        est.update(_measure(st))
        st = ac.step(TURN, DT)
    return ac, st, est


def _assert_finite(e: FlightPathEstimate) -> None:
    for a in (e.state, e.rate, e.disturbance, e.covariance, e.input, e.innovation):
        assert np.all(np.isfinite(a))
    assert math.isfinite(e.time_s) and math.isfinite(e.nis)


@pytest.mark.parametrize(
    "field, value",
    [
        ("course_rad", math.nan),
        ("flight_path_rad", math.inf),
        ("roll_rad", -math.inf),
        ("load_factor", math.nan),
        ("flight_path_rad", 1.7),  # |γ| > π/2
        ("course_rad", 4.0),  # not an atan2 output
    ],
)
def test_bad_field_is_rejected_counted_and_the_filter_keeps_predicting(field: str, value: float) -> None:
    ac, st, est = _settled()
    good = _measure(st)
    bad = FlightPathMeasurement(**{**{f: getattr(good, f) for f in good.__slots__}, field: value})
    e = est.update(bad)
    assert e.status is UpdateStatus.REJECTED and est.rejected_count == 1
    _assert_finite(e)
    assert e.valid and e.time_s == pytest.approx(st.time_s)  # predicted to the sample time
    assert np.max(np.abs(_x_error(e, st))) < 5e-3  # prediction only, still close
    st = ac.step(TURN, DT)
    e = est.update(_measure(st))
    assert e.status is UpdateStatus.UPDATED
    assert np.max(np.abs(_x_error(e, st))) < 1e-4


def test_zero_horizontal_speed_has_no_course_and_is_rejected() -> None:
    m = measurement_from_velocity(1.0, 0.0, 0.0, -5.0, 0.0, 1.0)
    assert math.isnan(m.course_rad) and m.flight_path_rad == pytest.approx(math.pi / 2)
    m_slow = measurement_from_velocity(1.0, 0.3, 0.3, 0.0, 0.0, 1.0, min_ground_speed_m_s=1.0)
    assert math.isnan(m_slow.course_rad)
    m_nan = measurement_from_velocity(1.0, math.nan, 1.0, 0.0, 0.0, 1.0)
    assert math.isnan(m_nan.course_rad) and math.isnan(m_nan.flight_path_rad)
    with pytest.raises(ValueError):
        measurement_from_velocity(1.0, 1.0, 1.0, 0.0, 0.0, 1.0, min_ground_speed_m_s=-1.0)

    _, st, est = _settled(0.5)
    hover = measurement_from_velocity(st.time_s + DT, 0.0, 0.0, 0.0, st.roll_rad, st.load_factor)
    e = est.update(hover)
    assert e.status is UpdateStatus.REJECTED and est.rejected_count == 1
    _assert_finite(e)


def test_measurement_from_velocity_matches_the_simulator_convention() -> None:
    _, st, _ = _settled(0.3)
    m = _measure(st)
    assert m.course_rad == pytest.approx(st.course_rad, abs=1e-12)
    assert m.flight_path_rad == pytest.approx(st.flight_path_rad, abs=1e-12)


def test_not_initialised_until_the_first_good_measurement() -> None:
    est = FlightPathEstimator(MODEL)
    assert not est.initialised
    e = est.update(FlightPathMeasurement(0.0, math.nan, 0.1, 0.0, 1.0))
    assert not e.valid and e.status is UpdateStatus.NOT_INITIALISED and not est.initialised
    assert est.rejected_count == 1
    _assert_finite(e)
    e = est.update(FlightPathMeasurement(0.01, 0.3, 0.1, 0.2, 1.0))
    assert e.valid and e.status is UpdateStatus.INITIALISED and est.initialised
    np.testing.assert_allclose(e.state, [0.3, 0.1])
    np.testing.assert_allclose(e.disturbance, 0.0)
    np.testing.assert_allclose(e.rate, MODEL.f(np.array([0.3, 0.1]), np.array([0.2, 1.0])))


def test_gross_outlier_is_gated_and_does_not_move_the_estimate() -> None:
    ac, st, est = _settled()
    good = _measure(st)
    outlier = FlightPathMeasurement(
        good.time_s, float(wrap_angle(good.course_rad + 0.1)), good.flight_path_rad, good.roll_rad, good.load_factor
    )
    e = est.update(outlier)
    assert e.status is UpdateStatus.GATED and est.gated_count == 1
    assert e.nis > est.config.gate_chi2
    assert e.valid
    assert np.max(np.abs(_x_error(e, st))) < 5e-3
    st = ac.step(TURN, DT)
    e = est.update(_measure(st))
    assert e.status is UpdateStatus.UPDATED
    assert np.max(np.abs(_x_error(e, st))) < 1e-4


def _shifted(m: FlightPathMeasurement, d_course: float) -> FlightPathMeasurement:
    return FlightPathMeasurement(
        m.time_s, float(wrap_angle(m.course_rad + d_course)), m.flight_path_rad, m.roll_rad, m.load_factor
    )


def test_persistent_jump_reinitialises_after_max_consecutive_gated() -> None:
    ac = KinematicAircraft(TURN_START)
    st = ac.reset()
    est = FlightPathEstimator(ac.model, EstimatorConfig(adaptive_time_constant_s=0.0))
    for _ in range(50):
        est.update(_measure(st))
        st = ac.step(TURN, DT)
    n = est.config.max_consecutive_gated
    statuses = []
    for _ in range(n):
        st = ac.step(TURN, DT)
        statuses.append(est.update(_shifted(_measure(st), 0.5)).status)
    assert statuses[:-1] == [UpdateStatus.GATED] * (n - 1)
    assert statuses[-1] is UpdateStatus.RESET_GATED and est.reset_count == 1
    np.testing.assert_allclose(est.last_estimate.state[0], wrap_angle(st.course_rad + 0.5), atol=1e-12)


def test_persistent_jump_is_followed_within_max_consecutive_gated_by_default() -> None:
    # with covariance matching on, the repeated large NIS raises Q and the jump is accepted by
    # an update (or, at the latest, by the re-initialisation): the gate never locks shut
    ac, st, est = _settled()
    for _ in range(est.config.max_consecutive_gated):
        st = ac.step(TURN, DT)
        e = est.update(_shifted(_measure(st), 0.5))
    assert est.gated_count >= 1
    assert abs(wrap_angle(e.state[0] - (st.course_rad + 0.5))) < 1e-3


def test_gate_can_be_disabled() -> None:
    ac, st, est0 = _settled()
    est = FlightPathEstimator(ac.model, EstimatorConfig(gate_chi2=math.inf))
    est.update(_measure(st))
    st = ac.step(TURN, DT)
    m = _measure(st)
    e = est.update(FlightPathMeasurement(m.time_s, m.course_rad + 0.1, m.flight_path_rad, m.roll_rad, m.load_factor))
    assert e.status is UpdateStatus.UPDATED and est.gated_count == 0


# -- disturbance ---------------------------------------------------------------------------------


def test_constant_disturbance_is_estimated() -> None:
    d_true = np.array([0.12, -0.07])
    u = np.array([0.25, 1.0])
    x = np.array([2.5, 0.0])
    est = FlightPathEstimator(MODEL)
    rng = np.random.default_rng(11)
    d_hat = []
    for k in range(300):
        # the simulator's convention: the input reported at t_k is the one held over (t_{k−1}, t_k]
        v = 25.0 * np.array([math.cos(x[1]) * math.cos(x[0]), math.cos(x[1]) * math.sin(x[0]), -math.sin(x[1])])
        v = np.round(v * 100.0) / 100.0
        e = est.update(measurement_from_velocity(k * DT, *v, *u))
        d_hat.append(e.disturbance)
        u = u + rng.uniform(-0.002, 0.002, 2)  # wander, so d is not just the trim offset
        x = rk4_step(lambda s, u=u: MODEL.f(s, u) + d_true, x, DT)
    # d̂ → d; one tick's d̂ carries the differenced quantisation (≈ 0.02 rad/s), its mean does not
    np.testing.assert_allclose(np.mean(d_hat[-100:], axis=0), d_true, atol=3e-3)
    assert np.max(np.abs(np.array(d_hat[-100:]) - d_true)) < 0.1
    # the filter is told d may move ≈ 0.2 rad/s per tick (the paper's white disturbance), so its
    # d variance stays near that level instead of collapsing: it stays ready for the next change
    assert np.all(np.sqrt(np.diag(e.covariance)[2:]) < EstimatorConfig().initial_disturbance_std_rad_s)


def test_constant_disturbance_converges_without_noise() -> None:
    d_true = np.array([-0.2, 0.15])
    u = np.array([-0.3, 1.2])
    x = np.array([-3.0, -0.2])
    est = FlightPathEstimator(MODEL)
    for k in range(200):
        e = est.update(FlightPathMeasurement(k * DT, float(wrap_angle(x[0])), x[1], u[0], u[1]))
        x = rk4_step(lambda s: MODEL.f(s, u) + d_true, x, DT)
    np.testing.assert_allclose(e.disturbance, d_true, atol=1e-4)
    np.testing.assert_allclose(e.rate, MODEL.f(e.state, u) + d_true, atol=1e-4)


# -- time handling -------------------------------------------------------------------------------


def test_duplicate_and_backwards_timestamps_hold_the_estimate() -> None:
    ac, st, est = _settled()
    last = est.last_estimate
    m = _measure(st)
    for t in (last.time_s, last.time_s - 0.05):
        e = est.update(FlightPathMeasurement(t, m.course_rad, m.flight_path_rad, m.roll_rad, m.load_factor))
        assert e.status is UpdateStatus.STALE
        np.testing.assert_array_equal(e.state, last.state)
        np.testing.assert_array_equal(e.covariance, last.covariance)
        assert e.time_s == last.time_s and e.valid
    assert est.stale_count == 2 and est.rejected_count == 0


def test_non_finite_timestamp_is_rejected_and_holds() -> None:
    _, st, est = _settled()
    last = est.last_estimate
    m = _measure(st)
    for t in (math.nan, math.inf):
        e = est.update(FlightPathMeasurement(t, m.course_rad, m.flight_path_rad, m.roll_rad, m.load_factor))
        assert e.status is UpdateStatus.REJECTED
        np.testing.assert_array_equal(e.state, last.state)
        _assert_finite(e)
    assert est.rejected_count == 2


def test_gap_longer_than_max_reinitialises_from_the_next_sample() -> None:
    ac, st, est = _settled()
    for _ in range(int(0.8 / DT)):  # 0.8 s of silence > max_gap_s = 0.5
        st = ac.step(TURN, DT)
    e = est.update(_measure(st))
    assert e.status is UpdateStatus.RESET_GAP and est.reset_count == 1 and e.valid
    np.testing.assert_allclose(e.state, _true_x(st), atol=1e-12)
    np.testing.assert_allclose(e.disturbance, 0.0)


def test_long_run_of_rejected_samples_invalidates_then_resets() -> None:
    ac, st, est = _settled()
    valid = []
    for _ in range(int(0.7 / DT)):
        st = ac.step(TURN, DT)
        m = _measure(st)
        e = est.update(FlightPathMeasurement(m.time_s, math.nan, m.flight_path_rad, m.roll_rad, m.load_factor))
        _assert_finite(e)
        valid.append(e.valid)
    assert valid[0] and not valid[-1]  # valid while the prediction is young, then not
    st = ac.step(TURN, DT)
    e = est.update(_measure(st))
    assert e.status is UpdateStatus.RESET_GAP and e.valid


def test_pure_predict_validates_dt() -> None:
    s, P = np.zeros(4), np.eye(4)
    for dt in (0.0, -0.01, math.nan, math.inf):
        with pytest.raises(ValueError):
            fp.predict(s, P, np.array([0.0, 1.0]), dt, MODEL, EstimatorConfig())


def test_uneven_sample_intervals_still_track() -> None:
    # telemetry at a jittery 20–60 Hz: dt comes from the timestamps, not from a fixed rate
    rng = np.random.default_rng(5)
    ac = KinematicAircraft(KinematicAircraftConfig(disturbance_level=0.1, flight_path0_rad=0.0))
    st = ac.reset()
    est = FlightPathEstimator(ac.model)
    errs = []
    for i in range(300):
        e = est.update(_measure(st, quantise=True))
        if i > 10:
            errs.append(np.max(np.abs(_x_error(e, st))))
        for _ in range(int(rng.integers(2, 6))):
            roll = 0.5 * math.sin(0.3 * st.time_s)
            st = ac.step(AttitudeCommand(roll, 0.995 / math.cos(roll), 25.0), DT)
    assert max(errs) < 1e-3 and est.gated_count == 0 and est.reset_count == 0


# -- the linear algebra --------------------------------------------------------------------------


def test_transition_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(1)
    model = FixedWingKinematic(airspeed_m_s=22.0)
    for _ in range(20):
        s = np.array([rng.uniform(-math.pi, math.pi), rng.uniform(-1.2, 1.2), *rng.uniform(-0.5, 0.5, 2)])
        u = np.array([rng.uniform(-1.0, 1.0), rng.uniform(0.0, 3.0)])
        dt = float(rng.uniform(0.005, 0.5))
        _, F = fp.transition(s, u, dt, model)
        h = 1e-6
        F_fd = np.empty((4, 4))
        for j in range(4):
            e = np.zeros(4)
            e[j] = h
            F_fd[:, j] = (fp.transition(s + e, u, dt, model)[0] - fp.transition(s - e, u, dt, model)[0]) / (2 * h)
        np.testing.assert_allclose(F, F_fd, rtol=1e-7, atol=1e-9)


class _DelegatingModel:
    """The fixed-wing model behind a type `transition` does not special-case: its array path."""

    def __init__(self, model: FixedWingKinematic) -> None:
        self._m = model

    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self._m.f(x, u)

    def A(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self._m.A(x, u)


def test_transition_scalar_path_is_bit_identical_to_the_array_path() -> None:
    # the daemon's results depend on every bit (signed zeros included), so compare bytes, not values
    rng = np.random.default_rng(7)
    cases = [
        (np.array([0.0, 0.0, 0.0, 0.0]), np.array([0.0, 1.0]), 0.01),
        (np.array([-0.0, -0.0, -0.0, -0.0]), np.array([-0.0, 1.0]), 0.01),
        (np.array([3.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.0]), 0.5),
        (np.array([0.1, 1.5707, 0.2, -0.3]), np.array([1.5, 3.0]), 0.02),
        (np.array([0.1, 0.2, 0.0, math.nan]), np.array([0.1, 1.0]), 0.01),  # non-finite: the array path's NaNs
        (np.array([0.1, 0.2, 0.0, 0.0]), np.array([math.inf, 1.0]), 0.01),
        (np.array([0.1, 0.2, 0.0, 0.0]), np.array([0.1, 1.0]), 1e308),
    ]
    for _ in range(300):
        s = np.array([rng.uniform(-4.0, 4.0), rng.uniform(-1.6, 1.6), *rng.uniform(-2.0, 2.0, 2)])
        u = np.array([rng.uniform(-1.5, 1.5), rng.uniform(-1.0, 4.0)])
        cases.append((s, u, float(rng.choice([0.01, 0.009999999999999787, rng.uniform(1e-4, 2.0)]))))
    for airspeed in (25.0, 17.3):
        fast_model = FixedWingKinematic(airspeed_m_s=airspeed)
        array_model = _DelegatingModel(fast_model)
        for s, u, dt in cases:
            with np.errstate(all="ignore"):  # the non-finite cases warn on both paths
                s_fast, F_fast = fp.transition(s, u, dt, fast_model)
                s_array, F_array = fp.transition(s, u, dt, array_model)
            assert s_fast.tobytes() == s_array.tobytes(), (s, u, dt)
            assert F_fast.tobytes() == F_array.tobytes(), (s, u, dt)


def test_transition_is_the_simulators_rk4_step() -> None:
    s = np.array([1.0, 0.3, 0.1, -0.05])
    u = np.array([0.4, 1.3])
    x_sim = rk4_step(lambda x: MODEL.f(x, u) + s[2:], s[:2], DT)
    s_next, _ = fp.transition(s, u, DT, MODEL)
    np.testing.assert_allclose(s_next[:2], x_sim, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(s_next[2:], s[2:])


def test_update_keeps_covariance_symmetric_positive_definite() -> None:
    cfg = EstimatorConfig()
    s = np.array([math.pi - 0.001, 0.2, 0.0, 0.0])
    P = fp.initial_covariance(cfg)
    s, P = fp.predict(s, P, np.array([0.3, 1.1]), DT, MODEL, cfg)
    z = np.array([-math.pi + 0.001, 0.2])
    r = fp.update(s, P, z, cfg)
    assert r.accepted
    # the χ residual is the short way round the circle, not ≈ −2π
    assert abs(r.innovation[0]) < 0.01
    assert r.innovation[0] == pytest.approx(wrap_angle(z[0] - s[0]), abs=1e-15)
    np.testing.assert_allclose(r.covariance, r.covariance.T, atol=0)
    assert np.all(np.linalg.eigvalsh(r.covariance) > 0)
    assert np.all(np.diag(r.covariance) <= np.diag(P))
    assert -math.pi < r.state[0] <= math.pi


def test_process_noise_scale_has_its_fixed_point_at_consistent_innovations() -> None:
    cfg = EstimatorConfig(adaptive_time_constant_s=1.0, max_process_noise_scale=50.0)
    assert fp.adapt_process_noise_scale(3.0, 2.0, DT, cfg) == pytest.approx(3.0)  # E[NIS] = dim z
    assert fp.adapt_process_noise_scale(3.0, 10.0, DT, cfg) > 3.0
    assert fp.adapt_process_noise_scale(3.0, 0.5, DT, cfg) < 3.0
    assert fp.adapt_process_noise_scale(1.0, 0.0, DT, cfg) == 1.0  # never below 1
    # an outlier counts only up to the gate, and α never exceeds its cap
    one = fp.adapt_process_noise_scale(1.0, 1e9, DT, cfg)
    assert one == pytest.approx(math.exp(DT * (cfg.gate_chi2 / 2 - 1)))
    assert fp.adapt_process_noise_scale(40.0, 1e9, 1.0, cfg) == 50.0
    assert fp.adapt_process_noise_scale(1.0, math.nan, DT, cfg) == pytest.approx(one)
    off = EstimatorConfig(adaptive_time_constant_s=0.0)
    assert fp.adapt_process_noise_scale(2.0, 1e3, DT, off) == 2.0


def test_process_noise_is_the_integrated_random_walk() -> None:
    cfg = EstimatorConfig(state_psd_rad2_s=2e-4, disturbance_psd_rad2_s3=3.0)
    dt = 0.02
    Q = fp.process_noise(dt, cfg)
    assert Q[0, 0] == pytest.approx(2e-4 * dt + 3.0 * dt**3 / 3)
    assert Q[0, 2] == Q[2, 0] == pytest.approx(3.0 * dt**2 / 2)
    assert Q[2, 2] == pytest.approx(3.0 * dt)
    assert Q[0, 1] == Q[0, 3] == 0.0
    assert np.all(np.linalg.eigvalsh(Q) >= 0)


# -- API contracts -------------------------------------------------------------------------------


def test_estimate_arrays_are_read_only_copies() -> None:
    _, _, est = _settled(0.2)
    e = est.last_estimate
    with pytest.raises(ValueError):
        e.state[0] = 1.0
    assert e.state.shape == (2,) and e.rate.shape == (2,) and e.disturbance.shape == (2,)
    assert e.covariance.shape == (4, 4)


def test_reset_forgets_and_reinitialises() -> None:
    _, st, est = _settled(0.3)
    e = est.reset()
    assert not est.initialised and not e.valid
    e = est.reset(_measure(st))
    assert est.initialised and e.status is UpdateStatus.INITIALISED
    with pytest.raises(ValueError):
        est.reset(FlightPathMeasurement(0.0, math.nan, 0.0, 0.0, 1.0))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"state_psd_rad2_s": -1.0},
        {"disturbance_psd_rad2_s3": math.nan},
        {"course_std_rad": 0.0},
        {"flight_path_std_rad": math.inf},
        {"gate_chi2": 0.0},
        {"gate_chi2": math.nan},
        {"max_consecutive_gated": 0},
        {"max_consecutive_gated": 2.5},
        {"max_gap_s": 0.0},
        {"initial_disturbance_std_rad_s": -0.1},
        {"flight_path_margin_rad": 0.0},
        {"adaptive_time_constant_s": -1.0},
        {"max_process_noise_scale": 0.5},
    ],
)
def test_config_rejects_invalid_values(kwargs: dict) -> None:
    with pytest.raises(ValueError, match="EstimatorConfig"):
        EstimatorConfig(**kwargs)


def test_predict_to_a_tick_between_samples_matches_the_update_path_and_leaves_the_state_alone() -> None:
    # asynchronous telemetry: the control tick reads the estimate predicted to its own time
    plant = FixedWingKinematic(airspeed_m_s=25.0)
    est = FlightPathEstimator(plant, EstimatorConfig())
    u = np.array([0.3, 1.2])
    est.reset(FlightPathMeasurement(0.0, 0.5, 0.1, *u))
    est.update(FlightPathMeasurement(0.04, 0.5 + 0.04 * 9.81 * math.tan(0.3) / 25, 0.1, *u))
    before = est.last_estimate
    p = est.predict_to(0.055, u)
    assert est.last_estimate is before  # nothing changed inside
    s, _ = fp.predict(
        np.r_[before.state, before.disturbance], before.covariance, u, 0.015, plant, est.config, est.process_noise_scale
    )
    assert np.allclose(p.state, s[:2]) and p.time_s == 0.055 and p.valid
    assert np.allclose(p.rate, plant.f(p.state, u) + p.disturbance)
    # beyond max_gap_s of the last accepted sample the prediction is not to be flown on
    assert not est.predict_to(0.04 + est.config.max_gap_s + 0.01, u).valid
    # not after the last sample: the last estimate as it is
    assert np.allclose(est.predict_to(0.03, u).state, before.state)


def test_measurement_problem_names_the_first_unusable_field() -> None:
    measurement_problem = fp.measurement_problem
    good = (0.5, 1.0, 0.1, 0.2, 1.0)
    assert measurement_problem(FlightPathMeasurement(*good)) is None
    fields = ("time_s", "course_rad", "flight_path_rad", "roll_rad", "load_factor")
    for i, name in enumerate(fields):
        for bad in (math.nan, math.inf, -math.inf):
            args = list(good)
            args[i] = bad
            args[-1] = math.nan if i < len(fields) - 1 else args[-1]  # a later bad field is not the one named
            assert measurement_problem(FlightPathMeasurement(*args)) == f"{name} is not finite"
    assert measurement_problem(FlightPathMeasurement(0.5, 1.0, -0.5 * math.pi, 0.2, 1.0)) == "|flight_path_rad| ≥ π/2"
    assert measurement_problem(FlightPathMeasurement(0.5, 1.0, 0.1, -3.5, 1.0)) == "angle outside [−π, π]"
