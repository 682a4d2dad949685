"""The offline closed loop, and the one chain config → gains → controller → closed loop → metrics: a registered plant + estimator + controller at dt, no transport in between."""

from __future__ import annotations

import time
import tomllib
from dataclasses import dataclass
from typing import Any

import numpy as np

from fcbridge.config import Config
from fcbridge.config.toml_io import apply_overrides, config_from_dict, config_to_toml
from fcbridge.control.metrics import response_metrics as _signal_metrics
from fcbridge.control.region.flags_batch import FlagLog
from fcbridge.controller import Controller, ControlTick, build_controller
from fcbridge.estimate.flight_path.config import EstimatorConfig
from fcbridge.estimate.flight_path.estimator import FlightPathEstimator
from fcbridge.estimate.flight_path.measurement import measurement_from_velocity
from fcbridge.gains import GainSet, plant_from_config, resolve_gains
from fcbridge.plant import FixedWingKinematic
from fcbridge.summary import tick_statistics
from fcbridge.units import wrap_angle
from sim.plants.aircraft import AircraftState, AttitudeCommand
from sim.plants.registry import build_aircraft

__all__ = [
    "ClosedLoopRecord",
    "Variant",
    "VARIANTS",
    "FlownRun",
    "fly",
    "run_closed_loop",
    "response_metrics",
    "tick_count",
]


@dataclass(frozen=True, slots=True)
class ClosedLoopRecord:
    """Per-tick arrays of a run (N ticks): t, airspeed_m_s : (N+1,), x, e, e_dot : (N+1, n), u : (N+1, m);
    tau, dk_norm, solve_ms, stage2_ms, tick_ms : (N,), delta_k : (N, m, 2n), certified, saturated, fallback : (N,) bool;
    the certificate at each tick: xi : (N, 2n) ξ̂ = (−f(x̂, u), ê), v_lyap : (N,), lmi_ok, in_region : (N,) bool,
    saturated_channels : (N, m) bool (rate or value limit per input); certified_nominal, sampled_ok, iss_ok : (N,)
    bool, sector_tau, sampled_rate : (N,), u_held : (N, m) the u_k of each tick's ξ̂, k_applied : (N, m, 2n)
    K + ΔK, d_hat : (N, n) the estimate's disturbance, x_hat : (N, n) the estimate each tick acted on (fcbridge.summary.RECORD_COLUMNS says what each means)."""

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
    stage2_ms: np.ndarray
    tick_ms: np.ndarray
    hold_ticks: int
    wall_s: float
    airspeed_m_s: np.ndarray
    xi: np.ndarray
    v_lyap: np.ndarray
    lmi_ok: np.ndarray
    in_region: np.ndarray
    saturated_channels: np.ndarray
    certified_nominal: np.ndarray | None = None
    sampled_ok: np.ndarray | None = None
    iss_ok: np.ndarray | None = None
    sector_tau: np.ndarray | None = None
    sampled_rate: np.ndarray | None = None
    u_held: np.ndarray | None = None
    k_applied: np.ndarray | None = None
    d_hat: np.ndarray | None = None
    x_hat: np.ndarray | None = None


def _measure(state: AircraftState):
    return measurement_from_velocity(
        state.time_s, state.v_north_m_s, state.v_east_m_s, state.v_down_m_s, state.roll_rad, state.load_factor
    )


