"""The stateful flight-path estimator: screens samples and dt around the pure `predict`/`update` and re-initialises."""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass

import numpy as np

from fcbridge.arrays import all_finite
from fcbridge.estimate.flight_path.config import EstimatorConfig
from fcbridge.estimate.flight_path.ekf import (
    N_MEAS,
    N_STATE,
    FlightPathModel,
    adapt_process_noise_scale,
    initial_covariance,
    measurement_noise,
    predict,
    process_noise,
    tidy_state,
    update,
)
from fcbridge.estimate.flight_path.measurement import FlightPathMeasurement, measurement_problem

__all__ = ["FlightPathEstimate", "FlightPathEstimator", "UpdateStatus"]

_MAX_CACHED_DT = 64  # distinct dt values whose Q the estimator keeps


class UpdateStatus(enum.Enum):
    """What `FlightPathEstimator.update` did with a measurement."""

    NOT_INITIALISED = "not_initialised"  # no good measurement yet; estimate invalid
    INITIALISED = "initialised"  # first good measurement (or explicit reset) set the state
    UPDATED = "updated"  # predicted to the sample time and accepted the sample
    REJECTED = "rejected"  # sample unusable (non-finite, |γ| ≥ π/2, ...): predicted only
    STALE = "stale"  # time not after the last estimate (dt ≤ 0): state held unchanged
    GATED = "gated"  # failed the χ² gate: predicted only
    RESET_GAP = "reset_gap"  # too long since the last accepted sample: re-initialised from it
    RESET_GATED = "reset_gated"  # max_consecutive_gated reached: re-initialised from the sample


@dataclass(frozen=True, slots=True)
class FlightPathEstimate:
    """The estimate the controller reads each tick (arrays are read-only copies).

    state x̂ = (χ̂ ∈ (−π, π], γ̂) : (2,) rad; rate ẋ̂ = f(x̂, u) + d̂ : (2,) rad/s;
    disturbance d̂ : (2,) rad/s; covariance P of (χ, γ, d_χ, d_γ) : (4, 4); input u used for
    the rate : (2,). valid is False before initialisation and when the last accepted sample is
    older than max_gap_s; consumers must not control on an invalid estimate. innovation : (2,)
    and nis are those of this call's update (zeros when no update was attempted).
    """

    time_s: float
    state: np.ndarray
    rate: np.ndarray
    disturbance: np.ndarray
    covariance: np.ndarray
    input: np.ndarray
    valid: bool
    status: UpdateStatus
    innovation: np.ndarray
    nis: float


def _frozen(a: np.ndarray) -> np.ndarray:
    out = a.astype(float)  # always a copy (astype's default), and cheaper than np.array(a, copy=True)
    out.setflags(write=False)
    return out


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


