"""The daemon's ground-station parameters: the FCB_* table, PARAM_* handling, and the checks a gain change passes.

`GcsParams` owns the parameter table only. It changes the controller flown through the narrow
`ControllerHost` interface (try a gain matrix, apply a `ControlSettings`) and sends through the daemon
core's `Outbox` (whose ``now`` it reads), so it never sees a socket, a clock or the plant.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.config import Config, ConfigError
from fcbridge.daemon.outbox import Outbox
from fcbridge.gains import GainSet
from fcbridge.link.constants import COMPANION_COMPONENT_ID
from fcbridge.link.messages.ftp import ftp_reply_to_wire
from fcbridge.link.messages.housekeeping import command_ack_to_wire
from fcbridge.link.params import ParamChange, ParamDef, ParamTable, ParamType
from fcbridge.validation import GAIN_ENTRY, MODE_INDEX, RATE_HZ, bound_of

__all__ = [
    "MODE_COMPENSATION",
    "MODE_INDEX_OF",
    "MODE_NAMES",
    "GCS_REQUESTS",
    "ControlSettings",
    "ControllerHost",
    "GcsParams",
]

_log = logging.getLogger(__name__)

MODE_NAMES = {0: "sound", 1: "fixed_k", 2: "paper", 3: "paper_dk"}
# FCB_MODE ⇄ config: the compensation each mode flies, and the mode a configured compensation starts in
MODE_COMPENSATION = {"sound": "online", "fixed_k": "off", "paper": "off", "paper_dk": "paper_fixed"}
MODE_INDEX_OF = {"online": 0, "off": 1, "paper_fixed": 3}

PARAM_REQUESTS = ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET")
GCS_REQUESTS = (*PARAM_REQUESTS, "COMMAND_LONG", "COMMAND_INT", "FILE_TRANSFER_PROTOCOL")  # what handle_request answers


@dataclass(frozen=True, slots=True)
class ControlSettings:
    """What the FCB_* parameters set, as the table stores them (float32 values); ``mode`` a MODE_NAMES value,
    ``redesign``: FCB_KMAX changed, so the configured stage-1 design is run again."""

    mode: str
    roll_max_deg: float
    load_factor_min: float
    load_factor_max: float
    delta: float
    rho: float
    k_max: float
    redesign: bool = False


class ControllerHost(Protocol):
    """The controller flown, as the parameter table sees it."""

    @property
    def gain_matrix(self) -> np.ndarray: ...

    def try_gains(self, K: np.ndarray) -> str | None: ...

    def apply(self, settings: ControlSettings) -> str: ...

    def poll_designs(self) -> str | None: ...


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
            "control rate flown (read-only: scenario.dt_s at start)",
            RATE_HZ.unit,
        ),
        bounded("FCB_ROLL_MAX", "limits.roll_max_deg", lim.roll_max_deg, "roll target limit"),
        bounded("FCB_NZ_MIN", "limits.load_factor_min", lim.load_factor_min, "load-factor target minimum"),
        bounded("FCB_NZ_MAX", "limits.load_factor_max", lim.load_factor_max, "load-factor target maximum"),
    ]
    return defs


def _read_only(stored: float, values: Mapping[str, float]) -> str | None:
    """The validator of FCB_RATE_HZ: any value but the one held is refused (short: it follows the name in a
    50-character STATUSTEXT)."""
    return None if stored == values["FCB_RATE_HZ"] else "read-only: set by dt_s"


class GcsParams:
    """The FCB_* parameters a ground station changes the controller flown with.

    ``host`` is that controller; ``outbox`` the daemon core's: its ``status(severity, text, key)`` sends a
    (rate-limited) STATUSTEXT, ``send(msg)`` one message, and ``now`` is the time a request is handled (s).

    A PARAM_REQUEST_LIST is answered with every value, at most once per LIST_INTERVAL_S: one within that time of
    the last answered one is dropped and counted (``list_repeats``). The values just sent reach every ground station
    on the link (PARAM_VALUE has no target), and a request sixteen times as many values answer must not let a
    ground station that repeats it (or a hostile one) fill the link the targets share.
    """

    LIST_INTERVAL_S = 0.25

    def __init__(
        self,
        config: Config,
        gains: GainSet,
        host: ControllerHost,
        outbox: Outbox,
    ) -> None:
        self.host = host
        self._outbox = outbox
        self._status, self._send = outbox.status, outbox.send
        self._last_list_s = -math.inf
        self.list_repeats = 0
        # gain changes are certified as a whole matrix in _apply_params (a per-value validator cannot)
        # FCB_MODE from MAVProxy comes by C cast even on a PX4, from MAVSDK bytewise (fcbridge.link.params)
        # FCB_RATE_HZ reports the control rate flown; the rate is fixed at start (the region's sampled-data check
        # and the discretisation are designed for it), so a table that stored a new value would show a rate not flown
        self.params = ParamTable(
            _param_defs(config, gains), validators={"FCB_RATE_HZ": _read_only}, either_int32_encoding=True
        )
        # where the profile clips the roll target (deg; the daemon core points this at its control path)
        self.roll_ceiling_deg: Callable[[], float] = lambda: math.inf

    def follow_roll_ceiling(self) -> None:
        """The profile clips the roll target at ``roll_ceiling_deg()`` (the autopilot's own limit, or the daemon's
        at its start): FCB_ROLL_MAX never stays above it, so the controller's saturation, its region and every
        certified flag are those of the roll flown. A lower ceiling lowers FCB_ROLL_MAX (the ground stations are
        told, the region is designed anew); a PARAM_SET above it is refused (_apply_params)."""
        ceiling = self.roll_ceiling_deg()
        if not math.isfinite(ceiling) or self.params.value("FCB_ROLL_MAX") <= ceiling * (1 + 1e-6):
            return
        # below the table's range: its minimum, the nearest the controller can come (no region is found there)
        res = self.params.set(b"FCB_ROLL_MAX", max(ceiling, self.params.definition("FCB_ROLL_MAX").min_value))
        for m in res.messages:
            self._send(m)
        if self.params.value("FCB_ROLL_MAX") > ceiling * (1 + 1e-6):
            self._status(4, f"FCB: roll clipped at {ceiling:.4g} deg: below FCB_ROLL_MAX"[:50])
        else:
            self._status(5, f"FCB: FCB_ROLL_MAX {ceiling:.4g}: the autopilot clips there"[:50])
        if res.changed:
            self._apply_params({"FCB_ROLL_MAX"})

    def handle_request(self, msg: Any, name: str, src_sys: int, src_comp: int) -> None:
        """A request to component 191: the parameter protocol (or broadcast), COMMAND_LONG and COMMAND_INT, which
        it answers UNSUPPORTED (it takes no commands; unanswered, a ground station retries and times out), and
        MAVFTP, refused at once (it serves no files; a broadcast is the vehicle's to answer)."""
        if name == "FILE_TRANSFER_PROTOCOL":
            reply = ftp_reply_to_wire(msg) if msg.target_component == COMPANION_COMPONENT_ID else None
            if reply is not None:
                self._send(reply)
            return
        if name in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.target_component == COMPANION_COMPONENT_ID:
                ack = command_ack_to_wire(
                    msg.command, mavlink.MAV_RESULT_UNSUPPORTED, target_system=src_sys, target_component=src_comp
                )
                self._send(ack)
            return
        if getattr(msg, "target_component", COMPANION_COMPONENT_ID) in (COMPANION_COMPONENT_ID, 0):
            self.handle(msg, name)

    def handle(self, msg: Any, name: str) -> None:
        """PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET addressed to component 191 (or broadcast)."""
        if name == "PARAM_REQUEST_LIST":
            now = self._outbox.now
            if now - self._last_list_s < self.LIST_INTERVAL_S:
                self.list_repeats += 1
                return
            self._last_list_s = now
            res = self.params.request_list()
        elif name == "PARAM_REQUEST_READ":
            res = self.params.request_read(msg.param_id, int(msg.param_index))
        else:
            res = self.params.set_from_wire(msg.param_id, float(msg.param_value))
        for m in res.messages:
            self._send(m)
        for rj in res.rejected:
            self._status(4, f"FCB: {rj.name} rejected: {rj.reason}", key="param_rejected")
        if res.changed:
            self._apply_params(self._within_roll_ceiling(res.changed))

    def _within_roll_ceiling(self, changed: tuple[ParamChange, ...]) -> set[str]:
        """The changed names, without an FCB_ROLL_MAX above the roll ceiling: that one is put back (a wider limit
        than the roll flown would certify a saturation that is not flown) and the ground station told so."""
        names = {c.name for c in changed}
        ceiling = self.roll_ceiling_deg()
        roll = next((c for c in changed if c.name == "FCB_ROLL_MAX"), None)
        if roll is None or roll.new_value <= ceiling * (1 + 1e-6):
            return names
        self.params.set(b"FCB_ROLL_MAX", roll.old_value)
        self._send(self.params.param_value_message("FCB_ROLL_MAX"))
        self._status(4, f"FCB: FCB_ROLL_MAX rejected: roll clipped at {ceiling:.4g}"[:50], key="roll")
        return names - {"FCB_ROLL_MAX"}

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
            if k_norm > v["FCB_KMAX"] * (1 + 1e-6):
                # outside the envelope stage 1 designs in: ‖K‖₂ ≤ k_max bounds |u̇| for the expected errors
                reason: str | None = f"|K|={k_norm:.2f} > FCB_KMAX {v['FCB_KMAX']:g}"
            else:
                reason = self.host.try_gains(K)
            if reason is not None:
                self._reject_gains(reason, changed_names)
                return
            self._status(6, "FCB: new gains applied: designing a region")
            self._rebuild()
        if changed_names & {"FCB_MODE", "FCB_DELTA", "FCB_RHO", "FCB_ROLL_MAX", "FCB_NZ_MIN", "FCB_NZ_MAX", "FCB_KMAX"}:
            self._rebuild(redesign="FCB_KMAX" in changed_names)

    def _reject_gains(self, reason: str, changed_names: set[str]) -> None:
        """Put the gains flown back in the table and tell the ground station what is actually stored."""
        self._status(4, f"FCB: gain rejected: {reason}", key="gain_rejected")
        K = self.host.gain_matrix
        for i in (1, 2):
            for j in (1, 2):
                self.params.set(f"FCB_KP{i}{j}".encode(), float(K[i - 1, j - 1]))
                self.params.set(f"FCB_KI{i}{j}".encode(), float(K[i - 1, 2 + j - 1]))
        for n in sorted(n for n in changed_names if n.startswith(("FCB_KP", "FCB_KI"))):
            self._send(self.params.param_value_message(n))

    def settings(self, redesign: bool = False) -> ControlSettings:
        """The table's values as a ControlSettings."""
        v = self.params.values()
        return ControlSettings(
            mode=MODE_NAMES.get(int(v["FCB_MODE"]), "sound"),
            roll_max_deg=v["FCB_ROLL_MAX"],
            load_factor_min=v["FCB_NZ_MIN"],
            load_factor_max=v["FCB_NZ_MAX"],
            delta=v["FCB_DELTA"],
            rho=v["FCB_RHO"],
            k_max=v["FCB_KMAX"],
            redesign=redesign,
        )

    def poll_designs(self) -> None:
        """Periodic: adopt a design a change asked for once it is done, and say so."""
        done = self.host.poll_designs()
        if done is not None:
            self._status(6, done)

    def _rebuild(self, redesign: bool = False) -> None:
        try:
            self._status(6, self.host.apply(self.settings(redesign)))
        except Exception as exc:  # noqa: BLE001 - keep flying the last certified controller
            self._status(4, f"FCB: parameter change not applied: {exc}"[:50])
            return
        self.poll_designs()  # a design run in line is adopted with its change
