"""The control tick: error from the estimate, verified ΔK at the current state, velocity-form PID step, and the
certificate flags of the gain actually applied."""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from fcbridge.arrays import all_finite
from fcbridge.compensation import online_policy
from fcbridge.config.model import Config
from fcbridge.control.certificate import certified_decay_rate_factored, inverse_cholesky_factor
from fcbridge.control.disturbance_clamp import clamp_bound, clamp_disturbance
from fcbridge.control.jacobian import closed_loop_blocks, closed_loop_jacobian
from fcbridge.control.pid import CommandLimits, pid_step
from fcbridge.control.region.certificate import SaturationRegion
from fcbridge.control.region.flags import CertificateFlags, RegionFactors, certificate_flags, flags_from_verified_rate
from fcbridge.control.region.flags_batch import FlagLog
from fcbridge.control.stage2.policy import RegionCompensationPolicy, VerifiedFallbackPolicy
from fcbridge.control.stage2.tracking_policy import TrackingCompensationPolicy
from fcbridge.gains import GainSet, paper_delta_k
from fcbridge.plant import PlantModel
from fcbridge.units import wrap_angle
from fcbridge.validation import ConfigError

# an estimated angular rate beyond this is a broken estimate, not an aircraft (rad/s)
_MAX_STATE_RATE_RAD_S = 100.0

__all__ = [
    "ControlTick",
    "Controller",
    "limits_from_config",
    "build_controller",
    "region_fits_config",
]


@dataclass(frozen=True, slots=True)
class ControlTick:
    """What one tick decided. u : (m,) command for the next period; e, e_dot : (n,);
    delta_k : (m, 2n) applied; tau: the stage-2 (frozen-time, unsaturated) rate of K + ΔK at this
    state (−inf if none); verified: that rate ≥ compensation.tau_min (the policy's acceptance, not a certificate);
    certified: the strict flag, the saturation-aware certificate holds for the gain applied (flags);
    saturated_channels : (m,) a rate or value limit was active per input; status/source from stage 2;
    u_held : (m,) u_k, the command held while the estimate was taken (the u of ξ̂ and of J);
    k_applied : (m, 2n) K + ΔK, the gain of this tick's rate command and flags; x_hat : (n,) the estimate the
    tick acted on; stage2_time_s: the whole stage-2 step of an online tick (objective, solve, verification,
    fallback; solve_time_s is the solver's share of it), 0 without online ΔK."""

    ok: bool
    u: np.ndarray
    u_dot: np.ndarray
    e: np.ndarray
    e_dot: np.ndarray
    delta_k: np.ndarray
    tau: float
    certified: bool
    saturated: bool
    status: str
    source: str
    solve_time_s: float
    tick_time_s: float
    verified: bool = False
    flags: CertificateFlags | None = None
    saturated_channels: np.ndarray | None = None
    u_held: np.ndarray | None = None
    k_applied: np.ndarray | None = None
    x_hat: np.ndarray | None = None
    stage2_time_s: float = 0.0


def limits_from_config(config: Config) -> CommandLimits:
    """[φ, n_z] limits in SI from the [limits] section."""
    lim = config.limits
    r = math.radians(lim.roll_max_deg)
    rr = math.radians(lim.roll_rate_max_deg_s)
    return CommandLimits(
        u_min=np.array([-r, lim.load_factor_min]),
        u_max=np.array([r, lim.load_factor_max]),
        rate_min=np.array([-rr, -lim.load_factor_rate_max_per_s]),
        rate_max=np.array([rr, lim.load_factor_rate_max_per_s]),
    )


