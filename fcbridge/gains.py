"""Resolving the controller's gain set (K, P, certificate) from the config, and the gains file."""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fcbridge.config.control import BaselineConfig, PaperGainsConfig
from fcbridge.config.model import Config
from fcbridge.control.certificate import certified_decay_rate, is_positive_definite, symmetric
from fcbridge.control.jacobian import closed_loop_blocks, closed_loop_jacobian, join_gains
from fcbridge.control.region import design as region_design
from fcbridge.control.region.certificate import SaturationRegion
from fcbridge.control.region.envelope import EnvelopeSpec, envelope_vertices
from fcbridge.control.region.json_form import region_from_json, region_to_json
from fcbridge.plant import FixedWingKinematic, PlantModel
from fcbridge.text_input import read_json_bounded
from fcbridge.units import wrap_angle
from fcbridge.validation import ConfigError

if TYPE_CHECKING:
    from fcbridge.control import lqr
    from fcbridge.control.stage1 import sound as stage1
    from fcbridge.control.stage1.result import Stage1Result

_log = logging.getLogger(__name__)
# stage 1 and the LQR (cvxpy, scipy: ≈ 0.7 s to import) are imported where they design: the sweep's parent needs neither

__all__ = [
    "GainSet",
    "resolve_gains",
    "design_from_config",
    "lyapunov_P",
    "paper_gains",
    "decoupled_gains",
    "lqr_design",
    "save_gains",
    "load_gains",
    "plant_from_config",
    "envelope_from_config",
    "region_settings_from_config",
    "start_xi",
    "design_region_from_config",
    "with_region",
]


@dataclass(frozen=True, slots=True)
class GainSet:
    """K : (m, 2n) = (Kp | Ki), P : (2n, 2n) ≻ 0 its Lyapunov matrix, alpha the certified decay rate
    of J_K(trim) for V = ẽᵀPẽ (V̇ ≤ −2αV), from numpy, and where K came from."""

    K: np.ndarray
    P: np.ndarray
    alpha: float
    source: str
    certificate_ok: bool
    # the saturation-aware certificate of K (stage-1 region design) and the vertices it was checked at;
    # None when no region exists for this K (then no tick is ever flagged certified)
    region: SaturationRegion | None = None
    region_vertices: np.ndarray | None = None
    # why a region design found none, in a few words (region_design.REFUSAL_BRIEF); "" otherwise
    region_refusal: str = ""


def plant_from_config(config: Config) -> FixedWingKinematic:
    return FixedWingKinematic(airspeed_m_s=config.scenario.airspeed_m_s)


def lyapunov_P(J: np.ndarray) -> np.ndarray:
    """P solving Jᵀ P + P J = −I (exists and is ≻ 0 iff J is Hurwitz), normalised to λ_max(P) = 1."""
    import scipy.linalg

    P = symmetric(scipy.linalg.solve_continuous_lyapunov(J.T, -np.eye(J.shape[0])))
    return P / np.linalg.eigvalsh(P)[-1]


def _gainset(K: np.ndarray, P: np.ndarray | None, plant: PlantModel, source: str) -> GainSet:
    x0, u0 = plant.trim()
    L1, L2 = closed_loop_blocks(plant.A(x0, u0), plant.B(x0, u0))
    J = closed_loop_jacobian(L1, L2, K)
    if P is None:
        # a margin: near the imaginary axis the Lyapunov solve is ill-posed and certifies nothing
        if np.max(np.linalg.eigvals(J).real) >= -1e-6:
            raise ConfigError(f"gains from {source} do not stabilise the plant at trim: no Lyapunov matrix exists")
        P = lyapunov_P(J)
    # rate of V = ẽᵀPẽ: JᵀP + PJ + τP ⪯ 0 with τ = 2α
    tau = certified_decay_rate(J.T @ P + P @ J, P)
    ok = bool(is_positive_definite(P) and tau > 0)
    return GainSet(K=K, P=P, alpha=0.5 * tau, source=source, certificate_ok=ok)


