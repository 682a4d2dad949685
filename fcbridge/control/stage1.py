"""Stage 1: the equilibrium gain design K = (Kp | Ki), paper-faithful EVPs and the sound GEVP.

Paper-faithful (Sec. 3, eqs. EVP1 and EVP1_2, P = ε_P I)::

    EVP1:    min λ  s.t.  L_K = L1 + L1ᵀ + L2 K + Kᵀ L2ᵀ ⪯ λ I
    EVP1_2:  min λ  s.t.  [[L_K, 0, I/ε_P], [*, −λI, 0], [*, *, −λI]] ≺ 0

Sound (docs/design.md §3, general P via X = P⁻¹, Y = K X)::

    L1 X + X L1ᵀ + L2 Y + Yᵀ L2ᵀ + 2α X ⪯ 0,  I ⪯ X ⪯ κ I,  [[k_max² I, Y], [Yᵀ, X]] ⪰ 0

bisected on α (a generalised EVP); K = Y X⁻¹, P = X⁻¹. The H∞ variant adds the bounded-real-lemma
block from d̃ (entering the ė rows) to e and minimises the bound γ∞ for a required α.
Every result carries an independent numpy check of its certificate.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from fcbridge.control.certificate import is_positive_definite, lyapunov_residual_max_eig, symmetric
from fcbridge.control.jacobian import closed_loop_jacobian

__all__ = [
    "Stage1Result",
    "SoundDesignSettings",
    "design_paper_evp1",
    "design_paper_evp1_hinf",
    "design_sound",
    "design_sound_hinf",
    "sound_feasible",
    "zero_block_reason",
]

_SOLVER = "CLARABEL"
# LMI margin for "strict" inequalities: a solver only ever returns ⪯, never ≺.
_STRICT = 1e-7
_CERT_TOL = 1e-6


@dataclass(frozen=True, slots=True)
class Stage1Result:
    """A stage-1 design and its independent check.

    K : (m, 2n) = (Kp | Ki); P : (2n, 2n) or None (paper modes report ε_P I as P).
    alpha: certified decay rate (sound); lam: the EVP value λ (paper).
    certificate_ok: from numpy eigenvalues, never from the solver status.
    """

    mode: str
    method: str
    status: str
    K: np.ndarray | None
    P: np.ndarray | None
    alpha: float | None
    lam: float | None
    certificate_ok: bool
    certificate_max_eig: float | None
    eigenvalues: np.ndarray | None
    hinf_bound: float | None = None
    solve_time_s: float = 0.0
    notes: tuple[str, ...] = field(default_factory=tuple)

    @classmethod
    def failed(
        cls,
        mode: str,
        method: str,
        status: str,
        *,
        P: np.ndarray | None = None,
        alpha: float | None = None,
        solve_time_s: float = 0.0,
        notes: tuple[str, ...] = (),
    ) -> Stage1Result:
        """A design that returned no K: nothing certified, no eigenvalues."""
        return cls(
            mode, method, status, None, P, alpha, None, False, None, None, solve_time_s=solve_time_s, notes=notes
        )


@dataclass(frozen=True, slots=True)
class SoundDesignSettings:
    """Bounds of the sound design: ‖K‖₂ ≤ k_max, cond(P) ≤ κ, bisection on α ∈ [0, alpha_max]."""

    k_max: float = 5.0
    kappa: float = 100.0
    alpha_max: float = 20.0
    bisection_steps: int = 25
    margin: float = 1e-7

    def __post_init__(self) -> None:
        if not (np.isfinite(self.k_max) and self.k_max > 0):
            raise ValueError(f"k_max must be finite and > 0, got {self.k_max}")
        if not (np.isfinite(self.kappa) and self.kappa >= 1):
            raise ValueError(f"kappa must be finite and ≥ 1, got {self.kappa}")
        if not (np.isfinite(self.alpha_max) and self.alpha_max > 0):
            raise ValueError(f"alpha_max must be finite and > 0, got {self.alpha_max}")
        if not (isinstance(self.bisection_steps, int) and 1 <= self.bisection_steps <= 100):
            raise ValueError(f"bisection_steps must be an integer in [1, 100], got {self.bisection_steps}")


def zero_block_reason(L1: np.ndarray, L2: np.ndarray) -> str | None:
    """Why EVP1 cannot give λ < 0 for this (L1, L2), or None if the structure does not force it.

    The lower-right n×n block of L1 + L1ᵀ + L2K + KᵀL2ᵀ is (L1 + L1ᵀ)₂₂ + (L2K)₂₂ + (L2K)₂₂ᵀ; with
    L1₂₂ = 0 and the bottom rows of L2 zero it is 0 for every K, so λ_max ≥ 0.
    """
    n = L1.shape[0] // 2
    if np.allclose(L1[n:, n:], 0.0) and np.allclose(L2[n:, :], 0.0):
        return (
            "the lower-right n×n block of L1 + L1ᵀ + L2 K + Kᵀ L2ᵀ is identically zero for every K "
            "(L1 has a zero bottom-right block and L2 zero bottom rows), so λ_max ≥ 0: with P = ε_P I "
            "no λ < 0 exists and the decay certificate is vacuous"
        )
    return None


def _eig_pairs(J: np.ndarray) -> np.ndarray:
    ev = np.linalg.eigvals(J)
    return ev[np.lexsort((ev.imag, ev.real))]


def _status(problem: cp.Problem) -> str:
    return str(problem.status)


def design_paper_evp1(L1: np.ndarray, L2: np.ndarray, eps_p: float = 1.0) -> Stage1Result:
    """Paper EVP1: min λ over K s.t. L1 + L1ᵀ + L2 K + Kᵀ L2ᵀ ⪯ λ I, reported honestly.

    Also re-solves with λ ≤ −1e-6 added to show whether any negative λ exists.
    The "certificate" is P = ε_P I: certificate_ok iff λ_max(Jᵀ + J) < 0 by numpy.
    """
    N, m = L2.shape
    K = cp.Variable((m, N))
    lam = cp.Variable()
    LK = L1 + L1.T + L2 @ K + K.T @ L2.T
    t0 = time.perf_counter()
    prob = cp.Problem(cp.Minimize(lam), [LK << lam * np.eye(N)])
    try:
        prob.solve(solver=_SOLVER)
    except cp.error.SolverError as exc:
        return Stage1Result.failed("paper", "EVP1", f"solver_error: {exc}")
    notes: list[str] = []
    reason = zero_block_reason(L1, L2)
    if reason:
        notes.append(reason)
    status = _status(prob)
    K_opt = None if K.value is None else np.array(K.value)
    lam_opt = None if lam.value is None else float(lam.value)
    neg = cp.Problem(cp.Minimize(lam), [LK << lam * np.eye(N), lam <= -1e-6])
    try:
        neg.solve(solver=_SOLVER)
        notes.append(f"with λ ≤ −1e-6 added the solver reports: {neg.status}")
    except cp.error.SolverError as exc:
        notes.append(f"with λ ≤ −1e-6 added the solver failed: {exc}")
    elapsed = time.perf_counter() - t0
    if K_opt is None or lam_opt is None:
        return Stage1Result.failed(
            "paper", "EVP1", status, P=eps_p * np.eye(N), solve_time_s=elapsed, notes=tuple(notes)
        )
    Kv = K_opt
    J = closed_loop_jacobian(L1, L2, Kv)
    # independent value of the EVP objective for the returned K
    lam_check = float(np.linalg.eigvalsh(symmetric(J + J.T))[-1])
    notes.append(f"independent λ_max(J + Jᵀ) for the returned K: {lam_check:.3e}")
    return Stage1Result(
        mode="paper",
        method="EVP1",
        status=status,
        K=Kv,
        P=eps_p * np.eye(N),
        alpha=None,
        lam=lam_opt,
        certificate_ok=bool(lam_check < -_CERT_TOL),
        certificate_max_eig=lam_check,
        eigenvalues=_eig_pairs(J),
        solve_time_s=elapsed,
        notes=tuple(notes),
    )


def design_paper_evp1_hinf(L1: np.ndarray, L2: np.ndarray, eps_p: float = 1.0) -> Stage1Result:
    """Paper EVP1_2 as printed: min λ s.t. [[L_K, 0, I/ε_P], [*, −λI, 0], [*, *, −λI]] ≺ 0.

    The strict inequality is imposed with a small margin. Because L_K has a zero lower-right block
    the (1,1) block can never be ≺ 0, so the problem is infeasible for every λ; the result says so.
    """
    N, m = L2.shape
    K = cp.Variable((m, N))
    lam = cp.Variable()
    LK = L1 + L1.T + L2 @ K + K.T @ L2.T
    Z = np.zeros((N, N))
    M = cp.bmat([[LK, Z, np.eye(N) / eps_p], [Z, -lam * np.eye(N), Z], [np.eye(N) / eps_p, Z, -lam * np.eye(N)]])
    t0 = time.perf_counter()
    prob = cp.Problem(cp.Minimize(lam), [symmetric_expr(M) << -_STRICT * np.eye(3 * N)])
    notes: list[str] = []
    reason = zero_block_reason(L1, L2)
    if reason:
        notes.append(reason + "; EVP1_2 needs L_K ≺ 0 and is therefore infeasible for every λ")
    try:
        prob.solve(solver=_SOLVER)
    except cp.error.SolverError as exc:
        return Stage1Result.failed("paper", "EVP1_2", f"solver_error: {exc}", P=eps_p * np.eye(N), notes=tuple(notes))
    elapsed = time.perf_counter() - t0
    if K.value is None or lam.value is None:
        return Stage1Result.failed(
            "paper", "EVP1_2", _status(prob), P=eps_p * np.eye(N), solve_time_s=elapsed, notes=tuple(notes)
        )
    Kv = np.array(K.value)
    J = closed_loop_jacobian(L1, L2, Kv)
    # verify the returned point: the solver's "optimal" is not evidence (SCS once said so wrongly)
    LKv = L1 + L1.T + L2 @ Kv + Kv.T @ L2.T
    Mv = np.block(
        [[LKv, Z, np.eye(N) / eps_p], [Z, -lam.value * np.eye(N), Z], [np.eye(N) / eps_p, Z, -lam.value * np.eye(N)]]
    )
    max_eig = float(np.linalg.eigvalsh(symmetric(Mv))[-1])
    notes.append(f"independent λ_max of the EVP1_2 matrix at the returned point: {max_eig:.3e}")
    status = _status(prob)
    if max_eig >= 0:
        status = f"{status}_but_violated"
        notes.append("the solver's returned point violates the EVP1_2 LMI: the reported status is not evidence")
    return Stage1Result(
        "paper",
        "EVP1_2",
        status,
        Kv,
        eps_p * np.eye(N),
        None,
        float(lam.value),
        bool(max_eig < 0),
        max_eig,
        _eig_pairs(J),
        hinf_bound=float(lam.value),
        solve_time_s=elapsed,
        notes=tuple(notes),
    )


def symmetric_expr(M: cp.Expression) -> cp.Expression:
    """(M + Mᵀ)/2 for a cvxpy expression (makes the PSD constraint's symmetry explicit)."""
    return 0.5 * (M + M.T)


class _SoundProblem:
    """The sound stage-1 feasibility SDP with α as a cvxpy Parameter (built once, re-solved per α)."""

    def __init__(self, L1: np.ndarray, L2: np.ndarray, s: SoundDesignSettings, hinf: bool = False) -> None:
        N, m = L2.shape
        n = N // 2
        self.N, self.m = N, m
        self.alpha = cp.Parameter(nonneg=True)
        self.X = cp.Variable((N, N), symmetric=True)
        self.Y = cp.Variable((m, N))
        I = np.eye(N)
        lyap = L1 @ self.X + self.X @ L1.T + L2 @ self.Y + self.Y.T @ L2.T + 2 * self.alpha * self.X
        cons = [
            symmetric_expr(lyap) << -s.margin * I,
            self.X >> I,
            self.X << s.kappa * I,
            cp.bmat([[s.k_max**2 * np.eye(m), self.Y], [self.Y.T, self.X]]) >> 0,
        ]
        self.gamma = None
        objective = cp.Minimize(0)
        if hinf:
            # Bounded-real lemma in X = P⁻¹ form for ẽ̇ = J ẽ + Bw w, z = C ẽ,
            # Bw = [I; 0] (d̃ enters the ė rows), C = [0 I] (the error e):
            # [[J X + X Jᵀ, Bw, X Cᵀ], [Bwᵀ, −γ I, 0], [C X, 0, −γ I]] ⪯ 0
            self.gamma = cp.Variable(nonneg=True)
            Bw = np.vstack([np.eye(n), np.zeros((n, n))])
            C = np.hstack([np.zeros((n, n)), np.eye(n)])
            JX = L1 @ self.X + L2 @ self.Y
            brl = cp.bmat(
                [
                    [JX + JX.T, Bw, self.X @ C.T],
                    [Bw.T, -self.gamma * np.eye(n), np.zeros((n, n))],
                    [C @ self.X, np.zeros((n, n)), -self.gamma * np.eye(n)],
                ]
            )
            cons.append(symmetric_expr(brl) << -s.margin * np.eye(N + 2 * n))
            objective = cp.Minimize(self.gamma)
        self.problem = cp.Problem(objective, cons)

    def solve(self, alpha: float) -> tuple[str, np.ndarray | None, np.ndarray | None, float | None]:
        self.alpha.value = alpha
        try:
            with warnings.catch_warnings():
                # "optimal_inaccurate" is judged by the independent check, not by a warning
                warnings.simplefilter("ignore", UserWarning)
                self.problem.solve(solver=_SOLVER)
        except cp.error.SolverError:
            return "solver_error", None, None, None
        if self.problem.status not in ("optimal", "optimal_inaccurate") or self.X.value is None:
            return str(self.problem.status), None, None, None
        g = float(self.gamma.value) if self.gamma is not None else None
        return str(self.problem.status), np.array(self.X.value), np.array(self.Y.value), g


def _checked(L1, L2, s: SoundDesignSettings, alpha: float, X, Y):
    """K = Y X⁻¹, P = X⁻¹ and the independent numpy check of what they certify: λ_max(JᵀP + PJ + 2αP) ≤ tol,
    P ≻ 0, ‖K‖₂ ≤ k_max. Returns (K, P, J, λ_max, ‖K‖₂, ok)."""
    P = symmetric(np.linalg.inv(symmetric(X)))
    K = Y @ P
    J = closed_loop_jacobian(L1, L2, K)
    max_eig = lyapunov_residual_max_eig(J, P, alpha)
    k_norm = float(np.linalg.norm(K, 2))
    ok = bool(max_eig <= _CERT_TOL and is_positive_definite(P) and k_norm <= s.k_max * (1 + 1e-6))
    return K, P, J, max_eig, k_norm, ok


def _sound_result(
    method: str,
    L1,
    L2,
    s: SoundDesignSettings,
    alpha: float,
    X,
    Y,
    status: str,
    elapsed: float,
    hinf: float | None,
    notes: list[str],
) -> Stage1Result:
    K, P, J, max_eig, k_norm, ok = _checked(L1, L2, s, alpha, X, Y)
    notes.append(
        f"independent check: λ_max(JᵀP + PJ + 2αP) = {max_eig:.3e}, ‖K‖₂ = {k_norm:.4f}, "
        f"cond(P) = {np.linalg.cond(P):.2f}"
    )
    return Stage1Result(
        "sound",
        method,
        status,
        K,
        P,
        alpha,
        None,
        ok,
        max_eig,
        _eig_pairs(J),
        hinf_bound=hinf,
        solve_time_s=elapsed,
        notes=tuple(notes),
    )


def sound_feasible(L1: np.ndarray, L2: np.ndarray, alpha: float, settings: SoundDesignSettings) -> bool:
    """Whether the sound stage-1 LMIs are feasible for this decay rate α."""
    status, X, _, _ = _SoundProblem(L1, L2, settings).solve(alpha)
    return X is not None


def design_sound(L1: np.ndarray, L2: np.ndarray, settings: SoundDesignSettings | None = None) -> Stage1Result:
    """Sound stage 1: the largest certified decay rate α* by bisection, with K = Y X⁻¹, P = X⁻¹."""
    s = settings or SoundDesignSettings()
    t0 = time.perf_counter()
    prob = _SoundProblem(L1, L2, s)
    status, X, Y, _ = prob.solve(0.0)
    if X is None:
        return Stage1Result.failed(
            "sound",
            "GEVP",
            f"infeasible_at_alpha_0 ({status})",
            solve_time_s=time.perf_counter() - t0,
            notes=("no stabilising K within the gain and conditioning bounds",),
        )
    lo, hi = 0.0, s.alpha_max
    best = (X, Y, status)
    for _ in range(s.bisection_steps):
        mid = 0.5 * (lo + hi)
        st, Xm, Ym, _ = prob.solve(mid)
        # feasible only if numpy confirms it: an "optimal_inaccurate" answer near α* can miss the LMI by
        # ~1e-6, and accepting it would end the bisection on gains whose certificate fails the check
        if Xm is not None and _checked(L1, L2, s, mid, Xm, Ym)[-1]:
            lo, best = mid, (Xm, Ym, st)
        else:
            hi = mid
    notes = [f"bisection bracket for α*: [{lo:.6f}, {hi:.6f}] after {s.bisection_steps} steps"]
    return _sound_result("GEVP", L1, L2, s, lo, best[0], best[1], best[2], time.perf_counter() - t0, None, notes)


def design_sound_hinf(
    L1: np.ndarray, L2: np.ndarray, alpha: float, settings: SoundDesignSettings | None = None
) -> Stage1Result:
    """Sound H∞ variant: minimise the bound γ∞ from d̃ to e subject to the decay rate α."""
    s = settings or SoundDesignSettings()
    t0 = time.perf_counter()
    status, X, Y, g = _SoundProblem(L1, L2, s, hinf=True).solve(alpha)
    if X is None:
        return Stage1Result.failed(
            "sound",
            "GEVP_HINF",
            f"infeasible ({status})",
            alpha=alpha,
            solve_time_s=time.perf_counter() - t0,
            notes=(f"no K with decay rate {alpha} and the H∞ block within the bounds",),
        )
    res = _sound_result("GEVP_HINF", L1, L2, s, alpha, X, Y, status, time.perf_counter() - t0, g, [])
    # independent check of the H∞ bound: the BRL matrix with P = X⁻¹ evaluated in numpy
    N = L1.shape[0]
    n = N // 2
    J = closed_loop_jacobian(L1, L2, res.K)
    Bw = np.vstack([np.eye(n), np.zeros((n, n))])
    C = np.hstack([np.zeros((n, n)), np.eye(n)])
    JX = J @ X
    brl = np.block(
        [[JX + JX.T, Bw, X @ C.T], [Bw.T, -g * np.eye(n), np.zeros((n, n))], [C @ X, np.zeros((n, n)), -g * np.eye(n)]]
    )
    brl_max = float(np.linalg.eigvalsh(symmetric(brl))[-1])
    ok = res.certificate_ok and brl_max <= _CERT_TOL
    notes = res.notes + (f"independent BRL check λ_max = {brl_max:.3e} for γ∞ = {g:.4f}",)
    return Stage1Result(
        res.mode,
        res.method,
        res.status,
        res.K,
        res.P,
        res.alpha,
        None,
        ok,
        res.certificate_max_eig,
        res.eigenvalues,
        hinf_bound=g,
        solve_time_s=res.solve_time_s,
        notes=notes,
    )