class Controller:
    """Velocity-form MIMO PID with online ΔK; `tick` never raises and never returns a non-finite u.

    compensation: "online" (sound stage 2 each tick), "off" (K only), or "fixed" (a constant ΔK,
    e.g. the paper's, applied as given and only reported as certified where numpy confirms it).
    """

    def __init__(
        self,
        plant: PlantModel,
        gains: GainSet,
        limits: CommandLimits,
        reference: np.ndarray,
        *,
        compensation: str = "online",
        policy: VerifiedFallbackPolicy | None = None,
        fixed_delta_k: np.ndarray | None = None,
        tau_min: float = 1e-3,
        angle_states: tuple[bool, ...] = (True, False),
        tau_min_fraction: float = 0.5,
    ) -> None:
        if compensation == "online" and policy is None:
            raise ValueError("online compensation needs a CompensationPolicy")
        if compensation == "fixed" and fixed_delta_k is None:
            raise ValueError("fixed compensation needs fixed_delta_k")
        self.plant, self.limits, self.compensation = plant, limits, compensation
        self._policy, self._tau_min = policy, tau_min
        self._tracking = isinstance(policy, TrackingCompensationPolicy)
        # the stated requirement behind lmi_ok: a tick's sector rate ≥ this fraction of the designed β
        self._tau_min_fraction = tau_min_fraction
        self._fixed = fixed_delta_k
        if len(angle_states) != plant.n_states:
            raise ValueError(f"angle_states must have one flag per state ({plant.n_states}), got {len(angle_states)}")
        self._angle_index = tuple(i for i, a in enumerate(angle_states) if a)
        self._not_angle = tuple(i for i, a in enumerate(angle_states) if not a)
        self.set_gains(gains)
        self.reference = np.asarray(reference, dtype=float)
        self._u: np.ndarray | None = None

    def set_gains(self, gains: GainSet) -> None:
        """Swap K and P (used when a ground station changes a gain); stage 2 restarts from ΔK = 0."""
        self.gains = gains
        self._P_factor = inverse_cholesky_factor(gains.P)
        self._region = gains.region
        self._factors = RegionFactors(gains.region) if gains.region is not None else None
        self._d_clamp = clamp_bound(gains.region)
        self.certificate_tau_min = self._tau_min_fraction * gains.region.beta if gains.region is not None else math.inf
        # the region policy's verified rate is the sector rate of exactly the gain flown only while the policy
        # was built for this K and region (set_gains with a new K keeps the old policy until it is rebuilt)
        pr = self._policy.problem if isinstance(self._policy, RegionCompensationPolicy) else None
        self._share_rate = (
            self.compensation == "online"
            and pr is not None
            and gains.region is not None
            and pr.region is gains.region
            and pr.K.shape == gains.K.shape
            and bool(np.array_equal(pr.K, gains.K))
        )
        if self._policy is not None:
            self._policy.reset()
        self._flag_log: FlagLog | None = None  # a deferral belongs to the gains it began with

    def defer_flags(self) -> FlagLog:
        """From now on each tick records the inputs of its flags (and, fixed or off, of its frozen rate) in the
        returned FlagLog instead of computing them (flags None, certified False, tau NaN): for an offline run, where
        the flags never feed back. set_gains ends it."""
        dk = {"online": None, "fixed": self._fixed}.get(self.compensation, np.zeros_like(self.gains.K))
        self._flag_log = FlagLog(
            self._region, self._factors, self.certificate_tau_min, dk, self.gains.P, self._P_factor, self.gains.K
        )
        return self._flag_log

    def tick_flags(self) -> None:
        """Each tick computes its own flags again (ends defer_flags)."""
        self._flag_log = None

    @property
    def region(self) -> SaturationRegion | None:
        """The saturation-aware certificate the flags are checked against (None: nothing is certified)."""
        return self._region

    @property
    def policy(self) -> VerifiedFallbackPolicy | None:
        return self._policy

    @property
    def command(self) -> np.ndarray | None:
        return None if self._u is None else self._u.copy()

    def reset(self, u_measured: np.ndarray) -> None:
        """Start the integrator bumplessly from the measured (φ, n_z), clipped to the limits."""
        u = np.asarray(u_measured, dtype=float)
        if u.shape != (self.plant.n_inputs,) or not np.all(np.isfinite(u)):
            u = self.plant.trim()[1]
        self._u = np.clip(u, self.limits.u_min, self.limits.u_max)
        if self._policy is not None:
            self._policy.reset()

    def _hold(self, status: str, t0: float) -> ControlTick:
        n, m = self.plant.n_states, self.plant.n_inputs
        u = self._u if self._u is not None else self.plant.trim()[1]
        return ControlTick(
            False,
            u.copy(),
            np.zeros(m),
            np.full(n, math.nan),
            np.full(n, math.nan),
            np.zeros((m, 2 * n)),
            float("-inf"),
            False,
            False,
            status,
            "hold",
            0.0,
            time.perf_counter() - t0,
        )

    def tick(self, x: np.ndarray, x_dot: np.ndarray, dt_s: float) -> ControlTick:
        """One control period: x, ẋ : (n,) estimate; returns the command to hold for the next dt_s."""
        t0 = time.perf_counter()
        try:
            return self._tick(np.asarray(x, dtype=float), np.asarray(x_dot, dtype=float), float(dt_s), t0)
        except Exception as exc:  # the control tick must never raise: hold and say why
            return self._hold(f"error: {type(exc).__name__}: {exc}", t0)

    def _tick(self, x: np.ndarray, x_dot: np.ndarray, dt_s: float, t0: float) -> ControlTick:
        n, m = self.plant.n_states, self.plant.n_inputs
        if self._u is None:
            self.reset(self.plant.trim()[1])
        # n floats each: scalar tests are cheaper than array reductions here
        xs, xds = (x.tolist(), x_dot.tolist()) if x.shape == x_dot.shape == (n,) else ([math.nan], [])
        if not (all(map(math.isfinite, xs)) and all(map(math.isfinite, xds))):
            return self._hold("invalid_state", t0)
        if any(abs(xs[i]) > math.pi for i in self._not_angle) or any(abs(v) > _MAX_STATE_RATE_RAD_S for v in xds):
            # finite but not a flight state (|γ| beyond 180°, rates of a tumbling estimate): nothing to act on
            return self._hold("implausible_state", t0)
        if not (math.isfinite(dt_s) and dt_s > 0):
            return self._hold("invalid_dt", t0)
        u = self._u
        # e = x_r − x (course wrapped), ė = −ẋ for constant references
        e = self.reference - x
        for i in self._angle_index:
            # one float at a time: wrap_angle's scalar path is its array path bit for bit, at a fraction of the cost
            e[i] = wrap_angle(float(e[i]))
        L1, L2 = closed_loop_blocks(self.plant.A(x, u), self.plant.B(x, u))
        K, log = self.gains.K, self._flag_log
        # J = L1 + L2K, the policy's input; without online ΔK only the frozen rate needs it (deferred: FlagLog's)
        J = closed_loop_jacobian(L1, L2, K) if log is None or self.compensation == "online" else None
        # ξ̂ = (−f(x̂, u), ê): the certificate state at the estimate, with u the command being held
        xi = np.concatenate([-np.asarray(self.plant.f(x, u), dtype=float), e])
        if not all_finite(xi):
            return self._hold("invalid_state", t0)
        d_hat = x_dot + xi[:n]  # d̂ = ẋ̂ − f(x̂, u) = ẋ̂ + ξ̂[:n], the estimate's disturbance
        e_dot = self._error_rate(x_dot, xi[:n], d_hat)
        dK, tau, verified, status, source, solve_time, stage2_time = self._compensate(J, L2, xi, n, m)
        Ka = K + dK
        flags = self._flags(L1, L2, Ka, xi, d_hat, tau, dt_s) if log is None else None
        step = pid_step(u, e, e_dot, Ka, self.limits, dt_s)
        if not all_finite(step.u):
            return self._hold("non_finite_command", t0)
        self._u = step.u
        if log is not None:
            log.add(L1, L2, Ka, xi, d_hat, dt_s, tau if self._share_rate and math.isfinite(tau) else math.nan)
        return ControlTick(
            True,
            step.u.copy(),
            step.u_dot,
            e,
            e_dot,
            dK,
            float(tau),
            flags is not None and flags.certified,
            step.saturated,
            status,
            source,
            solve_time,
            time.perf_counter() - t0,
            bool(verified),
            flags,
            step.rate_limited | step.value_limited,
            u.copy(),
            Ka,
            x.copy(),
            stage2_time,
        )

    def _error_rate(self, x_dot: np.ndarray, minus_f: np.ndarray, d_hat: np.ndarray) -> np.ndarray:
        """ė : (n,), the error rate flown: ė = −(f + d̂_c), d̂_c = clamp_disturbance(d̂, d̄) (the certificate's second
        channel, |d̂_c| ≤ d̄ by construction); ė = −ẋ̂ bit for bit on every channel the clamp leaves alone,
        ξ̂_i − d̂_c,i where it acts. No clamp (ė = −ẋ̂) where the region makes no claim under disturbance."""
        if self._d_clamp is None:
            return -x_dot
        d_c, clamped = clamp_disturbance(d_hat, self._d_clamp)
        return np.where(clamped, minus_f - d_c, -x_dot) if any(clamped.tolist()) else -x_dot

    def _flags(
        self, L1: np.ndarray, L2: np.ndarray, Ka: np.ndarray, xi: np.ndarray, d_hat: np.ndarray, tau: float, dt_s: float
    ) -> CertificateFlags:
        """The certificate flags of K + ΔK at this state; d_hat : (n,) the estimate's disturbance before the clamp,
        which `certified` requires within d̄ (the estimate must not contradict the assumption |d| ≤ d̄)."""
        if self._share_rate and math.isfinite(tau):
            # the verifier has just checked this very gain at this state: reuse its rate, rows and norm
            return flags_from_verified_rate(
                self._region, xi, float(tau), self.certificate_tau_min, Ka, L1, L2, dt_s, self._factors, d_hat
            )
        J = closed_loop_jacobian(L1, L2, Ka)
        return certificate_flags(self._region, Ka, J, L2, xi, self.certificate_tau_min, self._factors, L1, dt_s, d_hat)

    def _compensate(
        self, J: np.ndarray, L2: np.ndarray, xi: np.ndarray, n: int, m: int
    ) -> tuple[np.ndarray, float, bool, str, str, float, float]:
        """This tick's ΔK and its stage-2 rate: (ΔK, τ, verified, status, source, solve time, stage-2 step time).

        Online: the policy's answer (an error-dependent objective's policy also gets ξ̂ : (2n,)). Fixed or off: the constant (or zero) ΔK with its frozen rate for V = ẽᵀPẽ,
        τ = −λ_max(L⁻¹(J_dᵀP + PJ_d)L⁻ᵀ), J_d = J + L2ΔK, P = LLᵀ (−inf when P has no factor).
        """
        if self.compensation == "online":
            t0 = time.perf_counter()
            res = self._policy.step(J, L2, xi) if self._tracking else self._policy.step(J, L2)
            step_s = time.perf_counter() - t0
            return res.delta_k, res.tau, res.verified, res.status, res.source, res.solve_time_s, step_s
        dK = self._fixed if self.compensation == "fixed" else np.zeros((m, 2 * n))
        if self._flag_log is not None:  # the FlagLog computes the frozen rate
            return dK, math.nan, False, "fixed", self.compensation, 0.0, 0.0
        P = self.gains.P
        Jd = J + L2 @ dK
        tau = (
            certified_decay_rate_factored(Jd.T @ P + P @ Jd, self._P_factor)
            if self._P_factor is not None
            else float("-inf")
        )
        return dK, tau, tau >= self._tau_min, "fixed", self.compensation, 0.0, 0.0