def paper_gains(paper: PaperGainsConfig) -> np.ndarray:
    """K = (kp I | ki I) as printed in the paper."""
    return join_gains(paper.kp * np.eye(2), paper.ki * np.eye(2))


def paper_delta_k(paper: PaperGainsConfig) -> np.ndarray:
    """ΔK = (ΔKp | ΔKi) as printed in the paper."""
    return join_gains(np.array(paper.delta_kp), np.array(paper.delta_ki))


def decoupled_gains(baseline: BaselineConfig, plant: PlantModel) -> np.ndarray:
    """Per-channel SISO PID on ë_i = −b_i u̇_i: b Kp = 2ζω_n, b Ki = ω_n², b_i = B_ii(trim)."""
    x0, u0 = plant.trim()
    b = np.diag(plant.B(x0, u0))
    kp = 2 * baseline.zeta * baseline.omega_n / b
    ki = baseline.omega_n**2 / b
    return join_gains(np.diag(kp), np.diag(ki))


def _reachable_rates(config: Config, plant: PlantModel) -> np.ndarray:
    """ė_max : (n,), per channel the largest |ẋ_i| = |f_i(x_trim, u)| with one command at a value limit and the
    others at trim (the paper's plant: g tan φ_max / V for χ, g max(n_z,max − 1, 1 − n_z,min) / V for γ)."""
    lim = config.limits
    roll = math.radians(lim.roll_max_deg)
    x0, u0 = plant.trim()
    ends = ((-roll, roll), (lim.load_factor_min, lim.load_factor_max))
    rates = [np.abs(plant.f(x0, np.where(np.arange(u0.size) == j, v, u0))) for j, vs in enumerate(ends) for v in vs]
    return np.max(rates, axis=0)


def lqr_design(config: Config, plant: PlantModel) -> lqr.LqrResult:
    """The LQR PI at the plant's trim (fcbridge.control.lqr) with Bryson weights from [lqr] and [limits]:
    Q = diag(1/ė_max², 1/e_max²) on ẽ = (ė, e), R₀ = diag(1/u̇_max²) on u̇ = (φ̇, ṅ_z), ‖K‖₂ ≤ design.k_max."""
    c, lim = config.lqr, config.limits
    n = plant.n_states
    e_rate = (
        np.full(n, math.radians(c.error_rate_max_deg_s)) if c.error_rate_max_deg_s else _reachable_rates(config, plant)
    )
    from fcbridge.control import lqr

    Q = lqr.bryson_weights(np.concatenate([e_rate, np.full(n, math.radians(c.error_max_deg))]))
    R0 = lqr.bryson_weights(np.array([math.radians(lim.roll_rate_max_deg_s), lim.load_factor_rate_max_per_s]))
    x0, u0 = plant.trim()
    L1, L2 = closed_loop_blocks(plant.A(x0, u0), plant.B(x0, u0))
    try:
        return lqr.lqr_pi(L1, L2, Q, R0, config.design.k_max)
    except ValueError as exc:
        raise ConfigError(f"lqr design failed: {exc}") from exc


def design_from_config(config: Config, method: str | None = None) -> Stage1Result:
    """Run the stage-1 design named by config.design.method (or `method`) at the plant's trim."""
    plant = plant_from_config(config)
    x0, u0 = plant.trim()
    L1, L2 = (np.asarray(M, dtype=float) for M in closed_loop_blocks(plant.A(x0, u0), plant.B(x0, u0)))
    d = config.design
    from fcbridge.control.stage1 import sound as stage1

    s = stage1.SoundDesignSettings(
        k_max=d.k_max, kappa=d.kappa, alpha_max=d.alpha_max, bisection_steps=d.bisection_steps
    )
    method = method or d.method
    if method not in ("sound", "hinf", "paper", "paper_hinf"):
        raise ConfigError(f"design.method must be one of sound, hinf, paper, got {method!r}")
    # only the inputs the method reads are in the key, so e.g. eps_p does not split the sound designs
    extra = {"sound": (), "hinf": (d.hinf_alpha,), "paper": (d.eps_p,), "paper_hinf": (d.eps_p,)}[method]
    settings = s if method in ("sound", "hinf") else None
    res = _design_stage1_memo(method, L1.tobytes(), L1.shape, L2.tobytes(), L2.shape, settings, extra)
    # copies: a caller that edits K or P in place must not edit the remembered design
    return dataclasses.replace(
        res,
        **{f: getattr(res, f).copy() for f in ("K", "P", "eigenvalues") if getattr(res, f) is not None},
    )


