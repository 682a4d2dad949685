"""The offline closed loop, and the one chain config → gains → controller → closed loop → metrics: a registered plant + estimator + controller at dt, no transport in between."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from fcbridge.config import Config
from fcbridge.controller import Controller, build_controller
from fcbridge.estimate import EstimatorConfig, FlightPathEstimator, measurement_from_velocity
from fcbridge.gains import GainSet, plant_from_config, resolve_gains
from fcbridge.plant import FixedWingKinematic
from fcbridge.summary import response_metrics as _signal_metrics
from fcbridge.summary import tick_statistics
from fcbridge.units import wrap_angle
from sim.plants.aircraft import AircraftState, AttitudeCommand
from sim.plants.registry import build_aircraft

__all__ = ["ClosedLoopRecord", "Variant", "VARIANTS", "FlownRun", "fly", "run_closed_loop", "response_metrics"]


@dataclass(frozen=True, slots=True)
class ClosedLoopRecord:
    """Per-tick arrays of a run (N ticks): t, airspeed_m_s : (N+1,), x, e, e_dot : (N+1, n), u : (N+1, m);
    tau, dk_norm, solve_ms, tick_ms : (N,), delta_k : (N, m, 2n), certified, saturated, fallback : (N,) bool;
    the certificate at each tick: xi : (N, 2n) ξ̂ = (−f(x̂, u), ê), v_lyap : (N,), lmi_ok, in_region : (N,) bool,
    saturated_channels : (N, m) bool (rate or value limit per input)."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    e: np.ndarray
    e_dot: np.ndarray
    tau: np.ndarray
    delta_k: np.ndarray
    dk_norm: np.ndarray
    certified: np.ndarray
    saturated: np.ndarray
    fallback: np.ndarray
    solve_ms: np.ndarray
    tick_ms: np.ndarray
    hold_ticks: int
    wall_s: float
    airspeed_m_s: np.ndarray
    xi: np.ndarray
    v_lyap: np.ndarray
    lmi_ok: np.ndarray
    in_region: np.ndarray
    saturated_channels: np.ndarray


def _measure(state: AircraftState):
    return measurement_from_velocity(
        state.time_s, state.v_north_m_s, state.v_east_m_s, state.v_down_m_s, state.roll_rad, state.load_factor
    )


def run_closed_loop(
    config: Config,
    controller: Controller,
    *,
    estimator_config: EstimatorConfig | None = None,
    duration_s: float | None = None,
    plant: str = "kinematic",
) -> ClosedLoopRecord:
    """Fly the scenario: at each t_k measure → estimate → tick → hold u_{k+1} over [t_k, t_k + dt].

    The controller sees exactly what the MAVLink daemon sees: χ, γ from the NED velocity, the measured
    φ and n_z, through the same estimator. The error-rate record ė = −f(x, u) is the disturbance-free
    part (the white disturbance sample itself has no meaningful rate metric).
    """
    sc = config.scenario
    dt = sc.dt_s
    n_ticks = int(round((sc.duration_s if duration_s is None else duration_s) / dt))
    aircraft = build_aircraft(plant, config)
    model = FixedWingKinematic(airspeed_m_s=sc.airspeed_m_s)
    est = FlightPathEstimator(model, estimator_config or EstimatorConfig())
    state = aircraft.state()
    controller.reset(np.array([state.roll_rad, state.load_factor]))
    ref = controller.reference
    ts = np.zeros(n_ticks + 1)
    xs = np.zeros((n_ticks + 1, 2))
    us = np.zeros((n_ticks + 1, 2))
    vs = np.zeros(n_ticks + 1)
    tau = np.full(n_ticks, -np.inf)
    dkn = np.zeros(n_ticks)
    dks = np.zeros((n_ticks, 2, 4))
    cert = np.zeros(n_ticks, dtype=bool)
    sat = np.zeros(n_ticks, dtype=bool)
    fb = np.zeros(n_ticks, dtype=bool)
    solve_ms = np.zeros(n_ticks)
    tick_ms = np.zeros(n_ticks)
    holds = 0
    xis = np.full((n_ticks, 4), np.nan)
    vl = np.full(n_ticks, np.inf)
    lmi = np.zeros(n_ticks, dtype=bool)
    inr = np.zeros(n_ticks, dtype=bool)
    satc = np.zeros((n_ticks, 2), dtype=bool)
    xs[0] = [state.course_rad, state.flight_path_rad]
    us[0] = [state.roll_rad, state.load_factor]
    vs[0] = state.airspeed_m_s
    estimate = est.update(_measure(state))
    w0 = time.perf_counter()
    for k in range(n_ticks):
        tk = controller.tick(estimate.state, estimate.rate, dt)
        holds += 0 if tk.ok else 1
        tau[k], cert[k], sat[k] = tk.tau, tk.certified, tk.saturated
        fb[k] = tk.source not in ("solver", "off", "fixed")
        dks[k] = tk.delta_k
        dkn[k] = float(np.linalg.norm(tk.delta_k))
        solve_ms[k], tick_ms[k] = 1e3 * tk.solve_time_s, 1e3 * tk.tick_time_s
        if tk.flags is not None:
            xis[k], vl[k], lmi[k], inr[k] = tk.flags.xi, tk.flags.v_lyap, tk.flags.lmi_ok, tk.flags.in_region
        if tk.saturated_channels is not None:
            satc[k] = tk.saturated_channels
        state = aircraft.step(AttitudeCommand(float(tk.u[0]), float(tk.u[1]), sc.airspeed_m_s), dt)
        estimate = est.update(_measure(state))
        ts[k + 1] = state.time_s
        xs[k + 1] = [state.course_rad, state.flight_path_rad]
        us[k + 1] = [state.roll_rad, state.load_factor]
        vs[k + 1] = state.airspeed_m_s
    wall = time.perf_counter() - w0
    e, e_dot = _errors(model, ref, xs, us)
    return ClosedLoopRecord(
        ts, xs, us, e, e_dot, tau, dks, dkn, cert, sat, fb, solve_ms, tick_ms, holds, wall, vs, xis, vl, lmi, inr, satc
    )


