"""The controller the daemon flies: its config, gains, plant model and stage-2 fault counters, replaced as a whole on a change.

`FlownController` is what `fcbridge.daemon.gcs_params.GcsParams` changes through its narrow
`ControllerHost` interface: try a gain matrix, apply a set of FCB_* settings. A change that cannot be
certified or built leaves the controller flown as it was. The designs a change asks for run through a
`fcbridge.daemon.designs.DesignRunner`: a new gain bound designs the gains anew while the old ones fly, and gains
flown without a saturation region (set by a ground station, or whose region no longer fits the limits) get one
designed for them; ``poll_designs`` adopts a design once it is done, unless a later change has overtaken it.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from fcbridge.config import Config
from fcbridge.controller import Controller, build_controller
from fcbridge.daemon.designs import BackgroundDesigns, DesignOutcome, DesignRequest, DesignRunner, InlineDesigns
from fcbridge.daemon.gcs_params import MODE_COMPENSATION, MODE_INDEX_OF, MODE_NAMES, ControlSettings
from fcbridge.daemon.options import DaemonOptions
from fcbridge.gains import GainSet, _gainset, plant_from_config, resolve_gains
from fcbridge.run_folder import FlownDesign

__all__ = ["MAX_KEPT_DESIGNS", "FlownController"]

_log = logging.getLogger(__name__)

#: designs kept for the run folder per session; ticks flown with later ones are recorded as design −1
MAX_KEPT_DESIGNS = 64


def _pick(stored: float, current: float) -> float:
    """A parameter value for the config: the table stores float32, so a parameter nobody moved keeps the
    config's exact value, and a moved one reads as the shortest decimal of its float32 (0.01, not
    0.0099999998 below the 0.01 bound)."""
    s = np.float32(stored)
    return current if s == np.float32(current) else float(str(s))


class FlownController:
    """The config, gains, plant and controller flown; ``enforce_budget`` is the stage-2 solve budget switch, and
    ``options.background_designs`` says where the designs a change asks for run."""

    def __init__(self, config: Config, options: DaemonOptions) -> None:
        self.config = config
        self.enforce_budget = enforce_budget = options.enforce_solve_budget
        self.plant = plant_from_config(config)
        self.gains: GainSet = resolve_gains(config)
        self.controller: Controller = build_controller(config, self.gains, self.plant, enforce_budget=enforce_budget)
        self._designs: DesignRunner = BackgroundDesigns() if options.background_designs else InlineDesigns()
        self._generation = 0  # changes so far: a design asked for before the latest one is not adopted
        # the FCB_MODE name the controller was last built for (GcsParams starts FCB_MODE the same way)
        self._mode = MODE_NAMES[MODE_INDEX_OF.get(config.controller.compensation, 0)]
        self._region_asked: tuple[bytes, Config] | None = None  # (K, config) a region was last asked for
        self._fault_base = {
            "solver_fallbacks": 0,
            "solver_exceptions": 0,
            "deadline_overruns": 0,
            "verification_rejects": 0,
        }
        # the designs ticks were flown with, for the run folder (record.csv's design column numbers them)
        self.designs: list[FlownDesign] = []
        self._numbered: tuple[Controller, GainSet, int] | None = None  # the controller and gains last numbered

    @property
    def gain_matrix(self) -> np.ndarray:
        """K = [Kp Ki] : (2, 4) of the gains flown."""
        return self.gains.K

    @property
    def design_number(self) -> int:
        """The number in ``designs`` of the design flown now, kept on first use; −1 once MAX_KEPT_DESIGNS are
        kept (a ground station changing settings without end must not grow the daemon's memory without end)."""
        ctl = self.controller
        if self._numbered is not None and self._numbered[0] is ctl and self._numbered[1] is ctl.gains:
            return self._numbered[2]
        number = next((i for i, d in enumerate(self.designs) if d.gains is ctl.gains and d.config == self.config), None)
        if number is None and len(self.designs) < MAX_KEPT_DESIGNS:
            number = len(self.designs)
            self.designs.append(FlownDesign.of(self.config, ctl))
        elif number is None:
            number = -1
            if self._numbered is None or self._numbered[2] != -1:
                _log.warning("more than %d designs flown: later ones are not kept for the run folder", MAX_KEPT_DESIGNS)
        self._numbered = (ctl, ctl.gains, number)
        return number

    def folder_designs(self) -> list[FlownDesign]:
        """The run folder's designs: ``designs``, or the design flown now when no tick was recorded."""
        return self.designs or [FlownDesign.of(self.config, self.controller)]

    def try_gains(self, K: np.ndarray) -> str | None:
        """Certify K at trim and fly it; returns None when applied, else why not (the gains stay)."""
        try:
            gs = _gainset(K, None, self.plant, "ground station")
            if not gs.certificate_ok:
                return "K not certified stable at trim"
        except Exception as exc:  # noqa: BLE001 - any failure means: keep the certified gains
            return f"K not certified ({type(exc).__name__})"
        self._generation += 1
        self.gains = gs
        self.controller.set_gains(gs)
        return None

    def close(self) -> None:
        """Stop any design still running."""
        self._designs.close()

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
        gains = resolve_gains(cfg, "paper") if s.mode == "paper" else self.gains
        self._build(cfg, gains, s.mode)
        self._generation += 1
        text = f"FCB: controller mode {s.mode}, kmax {cfg.design.k_max:g}, delta {cfg.compensation.delta:g}"
        # k_max bounds the sound and the LQR designs: redesign the configured kind, never switch kinds; the
        # gains flown so far fly on until the new ones are designed
        if s.redesign and cfg.controller.gains in ("design", "lqr"):
            self._designs.submit(DesignRequest("stage1", cfg, self._generation))
            text = f"FCB: mode {s.mode}, redesigning for kmax {cfg.design.k_max:g}"
        elif s.mode != "paper":
            self._ask_region()
        return text

    def _build(self, cfg: Config, gains: GainSet, mode: str) -> None:
        """Fly ``gains`` under ``cfg`` in FCB_MODE ``mode``: a new controller, started from the command flown."""
        u = self.controller.command
        base = self.solver_faults()
        controller = build_controller(
            cfg, gains, self.plant, MODE_COMPENSATION[mode], enforce_budget=self.enforce_budget
        )
        self._fault_base, self.controller = base, controller
        if u is not None:
            self.controller.reset(u)
        self.config, self._mode = cfg, mode

    def _ask_region(self) -> None:
        """Ask for a region for the gains flown if the controller has none (once per gains and config: a design
        that found none finds none again)."""
        key = (self.gains.K.tobytes(), self.config)
        if self.controller.region is not None or key == self._region_asked:
            return
        self._region_asked = key
        self._designs.submit(DesignRequest("region", self.config, self._generation, self.gains))

    def poll_designs(self) -> str | None:
        """Adopt a finished design of the latest change; returns what to tell the ground station (None: nothing
        finished, or only a design a later change overtook)."""
        out: DesignOutcome | None = self._designs.poll()
        if out is None or out.request.generation != self._generation:
            return None
        if out.gains is None:
            return f"FCB: design failed: {out.error}"
        if out.request.kind == "region" and out.gains.region is None:
            return f"FCB: no region ({out.gains.region_refusal or 'none found'}): uncertified"
        try:
            if self._mode != "paper":  # the paper mode flies the printed gains whatever the design
                self._build(self.config, out.gains, self._mode)
        except Exception as exc:  # noqa: BLE001 - the controller flown stays as it was
            return f"FCB: design not applied: {exc}"
        self.gains = out.gains
        if out.request.kind == "region":
            return "FCB: region designed for these gains"
        self._region_asked = (out.gains.K.tobytes(), self.config)  # the design asked for its region already
        return f"FCB: gains redesigned for kmax {self.config.design.k_max:g}"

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
