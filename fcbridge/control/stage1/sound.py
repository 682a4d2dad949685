"""Stage 1: the equilibrium gain design K = (Kp | Ki), paper-faithful EVPs and the sound GEVP.

Paper-faithful (Sec. 3, eqs. EVP1 and EVP1_2, P = ε_P I; fcbridge.control.stage1.paper)::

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
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from fcbridge.control.certificate import is_positive_definite, lyapunov_residual_max_eig, symmetric
from fcbridge.control.jacobian import closed_loop_jacobian
from fcbridge.control.primal_solve import solve_primal
from fcbridge.control.stage1.result import (
    CERT_TOL,
    SOLVER,
    Stage1Result,
    eig_pairs,
    symmetric_expr,
)

__all__ = ["SoundDesignSettings", "design_sound", "design_sound_hinf", "sound_feasible"]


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
                # warm_start=True as Problem.solve's default: the second and later α update the same solver
                sol = solve_primal(self.problem, SOLVER, True)
        except cp.error.SolverError:
            return "solver_error", None, None, None
        X = sol.value(self.X)
        if sol.status not in ("optimal", "optimal_inaccurate") or X is None:
            return sol.status, None, None, None
        g = float(sol.value(self.gamma)) if self.gamma is not None else None
        return sol.status, np.array(X), np.array(sol.value(self.Y)), g


def _checked(L1, L2, s: SoundDesignSettings, alpha: float, X, Y):
    """K = Y X⁻¹, P = X⁻¹ and the independent numpy check of what they certify: λ_max(JᵀP + PJ + 2αP) ≤ tol,
    P ≻ 0, ‖K‖₂ ≤ k_max. Returns (K, P, J, λ_max, ‖K‖₂, ok)."""
    P = symmetric(np.linalg.inv(symmetric(X)))
    K = Y @ P
    J = closed_loop_jacobian(L1, L2, K)
    max_eig = lyapunov_residual_max_eig(J, P, alpha)
    k_norm = float(np.linalg.norm(K, 2))
    ok = bool(max_eig <= CERT_TOL and is_positive_definite(P) and k_norm <= s.k_max * (1 + 1e-6))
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
        eig_pairs(J),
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
    ok = res.certificate_ok and brl_max <= CERT_TOL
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
