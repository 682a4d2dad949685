"""The certificate flags of a whole flown run at once: `certificate_flags` / `flags_from_verified_rate` of N ticks in
stacked numpy calls, the same bits as the per-tick functions.

The flags never feed back into the control, so an offline run may record each tick's inputs (L1, L2, K + ΔK, ξ̂,
d̂ and the verifier's rate where the tick shares it) and check them all after the flight (`FlagLog`). Each stacked
call is the per-tick call slice by slice: numpy's matmul runs one BLAS call per 2-D slice of a stack (gemm, gemv,
dot or syrk as the single call would), the LAPACK gufuncs one kernel call per matrix, and elementwise arithmetic
is exact either way; logarithms stay `math.log` per value (numpy's vector log may round differently). A tick off
the common path (non-finite or huge data, a Cholesky factor that might fail, a non-converging eigenproblem, a
transition matrix that needs squaring) is recomputed by the per-tick functions themselves, errors and all.
tests/test_flags_batch.py checks every field bit for bit against the per-tick flags of flown runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fcbridge.control.certificate import certified_decay_rate_factored
from fcbridge.control.jacobian import closed_loop_jacobian
from fcbridge.control.region.certificate import SaturationRegion
from fcbridge.control.region.flags import (
    CertificateFlags,
    RegionFactors,
    certificate_flags,
    flags_from_verified_rate,
)
from fcbridge.control.region.iss import iss_mu_split

try:  # the kernels np.linalg calls, without its per-call checks (as control.certificate and sampled_data use them)
    from numpy.linalg import _umath_linalg

    _EIGVALSH_LO = _umath_linalg.eigvalsh_lo
    _CHOLESKY_LO = _umath_linalg.cholesky_lo
    _SOLVE = _umath_linalg.solve
except (ImportError, AttributeError):  # pragma: no cover - depends on the numpy release
    _EIGVALSH_LO = _CHOLESKY_LO = _SOLVE = None

__all__ = ["FlagArrays", "FlagLog", "certificate_flags_batch", "fixed_gain_rates"]

# |ξ_i| below this keeps ξᵀPξ finite (region.certificate's bound); larger ticks take the per-tick path
_NO_OVERFLOW = 1e50
# the kinematic L1 : (4, 4) entries (row by row) that sampled_data's scalar transition needs zero
_KIN_ZEROS = tuple(i for i in range(16) if i not in (5, 8, 13))


@dataclass(frozen=True, slots=True)
class FlagArrays:
    """CertificateFlags of N ticks as arrays: v_lyap, sector_tau, sampled_rate : (N,) float; lmi_ok, in_region,
    sampled_ok, iss_ok : (N,) bool; has_d_hat : (N,) bool, whether the tick's flags carry d̂."""

    v_lyap: np.ndarray
    sector_tau: np.ndarray
    lmi_ok: np.ndarray
    in_region: np.ndarray
    sampled_rate: np.ndarray
    sampled_ok: np.ndarray
    iss_ok: np.ndarray
    has_d_hat: np.ndarray

    @property
    def certified_nominal(self) -> np.ndarray:
        return self.lmi_ok & self.sampled_ok & self.in_region

    @property
    def certified(self) -> np.ndarray:
        return self.certified_nominal & self.iss_ok


def _none_flags(N: int) -> FlagArrays:
    """The flags without a region: v = inf, τ = −inf, nothing holds; each tick carries its d̂."""
    f = np.zeros(N, dtype=bool)
    return FlagArrays(np.full(N, math.inf), np.full(N, -math.inf), f, f.copy(), np.full(N, -math.inf), f.copy(),
                      f.copy(), np.ones(N, dtype=bool))  # fmt: skip


def _max_eig(S: np.ndarray) -> np.ndarray:
    """λ_max of each symmetric S : (k, q, q) (NaN where the kernel does not converge)."""
    if _EIGVALSH_LO is None:  # pragma: no cover
        return np.array([np.linalg.eigvalsh(s)[-1] for s in S]) if len(S) else np.zeros(0)
    with np.errstate(invalid="ignore"):
        return _EIGVALSH_LO(S, signature="d->d")[:, -1] if len(S) else np.zeros(0)


