"""Error-dependent stage-2 objectives over the region constraint set: ½xᵀQx + qᵀx built from the tick's state.

The constraint set is the region problem's (fcbridge.control.stage2.problems.region: the sector LMI at the
current J with K + ΔK, the level-set cones, ‖K + ΔK‖₂ ≤ k_max, the box) with two additions that only shrink
it: τ ≥ τ_floor = τ_min (1 + tau_margin) (at least the rate the policy accepts, so the solver looks only where
the verifier will say yes) and the box radius min(δ, trust_region) (the trust region of the linearised
objectives). The verifier and the fallback are the region policy's, so what `certified` means does not change.

Why the margin: an error-dependent objective pays nothing for τ, so its answer sits on τ = τ_floor, and the
flags' sampled-data rate at the control period (fcbridge.control.region.sampled_data), which the continuous
sector LMI does not bound, then falls below τ_min (on the default kinematic run by up to 0.03 at τ_min ≈ 0.083):
certified_nominal is lost inside E. Raising the floor keeps that headroom; its size is calibrated
(tools/calibrate_tracking.py).

Variables x = (vec_r ΔK, τ, vec_r w) : (nv,), nk = mN entries of ΔK first. With ẽ = ξ̂ the certificate
state estimate at this tick (ξ̂ = (−f(x̂, u), ê)), S : (N, N) the Riccati solution of the [lqr] weights and
W : (N, N) their state weight Q:

* "cost_to_go":  f = ẽ₊ᵀ S ẽ₊ + (ρ_e ‖ẽ‖² + ρ_0) ‖ΔK‖²_w,   ẽ₊ = ẽ + h (J + L2 ΔK) ẽ
  (one Euler step of the closed loop over h with the command rate held);
* "horizon":     f = Σ_k Δ ẽ(t_k)ᵀ W ẽ(t_k) + (ρ_e ‖ẽ‖² + ρ_0) ‖ΔK‖²_w,   t_k = kΔ, k = 1..steps,
  ẽ(t) = e^{(J + L2ΔK)t} ẽ ≈ e^{Jt} ẽ + ∫₀ᵗ e^{J(t−s)} L2 ΔK e^{Js} ẽ ds (first order in ΔK, Van Loan).

with ‖ΔK‖²_w = Σ_i w_i ‖ΔK_i‖² over the rows ΔK_i of ΔK (input i; w = input_weights, all 1 by default: a large
w_i keeps input i's gains near K where the model's prediction of that input's effect is poor).

Both are f = ½xᵀQx + qᵀx + c with Q ⪰ 0 nonzero only on the ΔK block (ρ_0 > 0 makes that block ≻ 0, so the
minimiser is unique even at ẽ = 0); τ and w carry no cost. Every backend solves "this quadratic over the
region constraint set"; the data are scaled so that f(0) = 1 (argmin unchanged, solver tolerances relative).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from fcbridge.control.stage2.problems.region import RegionStage2Problem

__all__ = [
    "OBJECTIVES",
    "QuadraticObjective",
    "TrackingProblem",
    "TrackingSettings",
    "cost_to_go_objective",
    "horizon_objective",
    "horizon_sensitivities",
    "tracking_problem",
]

#: compensation.objective: "decay" (maximise τ − ρ‖ΔK‖², the region problem) and the error-dependent ones.
OBJECTIVES: tuple[str, ...] = ("decay", "cost_to_go", "horizon")

# f(0) below this is treated as this when scaling the data (ẽ ≈ 0: only ρ_0 is left, ΔK = 0 the answer)
_SCALE_FLOOR = 1e-9
# terms of the series in _van_loan_step (‖J dt‖₁ ≤ 1/2: 0.5¹⁶/16! < 1e-18)
_TERMS = 16
# relative margin of the solver's τ floor over the policy's τ_min, so a solver tolerance never lands below it
_TAU_MARGIN = 1e-5


@dataclass(frozen=True, slots=True)
class TrackingSettings:
    """The error-dependent objective's settings (compensation.tracking_*).

    objective: "cost_to_go" or "horizon"; step_s: h of cost_to_go; horizon_s, horizon_steps: the horizon's
    samples t_k = k·horizon_s/horizon_steps; rho_error: ρ_e; rho_floor: ρ_0; trust_region: box radius on ΔK
    (0: the region box δ); tau_margin: the solver's τ floor is τ_min (1 + tau_margin), headroom for the
    sampled-data rate at the control period, which the continuous sector LMI does not bound; input_weights:
    w : (m,), the weight of input i's row of ΔK in the penalty (empty: all 1).
    """

    objective: str = "cost_to_go"
    step_s: float = 0.1
    horizon_s: float = 2.0
    horizon_steps: int = 20
    rho_error: float = 1.0
    rho_floor: float = 1e-6
    trust_region: float = 0.0
    tau_margin: float = 0.0
    input_weights: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.objective not in OBJECTIVES[1:]:
            raise ValueError(f"tracking objective must be one of {', '.join(OBJECTIVES[1:])}, got {self.objective!r}")
        finite = (self.step_s, self.horizon_s, self.rho_error, self.rho_floor, self.trust_region, self.tau_margin)
        if not all(math.isfinite(v) for v in finite):
            raise ValueError("tracking settings must be finite")
        if not (self.step_s > 0 and self.horizon_s > 0 and 1 <= self.horizon_steps <= 200):
            raise ValueError("need step_s > 0, horizon_s > 0 and 1 ≤ horizon_steps ≤ 200")
        if not (self.rho_error >= 0 and self.rho_floor > 0 and self.trust_region >= 0 and self.tau_margin >= 0):
            raise ValueError("need rho_error ≥ 0, rho_floor > 0, trust_region ≥ 0 and tau_margin ≥ 0")
        if not all(math.isfinite(w) and w > 0 for w in self.input_weights):
            raise ValueError(f"input weights must be finite and > 0, got {self.input_weights!r}")

    def row_weights(self, m: int, N: int) -> np.ndarray:
        """w_i repeated over row i of vec_r ΔK : (mN,) (ones when input_weights is empty)."""
        if not self.input_weights:
            return np.ones(m * N)
        if len(self.input_weights) != m:
            raise ValueError(f"need {m} input weights, got {len(self.input_weights)}")
        return np.repeat(np.asarray(self.input_weights, dtype=float), N)


@dataclass(frozen=True, slots=True)
class QuadraticObjective:
    """f(x) = (½xᵀQx + qᵀx + constant) / scale over x : (nv,); Q : (nv, nv) ⪰ 0, q : (nv,).

    The stored data are the true objective times ``scale`` (> 0), chosen so that the stored f(0) is 1;
    ``value`` returns the true (unscaled) objective.
    """

    Q: np.ndarray
    q: np.ndarray
    constant: float
    scale: float

    def scaled_value(self, x: np.ndarray) -> float:
        """½xᵀQx + qᵀx + constant: the objective the solvers see."""
        x = np.asarray(x, dtype=float)
        return float(0.5 * x @ self.Q @ x + self.q @ x + self.constant)

    def value(self, x: np.ndarray) -> float:
        """The true objective at x."""
        return self.scaled_value(x) / self.scale


def _quadratic(Qk: np.ndarray, qk: np.ndarray, c: float, n_vars: int) -> QuadraticObjective:
    """The ΔK block (Qk : (nk, nk), qk : (nk,)) and constant c embedded in x, scaled so that f(0) = 1."""
    nk = qk.size
    scale = 1.0 / max(c, _SCALE_FLOOR)
    Q = np.zeros((n_vars, n_vars))
    Q[:nk, :nk] = scale * 0.5 * (Qk + Qk.T)
    q = np.zeros(n_vars)
    q[:nk] = scale * qk
    for a in (Q, q):
        a.flags.writeable = False
    return QuadraticObjective(Q, q, scale * c, scale)


def _regularisers(xi: np.ndarray, settings: TrackingSettings, m: int, N: int) -> np.ndarray:
    """2 (ρ_e ‖ẽ‖² + ρ_0) diag(w ⊗ 1_N) : (mN, mN): the Hessian of (ρ_e ‖ẽ‖² + ρ_0) Σ_i w_i ‖ΔK_i‖² (row i of ΔK)."""
    return 2.0 * (settings.rho_error * float(xi @ xi) + settings.rho_floor) * np.diag(settings.row_weights(m, N))


def cost_to_go_objective(
    J: np.ndarray, L2: np.ndarray, xi: np.ndarray, S: np.ndarray, settings: TrackingSettings, n_vars: int
) -> QuadraticObjective:
    """The predicted cost-to-go a step h ahead as ½xᵀQx + qᵀx + c.

    J : (N, N), L2 : (N, m), ẽ = xi : (N,), S : (N, N). With a = (I + hJ) ẽ and B = h L2 (I_m ⊗ ẽᵀ) : (N, mN)
    (B[:, iN + j] = h L2[:, i] ẽ_j, so that h L2 ΔK ẽ = B vec_r ΔK), ẽ₊ = a + B x_k and

        f = (a + B x_k)ᵀ S (a + B x_k) + (ρ_e ‖ẽ‖² + ρ_0) x_kᵀ D x_k,   D = diag(w ⊗ 1_N)
        Q_kk = 2 (BᵀSB + (ρ_e ‖ẽ‖² + ρ_0) D),   q_k = 2 BᵀS a,   c = aᵀSa.
    """
    N, m = L2.shape
    h = settings.step_s
    a = xi + h * (J @ xi)
    # column iN + j: h L2[:, i] ẽ_j (np.kron(L2, ẽᵀ)'s products, by broadcasting: a tenth of kron's time)
    B = h * (L2[:, :, None] * xi).reshape(N, m * N)
    SB = S @ B
    Qk = 2.0 * (B.T @ SB) + _regularisers(xi, settings, m, N)
    return _quadratic(Qk, 2.0 * (SB.T @ a), float(a @ S @ a), n_vars)


def _van_loan_step(J: np.ndarray, L2: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(Φ, Ψ) of one step dt of the Van Loan block exponential, Φ = e^{J dt} : (N, N) and Ψ : (N, mN, N) with

        Ψ[:, iN + j, :] = ∫₀^dt e^{J(dt−s)} L2[:, i] e_jᵀ e^{Js} ds = Σ_{p,q ≥ 0} dt^{p+q+1}/(p+q+1)! (J^p L2)_{:,i} (J^q)_{j,:}

    (the off-diagonal block of exp([[J, L2 e_i e_jᵀ], [0, J]] dt), by its power series; the caller keeps
    ‖J dt‖₁ ≤ 1/2, so _TERMS terms leave a remainder below 1e-18 of the sum).
    """
    N, m = L2.shape
    powers = np.empty((_TERMS, N, N))
    powers[0] = np.eye(N)
    for k in range(1, _TERMS):
        powers[k] = powers[k - 1] @ J
    fact = np.cumprod(np.r_[1.0, np.arange(1, 2 * _TERMS + 1, dtype=float)])  # fact[k] = k!
    Phi = np.einsum("k,kab->ab", dt ** np.arange(_TERMS) / fact[:_TERMS], powers)
    k = np.add.outer(np.arange(_TERMS), np.arange(_TERMS))
    C = np.where(k < _TERMS, dt ** (k + 1) / fact[k + 1], 0.0)  # c_{p+q}, the series cut at p + q < _TERMS
    U = powers @ L2  # (terms, N, m): J^p L2
    Psi = np.einsum("pq,pri,qjs->rijs", C, U, powers).reshape(N, m * N, N)
    return Phi, Psi