@functools.lru_cache(maxsize=64)
def _design_stage1_memo(
    method: str,
    L1_bytes: bytes,
    L1_shape: tuple[int, ...],
    L2_bytes: bytes,
    L2_shape: tuple[int, ...],
    settings: stage1.SoundDesignSettings | None,
    extra: tuple[float, ...],
) -> Stage1Result:
    """The stage-1 design for hashable inputs, remembered like _design_region_memo: it is a pure function of
    (method, L1, L2, settings or ε_P / α) costing ≈ 0.2 s of SDPs (a 25-step bisection), asked for again by every
    controller built from the same config (a sweep's variants, a daemon's parameter change, the tests).
    A remembered result keeps the solve_time_s of the run that computed it."""
    L1 = np.frombuffer(L1_bytes, dtype=float).reshape(L1_shape).copy()
    L2 = np.frombuffer(L2_bytes, dtype=float).reshape(L2_shape).copy()
    from fcbridge.control.stage1 import sound as stage1
    from fcbridge.control.stage1.paper import design_paper_evp1, design_paper_evp1_hinf

    if method == "sound":
        return stage1.design_sound(L1, L2, settings)
    if method == "hinf":
        return stage1.design_sound_hinf(L1, L2, extra[0], settings)
    if method == "paper":
        return design_paper_evp1(L1, L2, extra[0])
    return design_paper_evp1_hinf(L1, L2, extra[0])


def resolve_gains(config: Config, which: str | None = None) -> GainSet:
    """The K (and its P) the controller flies: 'design', 'paper', 'decoupled', 'lqr' or 'file', with the
    saturation-aware region designed for that K (a file's own region is re-checked and kept)."""
    gs = _resolve_gains(config, which)
    if gs.region is not None:
        # a file's region must also hold on this config's envelope (its own vertices could cover less)
        try:
            vertices = envelope_vertices(envelope_from_config(config))
            ok, _ = region_design.region_checks(gs.region, gs.K, vertices, gs.region.beta)
        except ValueError as exc:  # ConfigError too: this config's envelope admits no region
            _log.warning("gains file region not usable here: %s", exc)
            ok = False
        if ok:
            return dataclasses.replace(gs, region_vertices=vertices)
    return with_region(gs, config)


def _resolve_gains(config: Config, which: str | None = None) -> GainSet:
    plant = plant_from_config(config)
    which = which or config.controller.gains
    if which == "design":
        res = design_from_config(config)
        if res.K is None:
            raise ConfigError(f"stage-1 design failed: {res.status}; " + "; ".join(res.notes))
        if res.mode == "sound":
            if not res.certificate_ok:
                raise ConfigError("stage-1 design returned gains whose certificate fails the independent check")
            return _gainset(res.K, res.P, plant, f"design:{res.method}")
        # paper EVP1's P = ε_P I certifies nothing; judge its K with a Lyapunov P instead
        return _gainset(res.K, None, plant, f"design:{res.method}")
    if which == "paper":
        return _gainset(paper_gains(config.paper), None, plant, "paper")
    if which == "decoupled":
        return _gainset(decoupled_gains(config.baseline, plant), None, plant, "decoupled")
    if which == "lqr":
        # the Riccati S is the Lyapunov matrix of the LQR cost, not a decay certificate; judge K like decoupled
        return _gainset(lqr_design(config, plant).K, None, plant, "lqr")
    if which == "file":
        return load_gains(config.controller.gains_file, plant)
    raise ConfigError(f"controller.gains must be design, paper, decoupled, lqr or file, got {which!r}")


