"""The decoupled PID scheduled over airspeed: its (ω_n, ζ) rule applied at each case's V under the sound K's own
gain bound at that V."""

from __future__ import annotations

import dataclasses

import numpy as np

from fcbridge.config import BaselineConfig, Config
from fcbridge.gains import decoupled_gains, plant_from_config

__all__ = ["pid_gain_norm", "scheduled_pid"]

_STEPS = 60


def pid_gain_norm(config: Config, omega_n: float, zeta: float) -> float:
    """‖K‖₂ of the decoupled PID (ω_n, ζ) at the config's trim (K = (Kp | Ki), b Kp = 2ζω_n, b Ki = ω_n²)."""
    K = decoupled_gains(BaselineConfig(zeta=zeta, omega_n=omega_n), plant_from_config(config))
    return float(np.linalg.norm(K, 2))


def scheduled_pid(config: Config) -> Config:
    """The config with baseline.omega_n lowered to ω_n(V) = max{ω ≤ ω_n : ‖K(ω, ζ; V)‖₂ ≤ design.k_max}.

    ‖K‖₂ grows monotonically with ω (both blocks do), so ω_n(V) is found by bisection on [0, ω_n] (60 steps,
    the lower end kept: the bound holds at the returned ω). Unchanged when (ω_n, ζ) already keeps the bound.
    """
    b, k_max = config.baseline, config.design.k_max
    if pid_gain_norm(config, b.omega_n, b.zeta) <= k_max:
        return config
    lo, hi = 0.0, b.omega_n
    for _ in range(_STEPS):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if pid_gain_norm(config, mid, b.zeta) <= k_max else (lo, mid)
    return dataclasses.replace(config, baseline=dataclasses.replace(b, omega_n=lo))