class FlightPathEstimator:
    """Stateful wrapper of `predict`/`update`: screens samples and dt, counts, re-initialises.

    Per sample k at time t_k (dt = t_k − t_{k−1} from the sample timestamps):

    - not initialised: the first usable sample sets s = (z, 0), P = P₀ (status INITIALISED);
      unusable ones are counted in rejected_count and return valid=False.
    - t_k non-finite: rejected (rejected_count); dt ≤ 0 (duplicate / out of order): STALE
      (stale_count). In both cases the last estimate is returned unchanged, nothing predicted.
    - t_k − t_last_accepted > max_gap_s (dt too large, or too long a run of rejected samples):
      a usable sample re-initialises the filter (RESET_GAP, reset_count += 1); an unusable one
      is rejected and the held estimate is returned with valid=False.
    - otherwise predict by dt with the sample's input u (the attitude measured at t_k; the
      previous input if the sample's is not finite), then: unusable z → REJECTED; NIS > gate →
      GATED (max_consecutive_gated in a row → RESET_GATED); else UPDATED. After every gate test
      the process-noise factor α is adapted (`adapt_process_noise_scale`); α survives automatic
      re-initialisation and is cleared by `reset`.

    The model's input is taken from the current sample because the simulated vehicle applies
    a command for the whole step that ends at the sample time; the counters are lifetime totals
    and survive `reset`.
    """

    def __init__(self, model: FlightPathModel, config: EstimatorConfig | None = None) -> None:
        self._model = model
        self._config = config if config is not None else EstimatorConfig()
        self._rejected = 0
        self._gated = 0
        self._stale = 0
        self._resets = 0
        # R depends on the frozen config only, Q on dt, of which a lockstep run has a dozen values
        # (ms stamps): evaluate each once instead of on every sample (same expressions, same bits)
        self._R = _read_only(measurement_noise(self._config))
        self._Q_by_dt: dict[float, np.ndarray] = {}
        self._clear()

    def _clear(self) -> None:
        self._s = np.zeros(N_STATE)
        self._P = initial_covariance(self._config)
        self._u = np.array([0.0, 1.0])
        self._t = math.nan
        self._t_accepted = math.nan
        self._consecutive_gated = 0
        self._q_scale = 1.0
        self._initialised = False
        self._last: FlightPathEstimate | None = None

    @property
    def config(self) -> EstimatorConfig:
        return self._config

    @property
    def initialised(self) -> bool:
        return self._initialised

    @property
    def rejected_count(self) -> int:
        """Samples rejected as unusable (non-finite fields, |γ| ≥ π/2, bad angles)."""
        return self._rejected

    @property
    def gated_count(self) -> int:
        """Samples that failed the χ² innovation gate."""
        return self._gated

    @property
    def stale_count(self) -> int:
        """Samples whose time was not after the last estimate's (dt ≤ 0): held, not used."""
        return self._stale

    @property
    def reset_count(self) -> int:
        """Re-initialisations after a gap or a run of gated samples (not explicit resets)."""
        return self._resets

    @property
    def last_estimate(self) -> FlightPathEstimate | None:
        return self._last

    def reset(self, measurement: FlightPathMeasurement | None = None) -> FlightPathEstimate:
        """Forget the state; with a usable measurement, re-initialise from it.

        Raises ValueError for an unusable measurement (an explicit reset must not fail silently).
        """
        self._clear()
        if measurement is None:
            return self._invalid(math.nan, UpdateStatus.NOT_INITIALISED)
        problem = measurement_problem(measurement)
        if problem is not None:
            raise ValueError(f"cannot reset from this measurement: {problem}")
        return self._initialise(measurement, UpdateStatus.INITIALISED)

    def update(self, measurement: FlightPathMeasurement) -> FlightPathEstimate:
        """Process one sample; never raises for bad data and never returns NaN arrays."""
        m = measurement
        problem = measurement_problem(m)
        if not self._initialised:
            if problem is None:
                return self._initialise(m, UpdateStatus.INITIALISED)
            self._rejected += 1
            return self._invalid(m.time_s, UpdateStatus.NOT_INITIALISED)

        t = float(m.time_s)
        if not math.isfinite(t):
            self._rejected += 1
            return self._held(UpdateStatus.REJECTED)
        dt = t - self._t
        if not dt > 0.0:
            self._stale += 1
            return self._held(UpdateStatus.STALE)

        if t - self._t_accepted > self._config.max_gap_s:
            if problem is None:
                self._resets += 1
                return self._initialise(m, UpdateStatus.RESET_GAP)
            # nothing usable and the prediction is too old to trust: hold it, flagged invalid
            self._rejected += 1
            return self._held(UpdateStatus.REJECTED, valid=False)

        # u = (φ, n_z) is usable when finite with |φ| ≤ π: tested on the sample's floats (cheaper than the array)
        if math.isfinite(m.roll_rad) and math.isfinite(m.load_factor) and abs(m.roll_rad) <= math.pi:
            u = m.input
        else:
            u = self._u
        alpha_q = self._scaled_process_noise(dt)
        s_pred, P_pred = predict(
            self._s, self._P, u, dt, self._model, self._config, self._q_scale, scaled_process_noise=alpha_q
        )
        if not (all_finite(s_pred) and all_finite(P_pred)):
            # the model blew up (e.g. tan φ at |φ| → π/2): keep the last good state
            self._rejected += 1
            return self._held(UpdateStatus.REJECTED, valid=(t - self._t_accepted) <= self._config.max_gap_s)
        self._s, self._P, self._u, self._t = s_pred, P_pred, u, t

        if problem is not None:
            self._rejected += 1
            return self._publish(UpdateStatus.REJECTED, np.zeros(N_MEAS), 0.0)

        result = update(self._s, self._P, m.state, self._config, self._R)
        self._q_scale = adapt_process_noise_scale(self._q_scale, result.nis, dt, self._config)
        if not result.accepted:
            self._gated += 1
            self._consecutive_gated += 1
            if self._consecutive_gated >= self._config.max_consecutive_gated:
                self._resets += 1
                return self._initialise(m, UpdateStatus.RESET_GATED)
            nis = result.nis if math.isfinite(result.nis) else 0.0
            return self._publish(UpdateStatus.GATED, result.innovation, nis)
        self._consecutive_gated = 0
        self._s, self._P = result.state, result.covariance
        self._t_accepted = t
        return self._publish(UpdateStatus.UPDATED, result.innovation, result.nis)

    def predict_to(self, time_s: float, u: np.ndarray | None = None) -> FlightPathEstimate:
        """The estimate predicted to ``time_s`` with the input u (default: the last one), state unchanged.

        For a control tick between samples (asynchronous telemetry): s⁻(t) = φ(s, u, t − t_k) with
        `predict`; the filter's own state stays at its last sample, so the next update predicts from
        there. valid is False when t − t_last_accepted > max_gap_s; a time not after the last sample
        (or a prediction that is not finite) returns the last estimate with that validity.
        """
        last = self._last
        if last is None or not self._initialised:
            return self._invalid(time_s, UpdateStatus.NOT_INITIALISED)
        dt = float(time_s) - self._t
        valid = math.isfinite(dt) and (float(time_s) - self._t_accepted) <= self._config.max_gap_s
        uu = self._u if u is None else np.asarray(u, dtype=float)
        if not (np.isfinite(uu).all() and abs(uu[0]) <= math.pi):
            uu = self._u
        if not (math.isfinite(dt) and dt > 0.0):
            return dataclasses.replace(last, valid=bool(last.valid and valid))
        s_pred, P_pred = predict(self._s, self._P, uu, dt, self._model, self._config, self._q_scale)
        if not (np.isfinite(s_pred).all() and np.isfinite(P_pred).all()):
            return dataclasses.replace(last, valid=False)
        x, d = s_pred[:N_MEAS], s_pred[N_MEAS:]
        # ẋ̂ = f(x̂, u) + d̂ at the predicted time
        rate = np.asarray(self._model.f(x, uu), dtype=float) + d
        if not np.isfinite(rate).all():
            rate = d.copy()
        return FlightPathEstimate(
            time_s=float(time_s),
            state=_frozen(x),
            rate=_frozen(rate),
            disturbance=_frozen(d),
            covariance=_frozen(P_pred),
            input=_frozen(uu),
            valid=bool(valid),
            status=last.status,
            innovation=_frozen(np.zeros(N_MEAS)),
            nis=0.0,
        )

    @property
    def process_noise_scale(self) -> float:
        """The current adaptive factor α ≥ 1 on Q (1 when adaptation is off)."""
        return self._q_scale

    # -- internals ---------------------------------------------------------------------------

    def _scaled_process_noise(self, dt: float) -> np.ndarray:
        """α Q(dt), with Q(dt) = process_noise(dt) evaluated once per distinct dt."""
        Q = self._Q_by_dt.get(dt)
        if Q is None:
            if len(self._Q_by_dt) >= _MAX_CACHED_DT:
                self._Q_by_dt.clear()  # asynchronous telemetry: dt rarely repeats, keep the cache small
            Q = self._Q_by_dt[dt] = _read_only(process_noise(dt, self._config))
        return self._q_scale * Q

    def _initialise(self, m: FlightPathMeasurement, status: UpdateStatus) -> FlightPathEstimate:
        self._s = tidy_state(np.array([m.course_rad, m.flight_path_rad, 0.0, 0.0]), self._config)
        self._P = initial_covariance(self._config)
        self._u = m.input
        self._t = self._t_accepted = float(m.time_s)
        self._consecutive_gated = 0
        # α survives automatic re-initialisation (what it learnt about the disturbance still
        # holds); an explicit reset() clears it with everything else
        self._initialised = True
        return self._publish(status, np.zeros(N_MEAS), 0.0)

    def _publish(self, status: UpdateStatus, innovation: np.ndarray, nis: float) -> FlightPathEstimate:
        # one read-only copy of s; x̂ and d̂ are read-only views of it
        s = _frozen(self._s)
        x, d = s[:N_MEAS], s[N_MEAS:]
        # ẋ̂ = f(x̂, u) + d̂ (χ̂ wrapped is fine: f is 2π-periodic in χ); a new array, frozen in place
        rate = np.asarray(self._model.f(x, self._u), dtype=float) + d
        if not (math.isfinite(rate[0]) and math.isfinite(rate[1])):
            rate = d.copy()
        rate.setflags(write=False)
        valid = self._initialised and (self._t - self._t_accepted) <= self._config.max_gap_s
        self._last = FlightPathEstimate(
            time_s=self._t,
            state=x,
            rate=rate,
            disturbance=d,
            covariance=_frozen(self._P),
            input=_frozen(self._u),
            valid=bool(valid),
            status=status,
            innovation=_frozen(innovation),
            nis=float(nis),
        )
        return self._last

    def _held(self, status: UpdateStatus, valid: bool | None = None) -> FlightPathEstimate:
        last = self._last
        if last is None:
            return self._publish(status, np.zeros(N_MEAS), 0.0)
        self._last = FlightPathEstimate(
            time_s=last.time_s,
            state=last.state,
            rate=last.rate,
            disturbance=last.disturbance,
            covariance=last.covariance,
            input=last.input,
            valid=last.valid if valid is None else valid,
            status=status,
            innovation=_frozen(np.zeros(N_MEAS)),
            nis=0.0,
        )
        return self._last

    def _invalid(self, time_s: float, status: UpdateStatus) -> FlightPathEstimate:
        z2 = np.zeros(N_MEAS)
        # an invalid estimate still carries a finite time: the sample's, else 0
        t = float(time_s) if math.isfinite(time_s) else 0.0
        return FlightPathEstimate(
            time_s=t,
            state=_frozen(z2),
            rate=_frozen(z2),
            disturbance=_frozen(z2),
            covariance=_frozen(initial_covariance(self._config)),
            input=_frozen(np.array([0.0, 1.0])),
            valid=False,
            status=status,
            innovation=_frozen(z2),
            nis=0.0,
        )