class _TickLog:
    """The per-tick arrays of a run being flown, filled in place: the aircraft's state at every tick
    (n_ticks + 1 rows) and what the controller did at every tick (n_ticks rows)."""

    def __init__(self, n_ticks: int) -> None:
        self.t = np.zeros(n_ticks + 1)
        self.x = np.zeros((n_ticks + 1, 2))
        self.u = np.zeros((n_ticks + 1, 2))
        self.airspeed_m_s = np.zeros(n_ticks + 1)
        self.tau = np.full(n_ticks, -np.inf)
        self.dk_norm = np.zeros(n_ticks)
        self.delta_k = np.zeros((n_ticks, 2, 4))
        self.certified = np.zeros(n_ticks, dtype=bool)
        self.saturated = np.zeros(n_ticks, dtype=bool)
        self.fallback = np.zeros(n_ticks, dtype=bool)
        self.solve_ms = np.zeros(n_ticks)
        self.stage2_ms = np.zeros(n_ticks)
        self.tick_ms = np.zeros(n_ticks)
        self.hold_ticks = 0
        self.xi = np.full((n_ticks, 4), np.nan)
        self.v_lyap = np.full(n_ticks, np.inf)
        self.lmi_ok = np.zeros(n_ticks, dtype=bool)
        self.in_region = np.zeros(n_ticks, dtype=bool)
        self.saturated_channels = np.zeros((n_ticks, 2), dtype=bool)
        self.flag_bools = np.zeros((n_ticks, 3), dtype=bool)  # certified_nominal, sampled_ok, iss_ok
        self.rates = np.full((n_ticks, 2), -np.inf)  # sector_tau, sampled_rate
        self.u_held = np.full((n_ticks, 2), np.nan)
        self.k_applied = np.full((n_ticks, 2, 4), np.nan)
        self.d_hat = np.full((n_ticks, 2), np.nan)
        self.x_hat = np.full((n_ticks, 2), np.nan)
        self.flagged: list[int] = []  # the ticks that returned a command: the rows of a deferred FlagLog

    def record_state(self, i: int, state: AircraftState) -> None:
        """Row i of x, u and the airspeed (t is the step's to set: t[0] stays 0)."""
        self.x[i] = [state.course_rad, state.flight_path_rad]
        self.u[i] = [state.roll_rad, state.load_factor]
        self.airspeed_m_s[i] = state.airspeed_m_s

    def record_tick(self, k: int, tk: ControlTick) -> None:
        """Row k of the controller's arrays, from its tick result."""
        self.hold_ticks += 0 if tk.ok else 1
        if tk.ok:
            self.flagged.append(k)
        self.tau[k], self.certified[k], self.saturated[k] = tk.tau, tk.certified, tk.saturated
        self.fallback[k] = tk.source not in ("solver", "off", "fixed")
        self.delta_k[k] = tk.delta_k
        self.dk_norm[k] = float(np.linalg.norm(tk.delta_k))
        self.solve_ms[k], self.tick_ms[k] = 1e3 * tk.solve_time_s, 1e3 * tk.tick_time_s
        self.stage2_ms[k] = 1e3 * tk.stage2_time_s
        if tk.flags is not None:
            self.xi[k], self.v_lyap[k] = tk.flags.xi, tk.flags.v_lyap
            self.lmi_ok[k], self.in_region[k] = tk.flags.lmi_ok, tk.flags.in_region
            f = tk.flags
            self.flag_bools[k] = (f.certified_nominal, f.sampled_ok, f.iss_ok)
            self.rates[k] = (f.sector_tau, f.sampled_rate)
            if f.d_hat is not None:
                self.d_hat[k] = f.d_hat
        if tk.u_held is not None and tk.k_applied is not None and tk.x_hat is not None:
            self.u_held[k], self.k_applied[k], self.x_hat[k] = tk.u_held, tk.k_applied, tk.x_hat
        if tk.saturated_channels is not None:
            self.saturated_channels[k] = tk.saturated_channels

    def record_flags(self, flag_log: FlagLog) -> None:
        """The flags (and, fixed or off, the frozen rate) of the ticks whose flags were deferred into flag_log, as
        record_tick writes each tick's own; raises what computing a tick's flags raises."""
        if not self.flagged:
            return
        k = np.array(self.flagged)
        f, rates = flag_log.flags(), flag_log.rates()
        self.xi[k], self.v_lyap[k], self.lmi_ok[k], self.in_region[k] = flag_log.xi(), f.v_lyap, f.lmi_ok, f.in_region
        self.certified[k] = f.certified
        self.flag_bools[k] = np.column_stack([f.certified_nominal, f.sampled_ok, f.iss_ok])
        self.rates[k] = np.column_stack([f.sector_tau, f.sampled_rate])
        self.d_hat[k[f.has_d_hat]] = flag_log.d_hat()[f.has_d_hat]
        if rates is not None:
            self.tau[k] = rates

    def finish(self, e: np.ndarray, e_dot: np.ndarray, wall_s: float) -> ClosedLoopRecord:
        """The finished run, with its errors and the loop's wall time."""
        return ClosedLoopRecord(
            t=self.t,
            x=self.x,
            u=self.u,
            e=e,
            e_dot=e_dot,
            tau=self.tau,
            delta_k=self.delta_k,
            dk_norm=self.dk_norm,
            certified=self.certified,
            saturated=self.saturated,
            fallback=self.fallback,
            solve_ms=self.solve_ms,
            stage2_ms=self.stage2_ms,
            tick_ms=self.tick_ms,
            hold_ticks=self.hold_ticks,
            wall_s=wall_s,
            airspeed_m_s=self.airspeed_m_s,
            xi=self.xi,
            v_lyap=self.v_lyap,
            lmi_ok=self.lmi_ok,
            in_region=self.in_region,
            saturated_channels=self.saturated_channels,
            certified_nominal=self.flag_bools[:, 0],
            sampled_ok=self.flag_bools[:, 1],
            iss_ok=self.flag_bools[:, 2],
            sector_tau=self.rates[:, 0],
            sampled_rate=self.rates[:, 1],
            u_held=self.u_held,
            k_applied=self.k_applied,
            d_hat=self.d_hat,
            x_hat=self.x_hat,
        )


