"""What a control tick tells the ground station: a fallback engaged, the certificate's state when it changes, and the
NAMED_VALUE_FLOAT reports (τ, ‖ΔK‖, solve time, Kp₁₁) at the configured rate."""

from __future__ import annotations

import math

import numpy as np

from fcbridge.controller import Controller, ControlTick
from fcbridge.daemon.outbox import Outbox
from fcbridge.daemon.tick_record import certificate_state, certificate_statustext, is_fallback
from fcbridge.link.messages.housekeeping import NamedValueFloat, named_value_float_to_wire

__all__ = ["TickReports"]


class TickReports:
    """Per-tick STATUSTEXTs (on change only) and NAMED_VALUE_FLOATs (at ``report_hz``), through the outbox."""

    def __init__(self, outbox: Outbox, report_hz: float) -> None:
        self.outbox = outbox
        self.report_hz = report_hz
        self._last_source = "solver"
        self._last_cert: str | None = None  # the certificate state last told to the ground station
        self._last_report = -math.inf

    def states(self, tk: ControlTick, has_region: bool, flown_by: str | None = None) -> None:
        """A fallback newly engaged, the certificate's state when it changed; ``flown_by``: who flies instead of
        K + ΔK this tick (the stall guard: "guard"), which is then the state."""
        if tk.source != self._last_source and is_fallback(tk.source):
            self.outbox.status(4, f"FCB: fallback engaged ({tk.source}, {tk.status})"[:50], key="fallback")
        self._last_source = tk.source
        cert = flown_by or certificate_state(tk, has_region)
        if cert != self._last_cert:
            self._last_cert = cert
            # the kinematic model's certificate; what is flown is always K + ΔK, certified or not
            self.outbox.status(*certificate_statustext(cert), key="certificate")

    def values(self, tk: ControlTick, controller: Controller, boot_ms: int) -> None:
        """τ, ‖ΔK‖, the solve time, the whole stage-2 step's time and Kp₁₁ as NAMED_VALUE_FLOAT, when a report is due."""
        now = self.outbox.now
        if now - self._last_report < 1.0 / self.report_hz:
            return
        self._last_report = now
        for nm, val in (
            ("TAU", tk.tau),
            ("DK_NORM", float(np.linalg.norm(tk.delta_k))),
            ("SOLVE_MS", 1e3 * tk.solve_time_s),
            ("STAGE2_MS", 1e3 * tk.stage2_time_s),  # objective, solve and verification: the online step's cost
            ("KP11", float(controller.gains.K[0, 0])),
        ):
            if math.isfinite(val):
                self.outbox.send(named_value_float_to_wire(NamedValueFloat(boot_ms, nm, float(val))))
