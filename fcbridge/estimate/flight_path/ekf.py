"""Pure EKF steps for the flight-path state s = (χ, γ, d_χ, d_γ): `transition`, `predict`, `update` (numpy only).

Functions in the filterpy style: arrays in, arrays out, no state kept between calls; each line of
linear algebra is preceded by the equation it implements. `FlightPathEstimator` is the stateful
wrapper that screens samples and dt around them. `transition` has a scalar twin for
`FixedWingKinematic` (the daemon's model), bit-identical to the array code and ≈ 6× cheaper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fcbridge.estimate.flight_path.config import EstimatorConfig
from fcbridge.plant import FixedWingKinematic
from fcbridge.units import wrap_angle

__all__ = [
    "N_MEAS",
    "N_STATE",
    "FlightPathModel",
    "InnovationResult",
    "adapt_process_noise_scale",
    "initial_covariance",
    "measurement_noise",
    "predict",
    "process_noise",
    "tidy_state",
    "transition",
    "update",
]

# Filter state s = (χ, γ, d_χ, d_γ); measurement z = (χ_m, γ_m).
N_STATE = 4
N_MEAS = 2

# H = [I₂ 0₂] : (2, 4), the measurement picks x out of s; [0₂ I₂] picks d.
_H = np.hstack([np.eye(N_MEAS), np.zeros((N_MEAS, N_MEAS))])
_H_T = _H.T  # made once: `update` would otherwise make this view twice per call
_SELECT_D = np.hstack([np.zeros((N_MEAS, N_MEAS)), np.eye(N_MEAS)])
_EYE4 = np.eye(N_STATE)
# Patterns of Q: the x–x, x–d (both off-diagonal blocks) and d–d blocks, per channel.
_Q_XX = np.diag([1.0, 1.0, 0.0, 0.0])
_Q_DD = np.diag([0.0, 0.0, 1.0, 1.0])
_Q_XD = np.zeros((N_STATE, N_STATE))
_Q_XD[0, 2] = _Q_XD[2, 0] = _Q_XD[1, 3] = _Q_XD[3, 1] = 1.0
_RK4 = ((0.0, 1.0), (0.5, 2.0), (0.5, 2.0), (1.0, 1.0))  # (c_j, w_j)
for _a in (_H, _H_T, _SELECT_D, _EYE4, _Q_XX, _Q_DD, _Q_XD):
    _a.setflags(write=False)


class FlightPathModel(Protocol):
    """The part of a PlantModel the filter needs: ẋ = f(x, u), A = ∂f/∂x.

    x : (2,) = (χ, γ) rad, u : (2,) = (φ rad, n_z g); f : (2,), A : (2, 2).
    `fcbridge.plant.FixedWingKinematic` satisfies it; its airspeed is the model's V.
    """

    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray: ...

    def A(self, x: np.ndarray, u: np.ndarray) -> np.ndarray: ...


def process_noise(dt_s: float, config: EstimatorConfig) -> np.ndarray:
    """Discrete process noise Q : (4, 4) of the integrated random walk over dt.

    Per channel, from ẋ = d + w_x, ḋ = w_d (A neglected inside one step)::

        Q_xx = q_x dt + q_d dt³/3,   Q_xd = q_d dt²/2,   Q_dd = q_d dt
    """
    qx, qd = config.state_psd_rad2_s, config.disturbance_psd_rad2_s3
    # Q = Q_xx ⊗ [x–x] + Q_xd ⊗ [x–d] + Q_dd ⊗ [d–d], each block diagonal over the two channels
    return (qx * dt_s + qd * dt_s**3 / 3.0) * _Q_XX + (qd * dt_s**2 / 2.0) * _Q_XD + (qd * dt_s) * _Q_DD


def measurement_noise(config: EstimatorConfig) -> np.ndarray:
    """R = diag(σ_χ², σ_γ²) : (2, 2)."""
    return np.diag([config.course_std_rad**2, config.flight_path_std_rad**2])


def initial_covariance(config: EstimatorConfig) -> np.ndarray:
    """P₀ = diag(σ_χ², σ_γ², σ_d0², σ_d0²) : (4, 4): x from one measurement, d from the prior."""
    sd2 = config.initial_disturbance_std_rad_s**2
    return np.diag([config.course_std_rad**2, config.flight_path_std_rad**2, sd2, sd2])


def transition(state: np.ndarray, u: np.ndarray, dt_s: float, model: FlightPathModel) -> tuple[np.ndarray, np.ndarray]:
    """One RK4 step of ẋ = f(x, u) + d, ḋ = 0 with u and d held, and its exact Jacobian.

    s = (χ, γ, d_χ, d_γ) : (4,), u : (2,). Returns (s⁺ : (4,), F = ∂s⁺/∂s : (4, 4)).
    χ is propagated unwrapped (the caller wraps). With g(x) = f(x, u) + d and stage points
    x₁ = x, x₂ = x + h/2 k₁, x₃ = x + h/2 k₂, x₄ = x + h k₃, k_j = g(x_j)::

        x⁺ = x + h/6 (k₁ + 2k₂ + 2k₃ + k₄),   d⁺ = d
        ∂k_j/∂s = A(x_j) ∂x_j/∂s + [0 I],   ∂x_j/∂s = [I 0] + c_j h ∂k_{j−1}/∂s
        F = [[I 0] + h/6 (J₁ + 2J₂ + 2J₃ + J₄)], [0 I]]
    """
    if type(model) is FixedWingKinematic:
        fast = _transition_fixed_wing(state, u, float(dt_s), model)
        if fast is not None:
            return fast
    return _transition_generic(state, u, dt_s, model)


def _transition_generic(
    state: np.ndarray, u: np.ndarray, dt_s: float, model: FlightPathModel
) -> tuple[np.ndarray, np.ndarray]:
    """`transition` for any model, in arrays (the equations are in its docstring)."""
    s = np.asarray(state, dtype=float)
    x, d = s[:N_MEAS], s[N_MEAS:]
    h = float(dt_s)
    k_sum = np.zeros(N_MEAS)
    J_sum = np.zeros((N_MEAS, N_STATE))
    x_j, M_j = x, _H  # stage 1: x₁ = x, ∂x₁/∂s = [I 0]
    k_j, J_j = k_sum, J_sum  # (unused before stage 2 sets them)
    for c, w in _RK4:
        if c:
            # x_j = x + c_j h k_{j−1};  ∂x_j/∂s = [I 0] + c_j h J_{j−1}
            x_j = x + (c * h) * k_j
            M_j = _H + (c * h) * J_j
        # k_j = f(x_j, u) + d;  J_j = A(x_j) M_j + [0 I]
        k_j = np.asarray(model.f(x_j, u), dtype=float) + d
        J_j = np.asarray(model.A(x_j, u), dtype=float) @ M_j + _SELECT_D
        # Σ w_j k_j;  Σ w_j J_j
        k_sum += w * k_j
        J_sum += w * J_j
    s_next = np.empty(N_STATE)
    F = np.empty((N_STATE, N_STATE))
    # x⁺ = x + h/6 Σ w_j k_j ;  d⁺ = d
    s_next[:N_MEAS] = x + (h / 6.0) * k_sum
    s_next[N_MEAS:] = d
    # F = [[I 0] + h/6 Σ w_j J_j], [0 I]]
    F[:N_MEAS] = _H + (h / 6.0) * J_sum
    F[N_MEAS:] = _SELECT_D
    return s_next, F


def _transition_fixed_wing(
    state: np.ndarray, u: np.ndarray, h: float, model: FixedWingKinematic
) -> tuple[np.ndarray, np.ndarray] | None:
    """`_transition_generic` for `FixedWingKinematic`, in scalars: the same IEEE operations, ≈ 6× cheaper.

    The model's f = [k tan φ, k (n_z cos φ − cos γ)] and A = [[0, 0], [0, k sin γ]], k = g/V, so
    with u held tan φ and n_z cos φ are evaluated once, and A(x_j) M_j + [0 I] has row 0 = [0 0 1 0]
    and row 1 = a_j M_j[1] + [0 0 0 1]: each entry has one non-zero product, so the array code's
    sums and matmul round exactly like these scalars (the ``+ 0.0`` keeps its signed zeros). A
    non-finite result returns None and the caller takes the array path, whose NaN pattern differs.
    tests/test_estimate_flight_path.py checks both paths agree bit for bit.
    """
    x0, x1, d0, d1 = np.asarray(state, dtype=float).tolist()
    k = model.gravity_m_s2 / model.airspeed_m_s
    phi, nz = u[0], u[1]
    # k_χ = f_χ + d_χ is the same at every stage: χ̇ does not depend on x
    kc = float(k * np.tan(phi)) + d0
    nz_cos_phi = float(nz * np.cos(phi))
    ks0 = ks1 = 0.0  # Σ w_j k_j
    js10 = js11 = js12 = js13 = 0.0  # Σ w_j J_j, row 1 (row 0 sums to [0 0 6 0])
    g_j, m0, m1, m2, m3 = x1, 0.0, 1.0, 0.0, 0.0  # stage 1: γ₁ = γ, M₁[1] = [0 1 0 0]
    kg = j10 = j11 = j12 = j13 = 0.0
    for c, w in _RK4:
        if c:
            ch = c * h
            g_j = x1 + ch * kg
            m0, m1, m2, m3 = 0.0 + ch * j10, 1.0 + ch * j11, 0.0 + ch * j12, 0.0 + ch * j13
        kg = float(k * (nz_cos_phi - np.cos(g_j))) + d1
        a = float(k * np.sin(g_j))
        j10, j11, j12, j13 = a * m0 + 0.0, a * m1 + 0.0, a * m2 + 0.0, a * m3 + 1.0
        ks0 += w * kc
        ks1 += w * kg
        js10 += w * j10
        js11 += w * j11
        js12 += w * j12
        js13 += w * j13
    h6 = h / 6.0
    f10, f11, f12, f13 = 0.0 + h6 * js10, 1.0 + h6 * js11, 0.0 + h6 * js12, 0.0 + h6 * js13
    x0n, x1n = x0 + h6 * ks0, x1 + h6 * ks1
    f02 = 0.0 + h6 * 6.0
    if not math.isfinite(x0n + x1n + d0 + d1 + f10 + f11 + f12 + f13 + f02):
        return None
    s_next = np.array([x0n, x1n, d0, d1])
    # F = [[1 0 (h/6)·6 0], [f₁₀ f₁₁ f₁₂ f₁₃], [0 I]]: I₄ with two entries set is cheaper than a nested list
    F = _EYE4.copy()
    F[0, 2] = f02
    F[1] = (f10, f11, f12, f13)
    return s_next, F


def tidy_state(state: np.ndarray, config: EstimatorConfig) -> np.ndarray:
    """Wrap χ to (−π, π] and clip γ to |γ| ≤ π/2 − margin: s : (4,) → (4,), a copy."""
    return _tidy_in_place(state.copy(), config)


def _tidy_in_place(out: np.ndarray, config: EstimatorConfig) -> np.ndarray:
    """`tidy_state` on an array the caller owns (a fresh result: copying it again would be waste)."""
    out[0] = wrap_angle(out[0])
    lim = 0.5 * math.pi - config.flight_path_margin_rad
    out[1] = min(max(out[1], -lim), lim)
    return out


def predict(
    state: np.ndarray,
    covariance: np.ndarray,
    u: np.ndarray,
    dt_s: float,
    model: FlightPathModel,
    config: EstimatorConfig,
    process_noise_scale: float = 1.0,
    scaled_process_noise: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """EKF prediction over dt_s > 0 with the input u held.

    state s : (4,), covariance P : (4, 4), u : (2,); α = process_noise_scale ≥ 1 scales Q (see
    `adapt_process_noise_scale`). Returns (s⁻ : (4,), P⁻ : (4, 4)), χ wrapped, γ clipped.
    scaled_process_noise, if given, is α Q = ``process_noise_scale * process_noise(dt_s, config)``
    already evaluated (the estimator caches it while dt and α repeat); it replaces that product.
    Raises ValueError for dt_s ≤ 0 or non-finite (the stateful class screens dt first).
    """
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be finite and > 0, got {dt_s}")
    if scaled_process_noise is None:
        scaled_process_noise = process_noise_scale * process_noise(dt_s, config)
    # s⁻ = φ(s, u, dt);  F = ∂φ/∂s
    s_pred, F = transition(state, u, dt_s, model)
    # P⁻ = F P Fᵀ + α Q
    P_pred = F @ covariance @ F.T + scaled_process_noise
    # P⁻ = (P⁻ + P⁻ᵀ)/2, symmetrised against rounding
    P_pred = 0.5 * (P_pred + P_pred.T)
    # s_pred is transition's own new array: tidy it without a copy
    return _tidy_in_place(s_pred, config), P_pred


@dataclass(frozen=True, slots=True)
class InnovationResult:
    """Result of one measurement update.

    state : (4,), covariance : (4, 4) posterior (equal to the prior when not accepted);
    innovation y : (2,) (χ part wrapped); innovation_covariance S : (2, 2);
    nis = yᵀ S⁻¹ y (normalised innovation squared, χ²(2) under the model); accepted = nis ≤ gate.
    """

    state: np.ndarray
    covariance: np.ndarray
    innovation: np.ndarray
    innovation_covariance: np.ndarray
    nis: float
    accepted: bool


def update(
    state: np.ndarray,
    covariance: np.ndarray,
    z: np.ndarray,
    config: EstimatorConfig,
    noise: np.ndarray | None = None,
) -> InnovationResult:
    """EKF measurement update with z = H s + v, H = [I 0], and a χ² innovation gate.

    state s⁻ : (4,), covariance P⁻ : (4, 4), z = (χ_m, γ_m) : (2,). The residual wraps χ, so a
    measurement at −π + ε updates an estimate at π − ε by 2ε, not by −2π + 2ε. The covariance
    uses the Joseph form, which stays symmetric positive definite with R ≪ P. noise, if given, is
    R = ``measurement_noise(config)`` already evaluated (the estimator keeps it: config is frozen).
    """
    H, H_T = _H, _H_T
    # R = diag(σ_χ², σ_γ²)
    R = measurement_noise(config) if noise is None else noise
    # y = z − H s⁻, with y_χ wrapped to (−π, π]
    y = np.asarray(z, dtype=float) - H @ state
    y[0] = wrap_angle(y[0])
    # S = H P⁻ Hᵀ + R
    S = H @ covariance @ H_T + R
    # S⁻¹ in closed form (2×2, SPD): [[s₂₂, −s₁₂], [−s₂₁, s₁₁]] / det S
    s00, s01, s10, s11 = S.ravel().tolist()  # floats: cheaper than four array look-ups each
    det = s00 * s11 - s01 * s10
    if not (math.isfinite(det) and det > 0.0):
        return InnovationResult(state.copy(), covariance.copy(), y, S, math.inf, False)
    S_inv = np.array([[s11, -s01], [-s10, s00]]) / det
    # NIS = yᵀ S⁻¹ y
    nis = float(y @ S_inv @ y)
    if not (math.isfinite(nis) and nis <= config.gate_chi2):
        return InnovationResult(state.copy(), covariance.copy(), y, S, nis, False)
    # K = P⁻ Hᵀ S⁻¹ : (4, 2)
    K = covariance @ H_T @ S_inv
    # s = s⁻ + K y
    s_post = state + K @ y
    # P = (I − K H) P⁻ (I − K H)ᵀ + K R Kᵀ   (Joseph form)
    I_KH = _EYE4 - K @ H
    P_post = I_KH @ covariance @ I_KH.T + K @ R @ K.T
    # P = (P + Pᵀ)/2, symmetrised against rounding
    P_post = 0.5 * (P_post + P_post.T)
    return InnovationResult(_tidy_in_place(s_post, config), P_post, y, S, nis, True)  # s_post is new


def adapt_process_noise_scale(scale: float, nis: float, dt_s: float, config: EstimatorConfig) -> float:
    """Covariance matching on the NIS: the next process-noise factor α.

        α⁺ = clip(α · exp(β (min(NIS, gate)/2 − 1)), 1, α_max),   β = min(1, dt/τ)

    Its fixed point is E[NIS] = 2 = dim z (a consistent filter). NIS is clipped at the gate so
    one outlier raises α by at most exp(β (gate/2 − 1)); a non-finite NIS counts as the gate.
    Returns α unchanged when τ = adaptive_time_constant_s = 0 (adaptation off).
    """
    tau = config.adaptive_time_constant_s
    if tau <= 0.0:
        return scale
    nis_c = min(nis, config.gate_chi2) if math.isfinite(nis) else config.gate_chi2
    if not math.isfinite(nis_c):
        return scale  # gate disabled and NIS non-finite: no information
    beta = min(1.0, dt_s / tau)
    # the exponent is capped so a disabled gate cannot overflow exp
    step = min(beta * (0.5 * nis_c - 1.0), 5.0)
    return min(max(scale * math.exp(step), 1.0), config.max_process_noise_scale)