#: the most ticks whose flags are checked after the flight (FlagLog keeps each tick's certificate inputs, ≈ 3.5 kB
#: a tick): a longer run checks them tick by tick (the same bits), so its memory is its record's (≈ 0.6 kB a tick)
DEFERRED_FLAGS_MAX_TICKS = 200_000


def tick_count(config: Config, duration_s: float | None = None) -> int:
    """The control ticks an offline run flies: round(T / dt), T = duration_s or the scenario's duration."""
    sc = config.scenario
    return int(round((sc.duration_s if duration_s is None else duration_s) / sc.dt_s))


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
    if tick_count(config, duration_s) <= DEFERRED_FLAGS_MAX_TICKS:
        rec = _run(config, controller, estimator_config, duration_s, plant, deferred=True)
        if rec is not None:
            return rec
    # a long run, or a deferred tick's flags raised where Controller.tick would have held: each tick's own flags
    return _run(config, controller, estimator_config, duration_s, plant, deferred=False)


def _run(
    config: Config,
    controller: Controller,
    estimator_config: EstimatorConfig | None,
    duration_s: float | None,
    plant: str,
    *,
    deferred: bool,
) -> ClosedLoopRecord | None:
    """run_closed_loop's flight; deferred: the certificate flags of every tick computed after it (FlagLog, the
    same bits: they never feed back), else tick by tick. None where a deferred tick's flags raise."""
    sc = config.scenario
    dt = sc.dt_s
    n_ticks = tick_count(config, duration_s)
    aircraft = build_aircraft(plant, config)
    model = FixedWingKinematic(airspeed_m_s=sc.airspeed_m_s)
    est = FlightPathEstimator(model, estimator_config or EstimatorConfig())
    state = aircraft.state()
    controller.reset(np.array([state.roll_rad, state.load_factor]))
    flag_log = controller.defer_flags() if deferred else None
    ref = controller.reference
    log = _TickLog(n_ticks)
    log.record_state(0, state)
    estimate = est.update(_measure(state))
    w0 = time.perf_counter()
    for k in range(n_ticks):
        tk = controller.tick(estimate.state, estimate.rate, dt)
        log.record_tick(k, tk)
        state = aircraft.step(AttitudeCommand(float(tk.u[0]), float(tk.u[1]), sc.airspeed_m_s), dt)
        estimate = est.update(_measure(state))
        log.t[k + 1] = state.time_s
        log.record_state(k + 1, state)
    wall = time.perf_counter() - w0
    if flag_log is not None:
        controller.tick_flags()
        try:
            log.record_flags(flag_log)
        except Exception:
            return None
    e, e_dot = _errors(model, ref, log.x, log.u)
    return log.finish(e, e_dot, wall)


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
    mean_of: for a "mean_dK" calibration, the online variant whose time-mean ΔK it holds fixed (calibrated by
    flying that variant on the calibration cases; the sweep report pairs the two directly).
    overrides: config overrides the variant always flies with (e.g. a stage-2 objective), after the case's.
    scheduled: a decoupled PID scheduled over airspeed as the sound K is: its ω_n lowered at each case's V to
    the largest that keeps ‖K‖₂ ≤ design.k_max there (sim.sweep.schedule), ζ kept.
    A new variant is one entry of VARIANTS; its time-mean held fixed is a second one with mean_of set.
    """

    name: str
    gains: str
    compensation: str
    calibration: str | None = None
    mean_of: str | None = None
    overrides: tuple[str, ...] = ()
    scheduled: bool = False


# the paper's stage-2 objective (the certified decay rate), pinned on the variants that reproduce it
DECAY = ("compensation.objective=decay",)

# the controllers the sweep and tools/reproduce_paper.py compare, by name
VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant("paper_K", "paper", "off"),
        Variant("paper_K+paper_dK_fixed", "paper", "paper_fixed"),
        Variant("paper_K+online_dK", "paper", "online", overrides=DECAY),
        Variant("sound_K", "design", "off"),
        Variant("sound_K+online_dK", "design", "online", overrides=DECAY),
        Variant("decoupled_PID", "decoupled", "off"),
        # the baselines online ΔK must beat: its own time-mean held fixed, a per-channel PID
        # tuned on the calibration cases under the same limits and ‖K‖₂ bound, and an LQR-designed PI
        Variant("sound_K+mean_dK", "design", "fixed", calibration="mean_dK", mean_of="sound_K+online_dK"),
        Variant("scheduled_decoupled_PID", "decoupled", "off", scheduled=True),
        Variant("tuned_decoupled_PID", "decoupled", "off", calibration="tuned_PID", scheduled=True),
        Variant("lqr_PI", "lqr", "off"),
        Variant("tuned_lqr_PI", "lqr", "off", calibration="tuned_LQR"),
        # online ΔK with the error-dependent stage-2 objective (same constraint set and verifier), and its own
        # time-mean over the calibration runs held fixed: the direct test of "online"
        Variant("sound_K+tracking_dK", "design", "online", overrides=("compensation.objective=horizon",)),
        Variant("sound_K+mean_tracking_dK", "design", "fixed", calibration="mean_dK", mean_of="sound_K+tracking_dK"),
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


def with_overrides(config: Config, overrides: tuple[str, ...]) -> Config:
    """config with KEY=VALUE overrides applied, through its TOML form (which reads back equal)."""
    return config_from_dict(apply_overrides(tomllib.loads(config_to_toml(config)), overrides))


def fly(
    config: Config,
    variant: Variant | None = None,
    *,
    plant: str = "kinematic",
    duration_s: float | None = None,
    gains: GainSet | None = None,
) -> FlownRun:
    """The one chain: config → gains → controller → closed loop on a registered plant → metrics.

    variant picks the K (resolve_gains kind) and the ΔK (build_controller compensation); None flies the
    config's own controller.gains and controller.compensation. gains : the gain set resolve_gains gives for
    this config and kind, already at hand (a sweep's design cache); None designs it here. The variant's
    overrides apply on top of config (a sweep has applied them already: applying them again changes nothing).
    """
    if variant is not None and variant.overrides:
        config = with_overrides(config, variant.overrides)
    model = plant_from_config(config)
    gain_set = gains if gains is not None else resolve_gains(config, None if variant is None else variant.gains)
    controller = build_controller(config, gain_set, model, None if variant is None else variant.compensation)
    rec = run_closed_loop(config, controller, duration_s=duration_s, plant=plant)
    stats = tick_statistics(
        {
            "certified": rec.certified,
            "certified_nominal": rec.certified_nominal,
            "saturated": rec.saturated,
            "fallback": rec.fallback,
            "solve_ms": rec.solve_ms,
            "tick_ms": rec.tick_ms,
        }
    )
    return FlownRun(gains=gain_set, record=rec, metrics=response_metrics(rec), stats=stats)