def horizon_sensitivities(
    J: np.ndarray, L2: np.ndarray, xi: np.ndarray, step_s: float, steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """(Φ, Γ): Φ : (steps, N) with Φ_k = e^{J t_k} ẽ, Γ : (steps, N, mN) with Γ_k x_k the first-order change of
    e^{(J + L2ΔK) t_k} ẽ, t_k = k·step_s, k = 1..steps.

    Column iN + j of Γ_k is γ_ij(t_k) = ∫₀^{t_k} e^{J(t_k−s)} L2 e_i e_jᵀ e^{Js} ẽ ds, the derivative of
    e^{(J + L2ΔK)t} ẽ in ΔK_ij at ΔK = 0. With y = e^{Js} ẽ these solve ẏ = J y, γ̇_ij = J γ_ij + L2[:, i] y_j:
    z = (y, γ_00, …) obeys ż = M z with the Van Loan block matrix M = [[J, 0], [C, I_mN ⊗ J]],
    C = [L2[:, i] e_jᵀ]_(iN + j), whose exponential over a step dt is [[Φ, 0], [Ψ, I ⊗ Φ]] (``_van_loan_step``).
    So y ← Φ y, γ_a ← Φ γ_a + Ψ_a y, with step_s cut into r equal steps dt, ‖J dt‖₁ ≤ 1/2.
    """
    N, m = L2.shape
    r = max(1, math.ceil(2.0 * step_s * float(np.abs(J).sum(axis=0).max())))
    Phi_d, Psi_d = _van_loan_step(J, L2, step_s / r)
    y = np.array(xi, dtype=float)
    G = np.zeros((N, m * N))
    Phi = np.empty((steps, N))
    Gam = np.empty((steps, N, m * N))
    for k in range(steps):
        for _ in range(r):
            y, G = Phi_d @ y, Phi_d @ G + Psi_d @ y
        Phi[k], Gam[k] = y, G
    return Phi, Gam


def horizon_objective(
    J: np.ndarray, L2: np.ndarray, xi: np.ndarray, W: np.ndarray, settings: TrackingSettings, n_vars: int
) -> QuadraticObjective:
    """The weighted predicted errors over the horizon, linearised in ΔK, as ½xᵀQx + qᵀx + c.

    With Φ_k, Γ_k from ``horizon_sensitivities`` (Δ = horizon_s / horizon_steps) and W : (N, N) ⪰ 0:

        f = Σ_k Δ (Φ_k + Γ_k x_k)ᵀ W (Φ_k + Γ_k x_k) + (ρ_e ‖ẽ‖² + ρ_0) x_kᵀ D x_k,   D = diag(w ⊗ 1_N)
        Q_kk = 2 Σ_k Δ Γ_kᵀ W Γ_k + 2 (ρ_e ‖ẽ‖² + ρ_0) D,   q_k = 2 Σ_k Δ Γ_kᵀ W Φ_k,   c = Σ_k Δ Φ_kᵀ W Φ_k.
    """
    N, m = L2.shape
    dt = settings.horizon_s / settings.horizon_steps
    Phi, Gam = horizon_sensitivities(J, L2, xi, dt, settings.horizon_steps)
    WG = W @ Gam  # (steps, N, nk)
    Qk = 2.0 * dt * np.einsum("kai,kaj->ij", Gam, WG) + _regularisers(xi, settings, m, N)
    qk = 2.0 * dt * np.einsum("kai,ka->i", WG, Phi)
    c = dt * float(np.einsum("ka,ab,kb->", Phi, W, Phi))
    return _quadratic(Qk, qk, c, n_vars)


@dataclass(frozen=True, slots=True)
class TrackingProblem:
    """The region constraint set (``base``) with an error-dependent objective (module docstring).

    settings: the objective; S : (N, N) the cost-to-go matrix; W : (N, N) the horizon's weight;
    tau_floor: the solver's τ ≥ τ_floor (the policy's τ_min times 1 + settings.tau_margin, raised by a relative
    1e-5); box: the solver's
    |ΔK_ij| ≤ box = min(δ, trust_region). The verifier is the base problem's, with δ.
    """

    base: RegionStage2Problem
    settings: TrackingSettings
    S: np.ndarray
    W: np.ndarray
    tau_floor: float
    box: float

    @property
    def kind(self) -> str:
        """The backends' registry key (stage2.backends.BACKENDS)."""
        return "tracking"

    @property
    def n_vars(self) -> int:
        return self.base.n_vars

    def objective(self, J: np.ndarray, L2: np.ndarray, xi: np.ndarray) -> QuadraticObjective:
        """This tick's objective at J : (N, N), L2 : (N, m) and ẽ = ξ̂ : (N,)."""
        if self.settings.objective == "cost_to_go":
            return cost_to_go_objective(J, L2, xi, self.S, self.settings, self.n_vars)
        return horizon_objective(J, L2, xi, self.W, self.settings, self.n_vars)

    def linear_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """The base rows A x ≤ b with the box at ``box``, then one more row −τ ≤ −τ_floor."""
        A, b = self.base.linear_rows()
        nk = self.base.n_inputs * self.base.n_state
        b = b.copy()
        b[: 2 * nk] = self.box
        row = np.zeros((1, A.shape[1]))
        row[0, nk] = -1.0
        return np.vstack([A, row]), np.r_[b, -self.tau_floor]


def tracking_problem(
    base: RegionStage2Problem, settings: TrackingSettings, S: np.ndarray, W: np.ndarray, tau_min: float
) -> TrackingProblem:
    """Validated tracking problem over ``base``'s constraint set; tau_min: the rate the policy accepts (> 0)."""
    N = base.n_state
    S, W = (np.array(a, dtype=float) for a in (S, W))
    for name, a in (("S", S), ("W", W)):
        if a.shape != (N, N) or not np.all(np.isfinite(a)) or not np.allclose(a, a.T):
            raise ValueError(f"{name} must be a finite symmetric ({N}, {N}) matrix")
        if np.linalg.eigvalsh(0.5 * (a + a.T))[0] < -1e-12 * max(1.0, float(np.abs(a).max())):
            raise ValueError(f"{name} must be positive semidefinite")
    if not (math.isfinite(tau_min) and tau_min > 0):
        raise ValueError(f"tau_min must be finite and > 0, got {tau_min}")
    tr = settings.trust_region
    box = base.delta if tr == 0 else min(base.delta, tr)
    S, W = 0.5 * (S + S.T), 0.5 * (W + W.T)
    for a in (S, W):
        a.flags.writeable = False
    floor = tau_min * (1.0 + settings.tau_margin) * (1.0 + _TAU_MARGIN)
    return TrackingProblem(base, settings, S, W, floor, box)
