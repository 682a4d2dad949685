"""The daemon's ground-station parameters: the FCB_* table, PARAM_* handling, and gain certification on change.

`_param_defs`, `_apply_params` and `_rebuild_controller` are today's daemon.py functions moved here with
their logic unchanged (fixes to them port one to one); `GcsParams` owns what they touch: the config, the
gains, the controller flown and the parameter table. It sends through the callables it is given, so it
never sees a socket or a clock.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from fcbridge.config import Config, ConfigError
from fcbridge.controller import Controller, build_controller
from fcbridge.gains import GainSet, _gainset, plant_from_config, resolve_gains
from fcbridge.link.params import ParamDef, ParamTable, ParamType
from fcbridge.validation import GAIN_ENTRY, MODE_INDEX, RATE_HZ, bound_of

__all__ = ["MODE_COMPENSATION", "MODE_INDEX_OF", "MODE_NAMES", "PARAM_REQUESTS", "GcsParams"]

_log = logging.getLogger(__name__)

MODE_NAMES = {0: "sound", 1: "fixed_k", 2: "paper", 3: "paper_dk"}
# FCB_MODE ⇄ config: the compensation each mode flies, and the mode a configured compensation starts in
MODE_COMPENSATION = {"sound": "online", "fixed_k": "off", "paper": "off", "paper_dk": "paper_fixed"}
MODE_INDEX_OF = {"online": 0, "off": 1, "paper_fixed": 3}

PARAM_REQUESTS = ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET")


class _BudgetOption(Protocol):
    @property
    def enforce_solve_budget(self) -> bool: ...


def _mode_index(config: Config) -> int:
    """FCB_MODE for the configured compensation, so the first parameter change keeps the configured mode."""
    try:
        return MODE_INDEX_OF[config.controller.compensation]
    except KeyError:
        # a compensation FCB_MODE cannot express must not silently become mode 0 (online ΔK)
        raise ConfigError(
            f"controller.compensation = {config.controller.compensation!r} has no FCB_MODE value "
            f"(known: {', '.join(MODE_INDEX_OF)})"
        ) from None


def _param_defs(config: Config, gains: GainSet) -> list[ParamDef]:
    """The FCB_* table; every range is a validation bound shared with the config (see fcbridge.validation)."""
    K = gains.K
    lim, comp = config.limits, config.compensation
    k_lo, k_hi = GAIN_ENTRY.closed()
    if not np.all(np.abs(K) <= k_hi):
        # gains not designed under design.k_max (paper, decoupled, file) can exceed the table's range
        raise ConfigError(
            f"controller.gains = {config.controller.gains!r} gives K with an entry of "
            f"{float(np.max(np.abs(K))):.4g}, not {GAIN_ENTRY.describe()} (the FCB_KP*/FCB_KI* range)"
        )

    def bounded(name: str, key: str, default: float, doc: str) -> ParamDef:
        b = bound_of(key)
        return ParamDef(name, ParamType.REAL32, default, *b.closed(), doc, b.unit)

    defs = []
    for kind, off in (("P", 0), ("I", 2)):
        for i in range(2):
            for j in range(2):
                defs.append(
                    ParamDef(
                        f"FCB_K{kind}{i + 1}{j + 1}",
                        ParamType.REAL32,
                        float(np.float32(K[i, off + j])),
                        k_lo,
                        k_hi,
                        f"K{kind.lower()}[{i},{j}] (rows φ, n_z; columns χ, γ)",
                    )
                )
    defs += [
        ParamDef(
            "FCB_MODE",
            ParamType.INT32,
            _mode_index(config),
            *MODE_INDEX.closed(),
            "0 sound (K + online ΔK), 1 fixed K, 2 paper's printed K, 3 K + paper's fixed ΔK",
        ),
        bounded("FCB_KMAX", "design.k_max", config.design.k_max, "stage-1 gain bound"),
        bounded("FCB_DELTA", "compensation.delta", comp.delta, "stage-2 box |ΔK_ij| ≤ δ"),
        bounded("FCB_RHO", "compensation.rho", comp.rho, "stage-2 regulariser"),
        ParamDef(
            "FCB_RATE_HZ",
            ParamType.REAL32,
            1.0 / config.scenario.dt_s,
            *RATE_HZ.closed(),
            "nominal control rate",
            RATE_HZ.unit,
        ),
        bounded("FCB_ROLL_MAX", "limits.roll_max_deg", lim.roll_max_deg, "roll target limit"),
        bounded("FCB_NZ_MIN", "limits.load_factor_min", lim.load_factor_min, "load-factor target minimum"),
        bounded("FCB_NZ_MAX", "limits.load_factor_max", lim.load_factor_max, "load-factor target maximum"),
    ]
    return defs


class GcsParams:
    """The controller the daemon flies and the FCB_* parameters a ground station changes it with.

    ``status(severity, text, key)`` sends a (rate-limited) STATUSTEXT, ``send(msg)`` one message; both
    belong to the daemon core. ``controller`` and ``gains`` are replaced when a change is applied.
    """

    def __init__(
        self, config: Config, options: _BudgetOption, *, status: Callable[..., None], send: Callable[[Any], None]
    ) -> None:
        self.config, self.options = config, options
        self._status, self._send = status, send
        self.plant = plant_from_config(config)
        self.gains = resolve_gains(config)
        self.controller: Controller = build_controller(
            config, self.gains, self.plant, enforce_budget=options.enforce_solve_budget
        )
        self._fault_base = {
            "solver_fallbacks": 0,
            "solver_exceptions": 0,
            "deadline_overruns": 0,
            "verification_rejects": 0,
        }
        # gain changes are certified as a whole matrix in _apply_params (a per-value validator cannot)
        self.params = ParamTable(_param_defs(config, self.gains))

    def handle(self, msg: Any, name: str) -> None:
        """PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET addressed to component 191 (or broadcast)."""
        if name == "PARAM_REQUEST_LIST":
            res = self.params.request_list()
        elif name == "PARAM_REQUEST_READ":
            res = self.params.request_read(msg.param_id, int(msg.param_index))
        else:
            res = self.params.set(msg.param_id, float(msg.param_value))
        for m in res.messages:
            self._send(m)
        for rj in res.rejected:
            self._status(4, f"FCB: {rj.name} rejected: {rj.reason}", key="param_rejected")
        if res.changed:
            self._apply_params({c.name for c in res.changed})

    def _gain_matrix(self, values) -> np.ndarray:
        return np.array(
            [[values[f"FCB_KP{i}{j}"] for j in (1, 2)] + [values[f"FCB_KI{i}{j}"] for j in (1, 2)] for i in (1, 2)],
            dtype=float,
        )

    def _apply_params(self, changed_names: set[str]) -> None:
        v = self.params.values()
        if changed_names & {n for n in v if n.startswith("FCB_K") and n != "FCB_KMAX"}:
            K = self._gain_matrix(v)
            k_norm = float(np.linalg.norm(K, 2))
            reason = None
            if k_norm > v["FCB_KMAX"] * (1 + 1e-6):
                # outside the envelope stage 1 designs in: ‖K‖₂ ≤ k_max bounds |u̇| for the expected errors
                reason = f"|K|={k_norm:.2f} > FCB_KMAX {v['FCB_KMAX']:g}"
            else:
                try:
                    gs = _gainset(K, None, self.plant, "ground station")
                    if not gs.certificate_ok:
                        reason = "K not certified stable at trim"
                except Exception as exc:  # noqa: BLE001 - any failure means: keep the certified gains
                    reason = f"K not certified ({type(exc).__name__})"
            if reason is not None:
                self._status(4, f"FCB: gain rejected: {reason}", key="gain_rejected")
                names = sorted(n for n in changed_names if n.startswith(("FCB_KP", "FCB_KI")))
                for i in (1, 2):
                    for j in (1, 2):
                        self.params.set(f"FCB_KP{i}{j}".encode(), float(self.gains.K[i - 1, j - 1]))
                        self.params.set(f"FCB_KI{i}{j}".encode(), float(self.gains.K[i - 1, 2 + j - 1]))
                for n in names:  # tell the ground station what is actually stored
                    self._send(self.params.param_value_message(n))
                return
            self.gains = gs
            self.controller.set_gains(gs)
            self._rebuild_controller()
            self._status(6, "FCB: new gains applied, no region: uncertified")
        if changed_names & {"FCB_MODE", "FCB_DELTA", "FCB_RHO", "FCB_ROLL_MAX", "FCB_NZ_MIN", "FCB_NZ_MAX", "FCB_KMAX"}:
            self._rebuild_controller(redesign="FCB_KMAX" in changed_names)

    def _rebuild_controller(self, redesign: bool = False) -> None:
        v = self.params.values()
        cfg = self.config

        def pick(name: str, current: float) -> float:
            # the table stores float32: a parameter nobody moved keeps the config's exact value, and a moved
            # one reads as the shortest decimal of its float32 (0.01, not 0.0099999998 below the 0.01 bound)
            stored = np.float32(v[name])
            return current if stored == np.float32(current) else float(str(stored))

        mode = MODE_NAMES.get(int(v["FCB_MODE"]), "sound")
        try:
            # replace on the existing sections: every field without a parameter is kept as configured
            cfg = cfg.replace(
                limits=dataclasses.replace(
                    cfg.limits,
                    roll_max_deg=pick("FCB_ROLL_MAX", cfg.limits.roll_max_deg),
                    load_factor_min=pick("FCB_NZ_MIN", cfg.limits.load_factor_min),
                    load_factor_max=pick("FCB_NZ_MAX", cfg.limits.load_factor_max),
                ),
                compensation=dataclasses.replace(
                    cfg.compensation,
                    delta=pick("FCB_DELTA", cfg.compensation.delta),
                    rho=pick("FCB_RHO", cfg.compensation.rho),
                ),
                design=dataclasses.replace(cfg.design, k_max=pick("FCB_KMAX", cfg.design.k_max)),
            )
            # k_max bounds the sound and the LQR designs: redesign the configured kind, never switch kinds
            if redesign and cfg.controller.gains in ("design", "lqr"):
                self.gains = resolve_gains(cfg, cfg.controller.gains)
            gains = resolve_gains(cfg, "paper") if mode == "paper" else self.gains
            u = self.controller.command
            self._fault_base = self._solver_faults()
            self.controller = build_controller(
                cfg, gains, self.plant, MODE_COMPENSATION[mode], enforce_budget=self.options.enforce_solve_budget
            )
            if u is not None:
                self.controller.reset(u)
            self.config = cfg
            self._status(6, f"FCB: controller mode {mode}, kmax {cfg.design.k_max:g}, delta {cfg.compensation.delta:g}")
        except Exception as exc:  # noqa: BLE001 - keep flying the last certified controller
            self._status(4, f"FCB: parameter change not applied: {exc}"[:50])

    def _solver_faults(self) -> dict[str, int]:
        pol = self.controller.policy
        base = dict(self._fault_base)
        if pol is not None:
            base["solver_fallbacks"] += pol.fallbacks
            base["solver_exceptions"] += pol.exceptions
            base["deadline_overruns"] += pol.overruns
            base["verification_rejects"] += pol.rejected
        return base

    def solver_faults(self) -> dict[str, int]:
        """Stage-2 fault counters summed over every controller flown in this session."""
        return self._solver_faults()