def _errors(
    model: FixedWingKinematic, ref: np.ndarray, xs: np.ndarray, us: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """e = x_r − x (course wrapped) and the disturbance-free error rate ė = −f(x, u), each (N+1, n)."""
    e = ref - xs
    e[:, 0] = wrap_angle(e[:, 0])
    return e, -np.array([model.f(xs[i], us[i]) for i in range(xs.shape[0])])


def response_metrics(rec: ClosedLoopRecord) -> dict[str, dict[str, float]]:
    """ITAE, max overshoot (%), peak time (s) and final |e| for e_χ, ė_χ, e_γ, ė_γ (fcbridge.summary's
    aggregation, the one summary.json uses)."""
    return _signal_metrics(
        rec.t,
        {"e_chi": rec.e[:, 0], "e_dot_chi": rec.e_dot[:, 0], "e_gamma": rec.e[:, 1], "e_dot_gamma": rec.e_dot[:, 1]},
    )


@dataclass(frozen=True, slots=True)
class Variant:
    """A controller to compare: which K (resolve_gains kind) and which ΔK (build_controller compensation).

    calibration: None, or how a sweep tunes the variant on its calibration cases before flying it (a
    sim.sweep.calibrate method: "mean_dK" sets controller.delta_k_fixed, "tuned_PID" baseline.omega_n and
    baseline.zeta); such a variant flies only with those overrides, so only in a sweep with [calibration].
    """

    name: str
    gains: str
    compensation: str
    calibration: str | None = None


# the controllers the sweep and tools/reproduce_paper.py compare, by name
VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant("paper_K", "paper", "off"),
        Variant("paper_K+paper_dK_fixed", "paper", "paper_fixed"),
        Variant("paper_K+online_dK", "paper", "online"),
        Variant("sound_K", "design", "off"),
        Variant("sound_K+online_dK", "design", "online"),
        Variant("decoupled_PID", "decoupled", "off"),
        # the baselines issue #12 asks online ΔK to beat: its own time-mean held fixed, a per-channel PID
        # tuned on the calibration cases under the same limits and ‖K‖₂ bound, and an LQR-designed PI
        Variant("sound_K+mean_dK", "design", "fixed", calibration="mean_dK"),
        Variant("tuned_decoupled_PID", "decoupled", "off", calibration="tuned_PID"),
        Variant("lqr_PI", "lqr", "off"),
    )
}


@dataclass(frozen=True, slots=True)
class FlownRun:
    """One scenario flown offline by one controller variant: the gains it flew, the per-tick record,
    the response metrics (response_metrics) and the tick statistics (fcbridge.summary.tick_statistics)."""

    gains: GainSet
    record: ClosedLoopRecord
    metrics: dict[str, dict[str, float]]
    stats: dict[str, Any]


def fly(
    config: Config, variant: Variant | None = None, *, plant: str = "kinematic", duration_s: float | None = None
) -> FlownRun:
    """The one chain: config → gains → controller → closed loop on a registered plant → metrics.

    variant picks the K (resolve_gains kind) and the ΔK (build_controller compensation); None flies the
    config's own controller.gains and controller.compensation.
    """
    model = plant_from_config(config)
    gain_set = resolve_gains(config, None if variant is None else variant.gains)
    controller = build_controller(config, gain_set, model, None if variant is None else variant.compensation)
    rec = run_closed_loop(config, controller, duration_s=duration_s, plant=plant)
    stats = tick_statistics(
        {
            "certified": rec.certified,
            "saturated": rec.saturated,
            "fallback": rec.fallback,
            "solve_ms": rec.solve_ms,
            "tick_ms": rec.tick_ms,
        }
    )
    return FlownRun(gains=gain_set, record=rec, metrics=response_metrics(rec), stats=stats)