def save_gains(path: str | Path, gains: GainSet, extra: dict | None = None) -> None:
    """Write the gain set as JSON: K (m×2n, columns Kp | Ki), P, alpha, source."""
    doc = {
        "format": "fcbridge-gains-1",
        "K": gains.K.tolist(),
        "P": gains.P.tolist(),
        "alpha": gains.alpha,
        "source": gains.source,
        "certificate_ok": gains.certificate_ok,
    }
    if gains.region is not None and gains.region_vertices is not None:
        doc["region"] = region_to_json(gains.region, gains.region_vertices)
    doc.update(extra or {})
    Path(path).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")


def load_gains(path: str | Path, plant: PlantModel) -> GainSet:
    """Read a gains file and re-check its certificate at this plant's trim (never trust the file)."""
    try:
        doc = read_json_bounded(path)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot read gains file {path}: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != "fcbridge-gains-1":
        raise ConfigError(f"{path} is not an fcbridge gains file")
    try:
        K = np.array(doc["K"], dtype=float)
        P = np.array(doc["P"], dtype=float) if doc.get("P") is not None else None
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"gains file {path}: K/P malformed: {exc}") from exc
    m, n = plant.n_inputs, plant.n_states
    if K.shape != (m, 2 * n) or not np.all(np.isfinite(K)):
        raise ConfigError(f"gains file {path}: K must be a finite {m}×{2 * n} array, got shape {K.shape}")
    if P is not None and (P.shape != (2 * n, 2 * n) or not is_positive_definite(P)):
        raise ConfigError(f"gains file {path}: P must be a symmetric positive definite {2 * n}×{2 * n} array")
    gs = _gainset(K, P, plant, f"file:{path}")
    if not gs.certificate_ok or not math.isfinite(gs.alpha):
        raise ConfigError(f"gains file {path}: the stored K and P do not certify decay at trim")
    if doc.get("region") is not None:
        region, vertices = region_from_json(doc["region"], K, f"gains file {path}")
        gs = dataclasses.replace(gs, region=region, region_vertices=vertices)
    return gs


def envelope_from_config(config: Config) -> EnvelopeSpec:
    """The envelope of [certificate] with its derived defaults, kept inside [limits] (module docstring of
    region.design: outside the limits a value clip would act inside E, which the certificate does not model)."""
    c, lim, sc = config.certificate, config.limits, config.scenario
    roll = c.roll_max_deg or lim.roll_max_deg
    if roll > lim.roll_max_deg:
        raise ConfigError(f"certificate.roll_max_deg must be ≤ limits.roll_max_deg = {lim.roll_max_deg}, got {roll}")
    gamma = c.flight_path_max_deg or min(80.0, max(abs(sc.flight_path0_deg), abs(sc.flight_path_ref_deg)) + 15.0)
    if abs(sc.flight_path_ref_deg) >= gamma:
        raise ConfigError(f"certificate.flight_path_max_deg = {gamma} must exceed |scenario.flight_path_ref_deg|")
    nz_max = c.load_factor_max or lim.load_factor_max
    if nz_max > lim.load_factor_max:
        raise ConfigError(f"certificate.load_factor_max must be ≤ limits.load_factor_max = {lim.load_factor_max}")
    v_lo = c.airspeed_min_m_s or sc.airspeed_m_s
    v_hi = c.airspeed_max_m_s or max(sc.airspeed_m_s, v_lo)
    try:
        return EnvelopeSpec(
            math.radians(roll),
            math.radians(gamma),
            max(c.load_factor_min, lim.load_factor_min),
            nz_max,
            v_lo,
            v_hi,
            math.radians(sc.flight_path_ref_deg),
        )
    except ValueError as exc:
        raise ConfigError(f"certificate: {exc}") from exc


