"""The controller's sections: [limits], [design], [compensation], [controller], [paper], [baseline], [lqr], [certificate]."""

from __future__ import annotations

import math
from dataclasses import dataclass

from fcbridge.config.checks import check_bounds, is_plain_finite
from fcbridge.control.stage2.faults import FAULT_KINDS
from fcbridge.validation import (
    Bound,
    is_number,
    need,
    need_choice,
    need_finite,
    need_in_range,
    need_int,
    need_subset,
)

__all__ = [
    "COMPENSATION_OBJECTIVES",
    "LimitsConfig",
    "DesignConfig",
    "CompensationConfig",
    "ControllerConfig",
    "PaperGainsConfig",
    "BaselineConfig",
    "LqrConfig",
    "CertificateConfig",
]


@dataclass(frozen=True, slots=True)
class LimitsConfig:
    """Command limits |φ| ≤ roll_max, n_z ∈ [nz_min, nz_max], |φ̇| ≤ roll_rate_max, |ṅ_z| ≤ nz_rate_max."""

    roll_max_deg: float = 60.0
    load_factor_min: float = 0.0
    load_factor_max: float = 3.0
    roll_rate_max_deg_s: float = 60.0
    load_factor_rate_max_per_s: float = 2.0

    def __post_init__(self) -> None:
        check_bounds(self, "limits")


@dataclass(frozen=True, slots=True)
class DesignConfig:
    """Stage 1: method (sound GEVP, sound H∞, paper EVP1) and its bounds."""

    method: str = "sound"
    k_max: float = 5.0
    kappa: float = 100.0
    alpha_max: float = 20.0
    bisection_steps: int = 25
    hinf_alpha: float = 0.5
    eps_p: float = 1.0
    eps_q: float = 1.0

    def __post_init__(self) -> None:
        need_choice("design.method", self.method, ("sound", "hinf", "paper"))
        check_bounds(self, "design")


#: compensation.objective: "decay" maximises the certified rate τ − ρ‖ΔK‖²; the others are the error-dependent
#: objectives of fcbridge.control.stage2.problems.tracking over the same constraint set.
COMPENSATION_OBJECTIVES: tuple[str, ...] = ("decay", "cost_to_go", "horizon")

_TRACKING_BOUNDS = {
    "tracking_step_s": Bound(0.001, 10.0, unit="s", doc="h of the cost-to-go objective"),
    "tracking_horizon_s": Bound(0.01, 20.0, unit="s", doc="the horizon objective's last sample"),
    "tracking_rho_error": Bound(0.0, 1e6, doc="ρ_e on ‖ΔK‖²_F ‖ẽ‖²"),
    "tracking_trust_region": Bound(0.0, 20.0, doc="box radius on ΔK of the tracking objectives (0: δ)"),
    "tracking_tau_margin": Bound(0.0, 10.0, doc="the tracking solver's τ floor is τ_min (1 + this)"),
}


