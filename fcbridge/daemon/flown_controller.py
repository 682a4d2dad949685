"""The controller the daemon flies: its config, gains, plant model and stage-2 fault counters, replaced as a whole on a change.

`FlownController` is what `fcbridge.daemon.gcs_params.GcsParams` changes through its narrow
`ControllerHost` interface: try a gain matrix, apply a set of FCB_* settings. A change that cannot be
certified or built leaves the controller flown as it was.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fcbridge.config import Config
from fcbridge.controller import Controller, build_controller
from fcbridge.daemon.gcs_params import MODE_COMPENSATION, ControlSettings
from fcbridge.gains import GainSet, _gainset, plant_from_config, resolve_gains

__all__ = ["FlownController"]


def _pick(stored: float, current: float) -> float:
    """A parameter value for the config: the table stores float32, so a parameter nobody moved keeps the
    config's exact value, and a moved one reads as the shortest decimal of its float32 (0.01, not
    0.0099999998 below the 0.01 bound)."""
    s = np.float32(stored)
    return current if s == np.float32(current) else float(str(s))


class FlownController:
    """The config, gains, plant and controller flown; ``enforce_budget`` is the stage-2 solve budget switch."""

    def __init__(self, config: Config, *, enforce_budget: bool) -> None:
        self.config = config
        self.enforce_budget = enforce_budget
        self.plant = plant_from_config(config)
        self.gains: GainSet = resolve_gains(config)
        self.controller: Controller = build_controller(config, self.gains, self.plant, enforce_budget=enforce_budget)
        self._fault_base = {
            "solver_fallbacks": 0,
            "solver_exceptions": 0,
            "deadline_overruns": 0,
            "verification_rejects": 0,
        }

    @property
    def gain_matrix(self) -> np.ndarray:
        """K = [Kp Ki] : (2, 4) of the gains flown."""
        return self.gains.K

    def try_gains(self, K: np.ndarray) -> str | None:
        """Certify K at trim and fly it; returns None when applied, else why not (the gains stay)."""
        try:
            gs = _gainset(K, None, self.plant, "ground station")
            if not gs.certificate_ok:
                return "K not certified stable at trim"
        except Exception as exc:  # noqa: BLE001 - any failure means: keep the certified gains
            return f"K not certified ({type(exc).__name__})"
        self.gains = gs
        self.controller.set_gains(gs)
        return None

    def apply(self, s: ControlSettings) -> str:
        """Rebuild the controller with the settings (every config field without a parameter kept as
        configured); returns a one-line description. Raises on failure, leaving everything as it was."""
        cfg = self.config
        cfg = cfg.replace(
            limits=dataclasses.replace(
                cfg.limits,
                roll_max_deg=_pick(s.roll_max_deg, cfg.limits.roll_max_deg),
                load_factor_min=_pick(s.load_factor_min, cfg.limits.load_factor_min),
                load_factor_max=_pick(s.load_factor_max, cfg.limits.load_factor_max),
            ),
            compensation=dataclasses.replace(
                cfg.compensation,
                delta=_pick(s.delta, cfg.compensation.delta),
                rho=_pick(s.rho, cfg.compensation.rho),
            ),
            design=dataclasses.replace(cfg.design, k_max=_pick(s.k_max, cfg.design.k_max)),
        )
        # k_max bounds the sound and the LQR designs: redesign the configured kind, never switch kinds
        if s.redesign and cfg.controller.gains in ("design", "lqr"):
            self.gains = resolve_gains(cfg, cfg.controller.gains)
        gains = resolve_gains(cfg, "paper") if s.mode == "paper" else self.gains
        u = self.controller.command
        base = self.solver_faults()
        controller = build_controller(
            cfg, gains, self.plant, MODE_COMPENSATION[s.mode], enforce_budget=self.enforce_budget
        )
        self._fault_base, self.controller = base, controller
        if u is not None:
            self.controller.reset(u)
        self.config = cfg
        return f"FCB: controller mode {s.mode}, kmax {cfg.design.k_max:g}, delta {cfg.compensation.delta:g}"

    def solver_faults(self) -> dict[str, int]:
        """Stage-2 fault counters summed over every controller flown in this session."""
        pol = self.controller.policy
        base = dict(self._fault_base)
        if pol is not None:
            base["solver_fallbacks"] += pol.fallbacks
            base["solver_exceptions"] += pol.exceptions
            base["deadline_overruns"] += pol.overruns
            base["verification_rejects"] += pol.rejected
        return base