def build_controller(
    config: Config, gains: GainSet, plant: PlantModel, compensation: str | None = None, *, enforce_budget: bool = False
) -> Controller:
    """A Controller wired from the config: limits, reference, stage-2 backend, compensation mode
    (online, off, paper_fixed: the paper's printed ΔK, fixed: controller.delta_k_fixed).

    enforce_budget: reject stage-2 answers slower than compensation.solve_budget_ms (real time only:
    a wall-clock decision would make a lockstep run depend on machine load).
    """
    comp = compensation or config.controller.compensation
    c = config.compensation
    limits = limits_from_config(config)
    ref = config.scenario.reference
    if gains.region is not None and not region_fits_config(gains.region, config):
        # the region was designed for other limits: a clip could act inside E, so it proves nothing here
        gains = dataclasses.replace(gains, region=None, region_vertices=None)
    frac = config.certificate.tau_min_fraction
    if comp == "online":
        policy = online_policy(config, gains, plant, 1e-3 * c.solve_budget_ms if enforce_budget else None)
        return Controller(
            plant, gains, limits, ref, compensation="online", policy=policy, tau_min=c.tau_min, tau_min_fraction=frac
        )
    if comp in ("paper_fixed", "fixed"):
        # a constant ΔK: the paper's printed one, or the configured one (e.g. a sweep's calibrated time-mean)
        fixed = paper_delta_k(config.paper) if comp == "paper_fixed" else _configured_delta_k(config, plant)
        return Controller(
            plant,
            gains,
            limits,
            ref,
            compensation="fixed",
            fixed_delta_k=fixed,
            tau_min=c.tau_min,
            tau_min_fraction=frac,
        )
    return Controller(plant, gains, limits, ref, compensation="off", tau_min=c.tau_min, tau_min_fraction=frac)