def region_settings_from_config(config: Config) -> region_design.RegionDesignSettings:
    """Rate limits (φ̇, ṅ_z) from [limits], d̄ from [certificate] (default: the scenario's L/2 per channel)."""
    c = config.certificate
    d_bar = np.array(c.d_bar_rad_s) if c.d_bar_rad_s else np.full(2, 0.5 * config.scenario.disturbance_level)
    rates = np.array([math.radians(config.limits.roll_rate_max_deg_s), config.limits.load_factor_rate_max_per_s])
    return region_design.RegionDesignSettings(
        rate_limits=rates,
        d_bar=d_bar,
        beta_fraction=c.beta_fraction,
        bisection_steps=c.bisection_steps,
        k_max=config.design.k_max,
        dt_s=config.scenario.dt_s,
        tau_min_fraction=c.tau_min_fraction,
    )


def start_xi(config: Config, plant: PlantModel | None = None) -> np.ndarray:
    """ξ₀ = (−f(x₀, u₀), e₀) : (2n,) of the scenario's start (course error wrapped)."""
    plant = plant or plant_from_config(config)
    sc = config.scenario
    e0 = sc.reference - sc.x0
    e0[0] = wrap_angle(e0[0])
    return np.concatenate([-np.asarray(plant.f(sc.x0, sc.u0), dtype=float), e0])


def design_region_from_config(config: Config, K: np.ndarray) -> region_design.RegionDesign:
    """The stage-1 region design for gain K with the envelope, limits and d̄ of the config."""
    env = envelope_from_config(config)
    if not env.airspeed_min_m_s <= config.scenario.airspeed_m_s <= env.airspeed_max_m_s:
        raise ConfigError("certificate: the airspeed range must contain scenario.airspeed_m_s")
    s = region_settings_from_config(config)
    K = np.asarray(K, dtype=float)
    xi0 = np.asarray(start_xi(config), dtype=float)
    key = (
        tuple(s.rate_limits.tolist()),
        tuple(s.d_bar.tolist()),
        s.beta_fraction,
        s.beta_max,
        s.bisection_steps,
        s.margin,
        s.k_max,
        s.dt_s,
        s.tau_min_fraction,
    )
    return _design_region_memo(K.tobytes(), K.shape, env, key, xi0.tobytes())


@functools.lru_cache(maxsize=64)
def _design_region_memo(
    K_bytes: bytes, K_shape: tuple[int, ...], env: EnvelopeSpec, settings_key: tuple, xi0_bytes: bytes
) -> region_design.RegionDesign:
    """design_region for hashable inputs, remembered: the region is a pure function of (K, envelope,
    settings, ξ₀) and costs ≈ 1 s of SDPs, while a process may ask for the same one many times (a sweep's
    variants, a daemon rebuilding its controller, the tests)."""
    rates, d_bar, beta_fraction, beta_max, steps, margin, k_max, dt_s, tau_min_fraction = settings_key
    settings = region_design.RegionDesignSettings(
        rate_limits=np.array(rates),
        d_bar=np.array(d_bar),
        beta_fraction=beta_fraction,
        beta_max=beta_max,
        bisection_steps=steps,
        margin=margin,
        k_max=k_max,
        dt_s=dt_s,
        tau_min_fraction=tau_min_fraction,
    )
    K = np.frombuffer(K_bytes, dtype=float).reshape(K_shape).copy()
    return region_design.design_region(K, env, settings, np.frombuffer(xi0_bytes, dtype=float).copy())


def with_region(gains: GainSet, config: Config) -> GainSet:
    """The gain set with its region (None when the design finds none or its numpy check fails)."""
    try:
        res = design_region_from_config(config, gains.K)
    except ValueError as exc:  # an envelope with no room for a region (e.g. no n_z margin at the roll limit)
        _log.warning("no saturation region: %s", exc)
        return dataclasses.replace(gains, region=None, region_vertices=None, region_refusal="no envelope room")
    if not res.check_ok:
        _log.warning("no saturation region (%s): %s", res.status, "; ".join(res.notes))
        brief = region_design.REFUSAL_BRIEF.get(res.status, res.status)
        return dataclasses.replace(gains, region=None, region_vertices=None, region_refusal=brief)
    return dataclasses.replace(gains, region=res.region, region_vertices=res.vertices, region_refusal="")