@dataclass(frozen=True, slots=True)
class CompensationConfig:
    """Stage 2: δ box, ρ regulariser, τ_min accepted, backend (fast = compiled interior point, falling
    back to Clarabel if not built; clarabel direct; cvxpy DPP; rebuild),
    the real-time solve budget, and fault injection for testing (fault_rate = 0: off).

    objective: what stage 2 optimises over the region constraint set (COMPENSATION_OBJECTIVES); the tracking_*
    fields are the error-dependent objectives' settings (fcbridge.control.stage2.problems.tracking): step h,
    horizon length and samples, ρ_e, the trust region (0: the box δ), the τ floor's margin over τ_min, and the
    weight of each input's row of ΔK (roll, load factor) in the ΔK penalty."""

    delta: float = 2.0
    rho: float = 1e-4
    tau_min: float = 1e-3
    backend: str = "fast"
    solve_budget_ms: float = 5.0
    fault_rate: float = 0.0
    fault_kinds: tuple[str, ...] = FAULT_KINDS
    fault_seed: int = 0
    # the paired evidence study (docs/evidence.md) found "horizon" better than "decay"; the paper's
    # reproduction and the sweeps' decay variants pin "decay"
    objective: str = "horizon"
    tracking_step_s: float = 0.1
    tracking_horizon_s: float = 2.0
    tracking_horizon_steps: int = 20
    tracking_rho_error: float = 0.1  # config/tracking.toml (tools/calibrate_tracking.py)
    tracking_trust_region: float = 0.0
    tracking_tau_margin: float = 0.25  # config/tracking.toml (tools/calibrate_tracking.py)
    tracking_input_weights: tuple[float, ...] = (1000.0, 1.0)  # config/tracking.toml

    def __post_init__(self) -> None:
        check_bounds(self, "compensation")
        need_choice("compensation.backend", self.backend, ("clarabel", "fast", "cvxpy", "rebuild"))
        need_choice("compensation.objective", self.objective, COMPENSATION_OBJECTIVES)
        for name, bound in _TRACKING_BOUNDS.items():
            need_in_range(f"compensation.{name}", getattr(self, name), bound)
        need_int("compensation.tracking_horizon_steps", self.tracking_horizon_steps, Bound(1, 200))
        weights = self.tracking_input_weights
        need(
            isinstance(weights, tuple)
            and len(weights) == 2
            and all(is_plain_finite(w) and 1e-3 <= w <= 1e6 for w in weights),
            "compensation.tracking_input_weights",
            "two weights (roll, load factor) in [0.001, 1e6]",
            weights,
        )
        need_subset("compensation.fault_kinds", self.fault_kinds, FAULT_KINDS)


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """Which K the controller flies and which ΔK: gains ∈ {design, paper, decoupled, lqr, file},
    compensation ∈ {online, off, paper_fixed, fixed}; gains_file for gains = "file"; delta_k_fixed : (m, 2n)
    = (ΔKp | ΔKi), the constant ΔK of compensation = "fixed" (e.g. a sweep's calibrated time-mean of online ΔK;
    its ‖·‖₂ ≤ design.k_max is checked where the controller is built, the one place both sections meet)."""

    gains: str = "design"
    compensation: str = "online"
    gains_file: str = ""
    delta_k_fixed: tuple[tuple[float, ...], ...] = ()

    def __post_init__(self) -> None:
        need_choice("controller.gains", self.gains, ("design", "paper", "decoupled", "lqr", "file"))
        need_choice("controller.compensation", self.compensation, ("online", "off", "paper_fixed", "fixed"))
        need(
            self.gains != "file" or bool(self.gains_file),
            "controller.gains_file",
            'set when gains = "file"',
            self.gains_file,
        )
        dk = self.delta_k_fixed
        # m × 2n = 2 × 4 for the (χ, γ) plant with inputs (φ, n_z)
        ok = len(dk) == 0 or (len(dk) == 2 and all(len(r) == 4 and all(is_plain_finite(c) for c in r) for r in dk))
        need(ok, "controller.delta_k_fixed", "empty or a finite 2×4 array (ΔKp | ΔKi)", dk)
        need(
            self.compensation != "fixed" or len(dk) > 0,
            "controller.delta_k_fixed",
            'set when compensation = "fixed"',
            dk,
        )


@dataclass(frozen=True, slots=True)
class PaperGainsConfig:
    """The gains printed in the paper (Sec. 4): Kp = kp I, Ki = ki I and the reported ΔKp, ΔKi."""

    kp: float = 1.0159
    ki: float = 2.0406
    delta_kp: tuple[tuple[float, ...], ...] = ((-0.3809, -0.7744), (7.2946, 4.1368))
    delta_ki: tuple[tuple[float, ...], ...] = ((-1.4029, 0.0), (1.1045, 3.0609))

    def __post_init__(self) -> None:
        need_finite("paper.kp", self.kp)
        need_finite("paper.ki", self.ki)
        for name in ("delta_kp", "delta_ki"):
            v = getattr(self, name)
            ok = len(v) == 2 and all(len(r) == 2 and all(is_plain_finite(c) for c in r) for r in v)
            need(ok, f"paper.{name}", "a finite 2×2 array", v)


@dataclass(frozen=True, slots=True)
class BaselineConfig:
    """Decoupled SISO PID baseline: each channel ë = −b (Ki e + Kp ė) placed at s² + 2ζω s + ω²."""

    zeta: float = 0.9
    omega_n: float = 0.6

    def __post_init__(self) -> None:
        check_bounds(self, "baseline")


@dataclass(frozen=True, slots=True)
class LqrConfig:
    """The LQR-designed PI baseline (gains = "lqr", fcbridge.control.lqr), weighted by Bryson's rule.

    Q = diag(1/ė_max², 1/e_max²) on ẽ = (ė, e) (both channels, rad), R = diag(1/u̇_max²) on the command rate with
    u̇_max the [limits] rate limits; R is then scaled up just enough for ‖K‖₂ ≤ design.k_max.
    error_max_deg: e_max, the error the loop should answer with the full command rate (at the paper's limits
    30° makes the k_max budget bind, so lqr and the sound design spend the same ‖K‖₂);
    error_rate_max_deg_s: ė_max, 0 = per channel the largest |χ̇|, |γ̇| the command value limits reach from trim.
    """

    error_max_deg: float = 30.0
    error_rate_max_deg_s: float = 0.0

    def __post_init__(self) -> None:
        check_bounds(self, "lqr")
        # a rate a hair above 0 would weigh ė by ~1e12 and make the Riccati solve ill-conditioned
        need(
            self.error_rate_max_deg_s == 0 or self.error_rate_max_deg_s >= 0.1,
            "lqr.error_rate_max_deg_s",
            "0 (from the value limits) or ≥ 0.1 deg/s",
            self.error_rate_max_deg_s,
        )