def _configured_delta_k(config: Config, plant: PlantModel) -> np.ndarray:
    """controller.delta_k_fixed as an (m, 2n) array, held to the stage-1 gain bound ‖ΔK‖₂ ≤ design.k_max."""
    shape = (plant.n_inputs, 2 * plant.n_states)
    dk = np.array(config.controller.delta_k_fixed, dtype=float).reshape(-1)
    if dk.size != shape[0] * shape[1]:
        raise ConfigError(f'controller.delta_k_fixed must be a {shape[0]}×{shape[1]} array for compensation "fixed"')
    dk = dk.reshape(shape)
    norm = float(np.linalg.norm(dk, 2))
    if norm > config.design.k_max:
        raise ConfigError(
            f"controller.delta_k_fixed must have ‖ΔK‖₂ ≤ design.k_max = {config.design.k_max}, got {norm:.6g}"
        )
    return dk


def region_fits_config(region: SaturationRegion, config: Config) -> bool:
    """Whether a region designed elsewhere still holds under this config's limits: its rate limits no larger
    than the configured ones and its value bounds no looser than this envelope's (limits may have changed)."""
    from fcbridge.control.region.envelope import value_constraints
    from fcbridge.gains import envelope_from_config

    lim = config.limits
    rates = np.array([math.radians(lim.roll_rate_max_deg_s), lim.load_factor_rate_max_per_s])
    try:
        H, b = value_constraints(envelope_from_config(config))
    except (ValueError, ConfigError):
        return False
    if region.rate_limits.shape != rates.shape or region.value_rows.shape != H.shape:
        return False
    return bool(
        np.all(region.rate_limits <= rates * (1 + 1e-12))
        and np.allclose(region.value_rows, H)
        and np.all(region.value_bounds <= b * (1 + 1e-12))
    )