def _tr(A: np.ndarray) -> np.ndarray:
    """Aᵀ of each matrix of a stack (a view, as A.T of one matrix)."""
    return A.transpose(0, 2, 1)


def _sector_rates(
    region: SaturationRegion, Li: np.ndarray, K: np.ndarray, L1: np.ndarray, L2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """certificate_flags' τ = −λ_max(L⁻¹ sym(JᵀP + PJ + C(2T)⁻¹Cᵀ) L⁻ᵀ), J = L1 + L2K, C = −PL2 + GᵀT, per tick:
    (τ : (k,), odd : (k,) bool where the per-tick function must answer)."""
    P = region.P
    GT = region.G.T * region.T
    k = K.shape[0]
    tau = np.full(k, -math.inf)
    with np.errstate(all="ignore"):
        J = L1 + L2 @ K
        ok = np.isfinite(J).all(axis=(1, 2))
        C = -P @ L2 + GT
        M = _tr(J) @ P + P @ J + (C / (2.0 * region.T)) @ _tr(C)
        M = 0.5 * (M + _tr(M))
        ok &= np.isfinite(M).all(axis=(1, 2))
        S = Li @ M[ok] @ Li.T
        lam = _max_eig(0.5 * (S + _tr(S)))
    tau[ok] = -lam
    odd = np.zeros(k, dtype=bool)
    odd[ok] = np.isnan(lam)
    return tau, odd


def _transition(L1: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """sampled_data.transition_matrix of each kinematic L1 : (k, 4, 4) by its scalar series, vectorised (the same
    elementwise operations per tick): (Φ : (k, 4, 4), odd : (k,) where the per-tick function must answer: another
    L1 pattern, a non-finite a dt, or a step that needs squaring)."""
    k = L1.shape[0]
    v = L1.reshape(k, 16)
    a = v[:, 5]
    with np.errstate(all="ignore"):
        m11, m20, m31 = a * dt_s, 1.0 * dt_s, 1.0 * dt_s
        norm = np.maximum(m20, np.abs(m11) + m31)
        odd = (v[:, 8] != 1.0) | (v[:, 13] != 1.0) | (v[:, _KIN_ZEROS] != 0.0).any(axis=1)
        odd |= ~np.isfinite(m11) | ~(norm <= 0.5) | (not (math.isfinite(dt_s) and dt_s > 0.0))
        t11, t31 = m11 / 1, np.full(k, m31 / 1)
        o11, o31 = 1.0 + t11, 0.0 + t31
        o20 = 0.0 + m20 / 1
        bound, j = norm / 1.0 / 1, 1
        while j < 13:
            live = bound > 1e-17
            if not live.any():
                break
            j += 1
            bound = np.where(live, bound * (norm / 1.0 / j), bound)
            t11 = np.where(live, (t11 * m11) / j, t11)
            t31 = np.where(live, (t31 * m11) / j, t31)
            o11 = np.where(live, o11 + t11, o11)
            o31 = np.where(live, o31 + t31, o31)
    Phi = np.zeros((k, 4, 4))
    Phi[:, 0, 0] = Phi[:, 1, 1] = Phi[:, 2, 2] = Phi[:, 3, 3] = 1.0
    Phi[:, 1, 1], Phi[:, 2, 0], Phi[:, 3, 1] = o11, o20, o31
    return Phi, odd


def _sampled_rates(
    region: SaturationRegion, factors: RegionFactors, K: np.ndarray, L1: np.ndarray, L2: np.ndarray, dt_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """sampled_sector_rate of each tick (its equations in sampled_data), for finite L1, L2 : (k, ...):
    (β_d : (k,), odd : (k,) where the per-tick function must answer)."""
    P, Li, consts = region.P, factors.Li, factors.sampled(dt_s)
    k = K.shape[0]
    rate = np.full(k, -math.inf)
    Phi, odd = _transition(L1, dt_s)
    with np.errstate(all="ignore"):
        # (A_d, B_d) = (Φ(I + dt L2 K), −dt Φ L2)
        PhiL2 = Phi @ L2
        Ad = Phi @ (np.eye(Phi.shape[1]) + dt_s * (L2 @ K))
        Bd = -dt_s * PhiL2
        # N = 2 dt T − B_dᵀPB_d, C = A_dᵀPB_d + dt GᵀT
        PB = P @ Bd
        Nm = consts.N2T - _tr(Bd) @ PB
        C = _tr(Ad) @ PB + consts.GT
        Ns = 0.5 * (Nm + _tr(Nm))
        # sampled_data._cholesky_2x2_safe on every tick (the same float operations, elementwise)
        a, b, d = Ns[:, 0, 0], Ns[:, 1, 0], Ns[:, 1, 1]
        t = d - b * (b / a)
        safe = (a > 0.0) & np.isfinite(a) & np.isfinite(b) & np.isfinite(d) & np.isfinite(t) & (t > 1e-9 * np.abs(d))
        safe &= np.isfinite(C).all(axis=(1, 2)) & ~odd
        odd |= ~safe
        Ct = _tr(C[safe])
        Z = _SOLVE(_CHOLESKY_LO(Ns[safe], signature="d->d"), Ct, signature="dd->d") if safe.any() else Ct
        # ρ = λ_max(L⁻¹(A_dᵀPA_d + ZᵀZ)L⁻ᵀ)
        Ads = Ad[safe]
        M = _tr(Ads) @ P @ Ads + _tr(Z) @ Z
        S = Li @ M @ Li.T
        S = 0.5 * (S + _tr(S))
        fin = np.isfinite(S).all(axis=(1, 2))
        rho = np.full(S.shape[0], math.nan)
        rho[fin] = _max_eig(S[fin])
    idx = np.flatnonzero(safe)
    bad = ~fin | np.isnan(rho)
    odd[idx[bad]] = True
    # β_d = −ln ρ / dt with math.log, as the per-tick function has it
    rate[idx[~bad]] = [math.inf if r <= 0.0 else -math.log(r) / dt_s for r in rho[~bad].tolist()]
    return rate, odd


def certificate_flags_batch(
    region: SaturationRegion | None,
    factors: RegionFactors | None,
    K_applied: np.ndarray,
    L1: np.ndarray,
    L2: np.ndarray,
    xi: np.ndarray,
    d_hat: np.ndarray,
    tau_min: float,
    dt_s: float,
    verified_tau: np.ndarray | None = None,
) -> FlagArrays:
    """The flags of N ticks, each as Controller's tick has it: K_applied : (N, m, 2n), L1 : (N, 2n, 2n),
    L2 : (N, 2n, m), xi : (N, 2n) finite, d_hat : (N, n); verified_tau : (N,) the verifier's rate for the gain
    applied where the tick shares it (flags_from_verified_rate), NaN where it does not (certificate_flags on
    J = L1 + L2 K_applied). The same bits as those functions tick by tick; raises what they raise."""
    N = xi.shape[0]
    if region is None:
        return _none_flags(N)
    if factors is None or factors.region is not region:
        factors = RegionFactors(region)
    shared = np.zeros(N, dtype=bool) if verified_tau is None else np.isfinite(verified_tau)
    tau = np.where(shared, verified_tau, -math.inf) if verified_tau is not None else np.full(N, -math.inf)
    odd = np.zeros(N, dtype=bool)
    own = np.flatnonzero(~shared)
    if factors.Li is not None and own.size:
        tau[own], odd[own] = _sector_rates(region, factors.Li, K_applied[own], L1[own], L2[own])
    lmi_ok = tau >= tau_min
    for k in np.flatnonzero(lmi_ok & ~shared & ~odd).tolist():
        lmi_ok[k] = factors.gain_ok(K_applied[k])
    # V = ξ̂ᵀPξ̂ (gemv, then dot, per tick)
    big = ~(np.abs(xi).max(axis=1) < _NO_OVERFLOW)
    odd |= big
    with np.errstate(all="ignore"):
        v = ((xi[:, None, :] @ region.P) @ xi[:, :, None])[:, 0, 0]
    v = np.where(np.isfinite(v), v, math.inf)
    rate = np.full(N, -math.inf)
    iss_ok = np.zeros(N, dtype=bool)
    if dt_s > 0 and factors.Li is not None:
        odd |= ~(np.isfinite(L1).all(axis=(1, 2)) & np.isfinite(L2).all(axis=(1, 2)))
        if factors.sampled(dt_s).T_ok:
            idx = np.flatnonzero(~odd)
            rate[idx], odd_s = _sampled_rates(region, factors, K_applied[idx], L1[idx], L2[idx], dt_s)
            odd[idx[odd_s]] = True
        iss_ok = _iss(region, K_applied, L1, L2, d_hat, odd)
    flags = FlagArrays(v, tau, lmi_ok, v <= region.level, rate, rate >= tau_min, iss_ok, np.ones(N, dtype=bool))
    for k in np.flatnonzero(odd).tolist():
        Ka, x1, x2 = K_applied[k], L1[k], L2[k]
        if shared[k]:
            f = flags_from_verified_rate(region, xi[k], float(tau[k]), tau_min, Ka, x1, x2, dt_s, factors, d_hat[k])
        else:
            J = closed_loop_jacobian(x1, x2, Ka)
            f = certificate_flags(region, Ka, J, x2, xi[k], tau_min, factors, x1, dt_s, d_hat[k])
        _put(flags, k, f)
    return flags


def _iss(
    region: SaturationRegion, K: np.ndarray, L1: np.ndarray, L2: np.ndarray, d_hat: np.ndarray, odd: np.ndarray
) -> np.ndarray:
    """iss_ok of each tick that is not odd: |d̂| ≤ d̄, and iss_mu_split within the region's μ_s where it applies."""
    ok = np.zeros(K.shape[0], dtype=bool)
    if not (region.iss_split_inside and region.iss_beta > 0) or d_hat.shape[1:] != region.d_bar.shape:
        return ok
    d_ok = (np.abs(d_hat) <= region.d_bar).all(axis=1) & ~odd
    P, T, G, beta, bound = region.P, region.T, region.G, region.iss_beta, region.mu_split * (1 + 1e-9)
    for k in np.flatnonzero(d_ok).tolist():
        ok[k] = bool(iss_mu_split(L1[k], L2[k], K[k], P, T, G, beta) <= bound)
    return ok


def _put(flags: FlagArrays, k: int, f: CertificateFlags) -> None:
    """Row k of the arrays from one tick's CertificateFlags."""
    flags.v_lyap[k], flags.sector_tau[k], flags.sampled_rate[k] = f.v_lyap, f.sector_tau, f.sampled_rate
    flags.lmi_ok[k], flags.in_region[k], flags.sampled_ok[k], flags.iss_ok[k] = (
        f.lmi_ok, f.in_region, f.sampled_ok, f.iss_ok)  # fmt: skip
    flags.has_d_hat[k] = f.d_hat is not None


def fixed_gain_rates(
    J: np.ndarray, L2: np.ndarray, delta_k: np.ndarray, P: np.ndarray, Li: np.ndarray | None
) -> np.ndarray:
    """Controller's frozen rate of a constant ΔK at N ticks: τ = −λ_max(L⁻¹(J_dᵀP + PJ_d)L⁻ᵀ), J_d = J + L2ΔK,
    P = LLᵀ (−inf without a factor, or where the data are not finite): certified_decay_rate_factored tick by tick.
    J : (N, 2n, 2n), L2 : (N, 2n, m), delta_k : (m, 2n); returns (N,)."""
    N = J.shape[0]
    tau = np.full(N, -math.inf)
    if Li is None or N == 0:
        return tau
    with np.errstate(all="ignore"):
        Jd = J + L2 @ delta_k
        M = _tr(Jd) @ P + P @ Jd
        ok = np.isfinite(M).all(axis=(1, 2))
        S = Li @ M[ok] @ Li.T
        lam = _max_eig(0.5 * (S + _tr(S)))
    tau[ok] = -lam
    for k in np.flatnonzero(ok)[np.isnan(lam)].tolist():  # a kernel that did not converge: numpy's own answer
        tau[k] = certified_decay_rate_factored(M[k], Li)
    return tau


class FlagLog:
    """The inputs of each tick's flags, recorded by a Controller that defers them (Controller.defer_flags), and
    the flags of all of them at once: one row per tick that returned a command (ControlTick.ok), in tick order.

    region, factors, tau_min: the controller's certificate; delta_k, P, P_factor, K: for compensation "fixed" or
    "off", the constant ΔK, stage 1's P, its factor L⁻¹ and K (the frozen rate of each tick at J = L1 + L2K,
    `rates`)."""

    def __init__(
        self,
        region: SaturationRegion | None,
        factors: RegionFactors | None,
        tau_min: float,
        delta_k: np.ndarray | None = None,
        P: np.ndarray | None = None,
        P_factor: np.ndarray | None = None,
        K: np.ndarray | None = None,
    ) -> None:
        self.region, self.factors, self.tau_min = region, factors, tau_min
        self._fixed = (delta_k, P, P_factor, K)
        self._rows: list[tuple] = []

    def __len__(self) -> int:
        return len(self._rows)

    def add(
        self,
        L1: np.ndarray,
        L2: np.ndarray,
        K_applied: np.ndarray,
        xi: np.ndarray,
        d_hat: np.ndarray,
        dt_s: float,
        verified_tau: float,
    ) -> None:
        """One tick's inputs (verified_tau NaN where the tick does not share the verifier's rate)."""
        self._rows.append((L1, L2, K_applied, xi, d_hat, dt_s, verified_tau))

    def _stack(self, i: int) -> np.ndarray:
        return np.array([r[i] for r in self._rows], dtype=float)

    def xi(self) -> np.ndarray:
        """ξ̂ of each row : (N, 2n)."""
        return self._stack(3)

    def d_hat(self) -> np.ndarray:
        """d̂ of each row : (N, n)."""
        return self._stack(4)

    def flags(self) -> FlagArrays:
        """The flags of every row (certificate_flags_batch; a run whose ticks differ in dt is split by dt)."""
        if not self._rows:
            return _none_flags(0)
        dts = [r[5] for r in self._rows]
        L1, L2, Ka, xi, d_hat, vt = (self._stack(i) for i in (0, 1, 2, 3, 4, 6))
        if all(dt == dts[0] for dt in dts):
            return certificate_flags_batch(self.region, self.factors, Ka, L1, L2, xi, d_hat, self.tau_min, dts[0], vt)
        out = _none_flags(len(dts))
        dt_arr = np.array(dts)
        for dt in dict.fromkeys(dts):
            rows = np.flatnonzero(dt_arr == dt)
            part = certificate_flags_batch(
                self.region,
                self.factors,
                Ka[rows],
                L1[rows],
                L2[rows],
                xi[rows],
                d_hat[rows],
                self.tau_min,
                dt,
                vt[rows],
            )
            for name in FlagArrays.__slots__:
                getattr(out, name)[rows] = getattr(part, name)
        return out

    def rates(self) -> np.ndarray | None:
        """The frozen rate of each row for the constant ΔK (fixed_gain_rates), None for an online controller."""
        delta_k, P, Li, K = self._fixed
        if delta_k is None or P is None or K is None:
            return None
        if not self._rows:
            return np.zeros(0)
        L2 = self._stack(1)
        # J = L1 + L2K of each tick (closed_loop_jacobian, one gemm per slice)
        return fixed_gain_rates(self._stack(0) + L2 @ K, L2, delta_k, P, Li)