def _is_finite(value: object) -> bool:
    """A finite real number (not a bool or a string)."""
    return is_number(value) and math.isfinite(float(value))  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class CertificateConfig:
    """The saturation-aware certificate (stage-1 region design and the per-tick flags).

    The envelope the region must cover: |φ| ≤ roll_max_deg, |γ| ≤ flight_path_max_deg, n_z ∈
    [load_factor_min, load_factor_max], V ∈ [airspeed_min_m_s, airspeed_max_m_s]. A value of 0 means
    "derive it": roll and n_z from [limits], V from scenario.airspeed_m_s, γ_max = max(|γ₀|, |γ_ref|) + 15°
    (at most 80°). d_bar_rad_s: the per-channel disturbance bound |d_i| ≤ d̄_i; empty = the scenario's L/2.
    The region is designed at beta_fraction × β* (β* the largest rate for which any region exists);
    a tick's sector rate must reach tau_min_fraction × β (the stated requirement behind lmi_ok).
    """

    roll_max_deg: float = 0.0
    flight_path_max_deg: float = 0.0
    load_factor_min: float = 0.0
    load_factor_max: float = 0.0
    airspeed_min_m_s: float = 0.0
    airspeed_max_m_s: float = 0.0
    d_bar_rad_s: tuple[float, ...] = ()
    beta_fraction: float = 0.5
    tau_min_fraction: float = 0.5
    bisection_steps: int = 10

    def __post_init__(self) -> None:
        p = "certificate"
        need(
            _is_finite(self.roll_max_deg) and 0 <= self.roll_max_deg < 85,
            f"{p}.roll_max_deg",
            "in [0, 85) deg (0: the roll limit)",
            self.roll_max_deg,
        )
        need(
            _is_finite(self.flight_path_max_deg) and 0 <= self.flight_path_max_deg <= 80,
            f"{p}.flight_path_max_deg",
            "in [0, 80] deg (0: derived from the scenario)",
            self.flight_path_max_deg,
        )
        need(
            _is_finite(self.load_factor_min) and -5 <= self.load_factor_min < 1,
            f"{p}.load_factor_min",
            "in [-5, 1)",
            self.load_factor_min,
        )
        need(
            _is_finite(self.load_factor_max) and (self.load_factor_max == 0 or 1 < self.load_factor_max <= 10),
            f"{p}.load_factor_max",
            "0 (the limit) or in (1, 10]",
            self.load_factor_max,
        )
        for name in ("airspeed_min_m_s", "airspeed_max_m_s"):
            v = getattr(self, name)
            need(_is_finite(v) and (v == 0 or 5 <= v <= 200), f"{p}.{name}", "0 (the scenario's) or in [5, 200] m/s", v)
        if self.airspeed_min_m_s and self.airspeed_max_m_s:
            need(
                self.airspeed_min_m_s <= self.airspeed_max_m_s,
                f"{p}.airspeed_max_m_s",
                "≥ airspeed_min_m_s",
                self.airspeed_max_m_s,
            )
        need(
            len(self.d_bar_rad_s) in (0, 2) and all(_is_finite(v) and 0 <= v <= 10 for v in self.d_bar_rad_s),
            f"{p}.d_bar_rad_s",
            "empty (L/2) or two values in [0, 10] rad/s",
            self.d_bar_rad_s,
        )
        need(
            _is_finite(self.beta_fraction) and 0 < self.beta_fraction < 1,
            f"{p}.beta_fraction",
            "in (0, 1)",
            self.beta_fraction,
        )
        need(
            _is_finite(self.tau_min_fraction) and 0 < self.tau_min_fraction <= 1,
            f"{p}.tau_min_fraction",
            "in (0, 1]",
            self.tau_min_fraction,
        )
        need(
            isinstance(self.bisection_steps, int) and 1 <= self.bisection_steps <= 60,
            f"{p}.bisection_steps",
            "an integer in [1, 60]",
            self.bisection_steps,
        )
