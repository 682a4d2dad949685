"""Resolving the controller's gain set (K, P, certificate) from the config, and the gains file."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.linalg

from fcbridge.config import BaselineConfig, Config, ConfigError, PaperGainsConfig
from fcbridge.control import stage1
from fcbridge.control.certificate import certified_decay_rate, is_positive_definite, symmetric
from fcbridge.control.jacobian import closed_loop_blocks, closed_loop_jacobian, join_gains
from fcbridge.plant import FixedWingKinematic, PlantModel

__all__ = ["GainSet", "resolve_gains", "design_from_config", "lyapunov_P", "paper_gains", "decoupled_gains",
           "save_gains", "load_gains", "plant_from_config"]


@dataclass(frozen=True, slots=True)
class GainSet:
    """K : (m, 2n) = (Kp | Ki), P : (2n, 2n) ≻ 0 its Lyapunov matrix, alpha the certified decay rate
    of J_K(trim) for V = ẽᵀPẽ (V̇ ≤ −2αV), from numpy, and where K came from."""

    K: np.ndarray
    P: np.ndarray
    alpha: float
    source: str
    certificate_ok: bool


def plant_from_config(config: Config) -> FixedWingKinematic:
    return FixedWingKinematic(airspeed_m_s=config.scenario.airspeed_m_s)


def lyapunov_P(J: np.ndarray) -> np.ndarray:
    """P solving Jᵀ P + P J = −I (exists and is ≻ 0 iff J is Hurwitz), normalised to λ_max(P) = 1."""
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


def design_from_config(config: Config, method: str | None = None) -> stage1.Stage1Result:
    """Run the stage-1 design named by config.design.method (or `method`) at the plant's trim."""
    plant = plant_from_config(config)
    x0, u0 = plant.trim()
    L1, L2 = closed_loop_blocks(plant.A(x0, u0), plant.B(x0, u0))
    d = config.design
    s = stage1.SoundDesignSettings(k_max=d.k_max, kappa=d.kappa, alpha_max=d.alpha_max,
                                   bisection_steps=d.bisection_steps)
    method = method or d.method
    if method == "sound":
        return stage1.design_sound(L1, L2, s)
    if method == "hinf":
        return stage1.design_sound_hinf(L1, L2, d.hinf_alpha, s)
    if method == "paper":
        return stage1.design_paper_evp1(L1, L2, d.eps_p)
    if method == "paper_hinf":
        return stage1.design_paper_evp1_hinf(L1, L2, d.eps_p)
    raise ConfigError(f"design.method must be one of sound, hinf, paper, got {method!r}")


def resolve_gains(config: Config, which: str | None = None) -> GainSet:
    """The K (and its P) the controller flies: 'design', 'paper', 'decoupled' or 'file'."""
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
    if which == "file":
        return load_gains(config.controller.gains_file, plant)
    raise ConfigError(f"controller.gains must be design, paper, decoupled or file, got {which!r}")


def save_gains(path: str | Path, gains: GainSet, extra: dict | None = None) -> None:
    """Write the gain set as JSON: K (m×2n, columns Kp | Ki), P, alpha, source."""
    doc = {"format": "fcbridge-gains-1", "K": gains.K.tolist(), "P": gains.P.tolist(), "alpha": gains.alpha,
           "source": gains.source, "certificate_ok": gains.certificate_ok}
    if extra:
        doc.update(extra)
    Path(path).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")


def load_gains(path: str | Path, plant: PlantModel) -> GainSet:
    """Read a gains file and re-check its certificate at this plant's trim (never trust the file)."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"cannot read gains file {path}: {exc}") from exc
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
    return gs
