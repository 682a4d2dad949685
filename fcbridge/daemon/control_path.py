"""The daemon's one control path: a tick from either tick source becomes a tracked, an engaging or a flown tick.

Not engaged (or engaged on samples older than the engagement), the integrator tracks the measured
(φ, n_z) so the hand-over is bumpless, and the held command goes on the wire; at engagement the
estimator restarts and, at the first one, the scenario clock starts; engaged, the controller ticks on
the estimate with the period actually elapsed, and its target goes on the wire and its row in the record.
An invalid estimate sends nothing: the vehicle's own target timeout takes over.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.daemon.engagement import Engagement
from fcbridge.daemon.flown_controller import FlownController
from fcbridge.daemon.hold import StaleHold
from fcbridge.daemon.outbox import Outbox
from fcbridge.daemon.phase import Event, Phase, PhaseState
from fcbridge.daemon.profiles.base import EnergyCommands, Profile
from fcbridge.daemon.stall_guard import (
    AIRSPEED_RATE_HZ,
    MIN_AIRSPEED_PARAMS,
    StallGuard,
    StallGuardSettings,
    guarded_command,
)
from fcbridge.daemon.tick_record import record_row
from fcbridge.daemon.tick_reports import TickReports
from fcbridge.daemon.tick_source import LatestSource, LockstepSource, Tick, TickSource
from fcbridge.estimate.flight_path.config import EstimatorConfig
from fcbridge.estimate.flight_path.estimator import FlightPathEstimator
from fcbridge.summary import TickRecorder

__all__ = ["ControlPath"]


class ControlPath:
    """Ticks for the core: ``session`` the shared phase, ``ids()`` the target's (system, component),
    ``duration_s`` the scenario to fly (0: until stopped)."""

    def __init__(
        self,
        flown: FlownController,
        outbox: Outbox,
        session: PhaseState,
        recorder: TickRecorder,
        *,
        ids: Callable[[], tuple[int, int]],
        report_hz: float,
        duration_s: float,
        reboot_jump_s: float,
        hold: StaleHold,
    ) -> None:
        self.flown, self.outbox, self.session, self.ids = flown, outbox, session, ids
        self.reports = TickReports(outbox, report_hz)
        self.recorder = recorder
        self.duration_s = duration_s
        self.hold = hold
        self._pending_row: tuple | None = None  # the last tick's row, built by finish_tick()
        self.estimator = FlightPathEstimator(flown.plant, EstimatorConfig())
        self._reboot_jump_s = reboot_jump_s
        self.source: TickSource = LatestSource(reboot_jump_s)
        self.profile: Profile | None = None
        self.engagement: Engagement | None = None
        self.engaged_at_s: float | None = None  # the daemon's clock at the first engagement
        # when the vehicle last became armed and in mode: (re-)engagement waits for telemetry newer than this
        self.engaged_since_s = -math.inf
        self._last_stamp: float | None = None  # the last control tick's stamp (for its dt)
        self.hold_ticks = self.invalid_estimates = self.stale_holds = self.targets_sent = self.guard_ticks = 0
        self.stall: StallGuard | None = None  # asynchronous autopilots only (see use())

    def use(self, profile: Profile, engagement: Engagement, *, lockstep: bool) -> None:
        """The profile is known: fly it, on lockstep sets or on the latest samples."""
        self.profile, self.engagement = profile, engagement
        if lockstep:
            self.source = LockstepSource(self._reboot_jump_s)
        else:
            ap, lim = self.flown.config.autopilot, self.flown.config.limits
            settings = StallGuardSettings(
                ap.stall_guard,
                ap.min_airspeed_m_s,
                ap.stall_margin_m_s,
                ap.stall_hysteresis_m_s,
                load_factor_min=max(0.0, lim.load_factor_min),
            )
            self.stall = StallGuard(settings, MIN_AIRSPEED_PARAMS.get(profile.name, ()))

    def on_link_lost(self) -> None:
        """No message within the link timeout: the engagement asks for nothing until the vehicle's next HEARTBEAT,
        and a lockstep stamp at or before the last set is a restarted simulator (its clock at 0 again), not a
        late copy."""
        if self.engagement is not None:
            self.engagement.on_link_lost()
        if isinstance(self.source, LockstepSource):
            self.source.triplets.forget()

    def roll_ceiling_deg(self) -> float:
        """Where the profile clips the roll target (the autopilot's limit or the daemon's at its start; inf: none)."""
        return math.degrees(getattr(self.profile, "roll_max_rad", math.inf))

    def counts(self) -> dict[str, int]:
        """summary.json's fault counters of the control path: ticks held, estimates refused, ticks the guard flew,
        lockstep sets that came stale."""
        src = self.source
        return {
            "hold_ticks": self.hold_ticks,
            "invalid_estimates": self.invalid_estimates,
            "stall_guard_ticks": self.guard_ticks,
            "stale_sets": src.triplets.stale_sets if isinstance(src, LockstepSource) else 0,
        }

    def stall_requests(self, target_system: int, target_component: int) -> list[Any]:
        """At link-up: VFR_HUD at the guard's rate (SET_MESSAGE_INTERVAL) and the minimum airspeed parameters."""
        if self.stall is None:
            return []
        interval = mavlink.MAVLink_command_long_message(
            target_system,
            target_component,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            0,
            mavlink.MAVLINK_MSG_ID_VFR_HUD,
            1e6 / AIRSPEED_RATE_HZ,
            0,
            0,
            0,
            0,
            0,
        )
        reads = [
            mavlink.MAVLink_param_request_read_message(target_system, target_component, p.encode(), -1)
            for p in self.stall.parameter_names
        ]
        return [interval, *reads]

    def on_parameter(self, name: str, value: float) -> None:
        if self.stall is not None:
            self.stall.on_parameter(name, value)

    def on_airspeed(self, airspeed_m_s: float, now_s: float) -> None:
        """VFR_HUD's airspeed, for the stall guard."""
        if self.stall is not None:
            self.stall.on_airspeed(airspeed_m_s, now_s)

    @property
    def engaged(self) -> bool:
        return self.engagement is not None and self.engagement.engaged

    def finish_tick(self) -> None:
        """The last control tick's record row (see DaemonCore.finish_tick)."""
        row, self._pending_row = self._pending_row, None
        if row is not None:
            self.recorder.append(record_row(*row))

    def send_target(self, tick: Tick, u: np.ndarray, dt_s: float | None = None) -> None:
        if not np.isfinite(u).all() or self.profile is None:
            return  # never put a non-finite target on the wire
        dt = dt_s or self.flown.config.scenario.dt_s
        try:
            msgs = self.profile.targets(tick.target_inputs(u, self.flown.plant.airspeed_m_s, dt, *self.ids()))
        except ValueError:
            return
        if (b := self.outbox.budget) is not None and not b.due(self.profile.safety.setpoint_timeout_s, self.outbox):
            return  # the link's budget thins the targets (fcbridge.daemon.link_budget)
        # one datagram with every frame: half the syscalls (and wake-ups) per tick of the exchange
        self.outbox.send_many(msgs, target=True)
        self.targets_sent += 1
        if self.engagement is not None:
            self.engagement.note_target_sent(self.outbox.now)

    def tick(self, tick: Tick) -> None:
        """One control tick from either source: track while not engaged, engage bumplessly, fly."""
        if self.done():
            return  # the scenario is flown: record exactly duration / dt ticks
        self.session.fire(Event.TELEMETRY)
        flying = self.session.phase is Phase.ENGAGED
        if not self.engaged or (not flying and not tick.fresh):
            self.track_measured(tick.measured_input)
            if self.engagement is None or not self.engagement.released:
                self.send_target(tick, self.flown.controller.command)  # released: nothing to interfere with
            return
        try:
            est = self.source.estimate(self.estimator, tick, restart=not flying)
        except ValueError:
            return
        if not flying:
            self._engage_now(tick)
        if not est.valid:
            self.invalid_estimates += 1
            self.outbox.status(4, "FCB: no valid estimate: no target sent", key="estimate")
            return
        dt = self.flown.config.scenario.dt_s
        per_s = self.source.per_second
        if self._last_stamp is not None and 0.5 * dt <= (tick.stamp - self._last_stamp) / per_s <= 2.0 * dt:
            dt = (tick.stamp - self._last_stamp) / per_s  # the period actually elapsed
        self._last_stamp = tick.stamp
        origin = self.source.origin if self.source.origin is not None else tick.stamp
        self._control(tick, (tick.stamp - origin) / per_s, est, dt)

    def track_measured(self, u_meas: np.ndarray) -> None:
        """Not engaged: track the measured input until the vehicle hands over (again); no integrator
        runs meanwhile, so nothing winds up during a link loss."""
        if self.session.phase is Phase.ENGAGED:
            text = self._disengaged_text()
            if text is not None:
                self.outbox.status(4, text)
            self.session.fire(Event.DISENGAGE)
        self.flown.controller.reset(u_meas)

    def _disengaged_text(self) -> str | None:
        """Why the vehicle is no longer flown (≤ 50 characters); None after a release, which DaemonCore tells."""
        eng = self.engagement
        mode = "GUIDED" if self.profile is None else self.profile.engaged_mode_name
        if eng is not None and (eng.released or (eng.armed and eng.in_mode)):
            return None  # released, or armed in the mode and not engaged: a safety refusal, which says why
        if eng is None or not eng.armed:
            return f"FCB: vehicle not armed in {mode}: holding"
        return f"FCB: vehicle left {mode}: holding"

    def _engage_now(self, tick: Tick) -> None:
        first = self.source.origin is None
        if first:
            self.source.origin = tick.stamp
            self.engaged_at_s = self.outbox.now
        self.session.fire(Event.ENGAGE)
        self._last_stamp = None
        self.flown.controller.reset(tick.measured_input)
        if self.profile is not None:
            self.profile.reset(tick.attitude.pitch_rad, tick.position.flight_path_rad)
        self.outbox.status(6, "FCB: engaged, controller running" if first else "FCB: re-engaged, resuming bumpless")

    def _control(self, tick: Tick, t: float, est: Any, dt: float) -> None:
        """One controller tick on the estimate, its target on the wire, its row in the record."""
        controller = self.flown.controller
        tk = controller.tick(est.state, est.rate, dt)
        if not tk.ok:
            self.hold_ticks += 1
        u = self._guarded(tick, tk.u)
        flown_by = None
        if u is not tk.u:  # the stall guard's command flies, not K + ΔK: recorded as a held tick, nothing certified
            self.guard_ticks += 1
            tk = dataclasses.replace(tk, u=u, certified=False, flags=None, u_held=None, k_applied=None)
            flown_by = "guard"
        self.reports.states(tk, controller.region is not None, flown_by)
        self.send_target(tick, u, dt)
        if isinstance(self.profile, EnergyCommands):
            p = tick.position
            ids = self.ids()
            self.outbox.send_each(
                self.profile.energy_commands(self.outbox.now, *ids, p.latitude_deg, p.longitude_deg, p.altitude_msl_m)
            )
        self.finish_tick()  # a row still pending (the driver did not call finish_tick) keeps its order
        pos = tick.position
        self._pending_row = (
            t,
            est.state,
            tk,
            controller.reference.copy(),
            pos.course_rad,
            pos.flight_path_rad,
            self.flown.design_number,
        )
        self.reports.values(tk, controller, tick.boot_ms)

    def _guarded(self, tick: Tick, u: np.ndarray) -> np.ndarray:
        """The command to fly: the controller's, or the stall guard's while it is tripped (the controller
        then restarts from the measurement each tick, so it resumes bumpless)."""
        g = self.stall
        if g is None:
            return u
        text = g.update(self.outbox.now)
        if text is not None:
            self.outbox.status(4 if g.tripped else 6, text)
        if not g.tripped or g.airspeed_m_s is None:
            return u
        self.flown.controller.reset(tick.measured_input)
        return guarded_command(u, tick.position.flight_path_rad, g.airspeed_m_s, g.settings)

    def tick_latest(self, now: float, stale_after_s: float) -> None:
        """One control tick at ``now`` on the daemon's clock (asynchronous telemetry)."""
        src = self.source
        if not isinstance(src, LatestSource):
            return
        tick = src.tick(now, self.engaged_since_s)
        if tick is None or self.done():
            return
        stale = src.stale(now, stale_after_s)
        if stale is None:
            self.hold.clear()
            self.tick(tick)
            return
        flying = self.session.phase is Phase.ENGAGED
        if self.engaged or flying:
            self.stale_holds += 1
            self.outbox.status(4, f"FCB: {stale} stale: holding", key="stale")
        # resume from the measurement once fresh again (bumpless, like a re-engagement)
        self.session.fire(Event.STALE)
        # the vehicle the daemon flew is held, across a link loss too (the uplink may still carry)
        if not (flying or self.hold.since is not None) or self.profile is None or self.engagement is None:
            return
        last = min(src.samples.attitude_s, src.samples.position_s)
        self.hold.step(now, last, tick.boot_ms, self.profile, self.engagement, self.ids(), self.outbox)

    def done(self) -> bool:
        """The scenario is flown: duration / dt ticks recorded, or the tick source's clock has covered the
        duration since the first engagement."""
        d = self.duration_s
        if d <= 0:
            return False
        n = round(d / self.flown.config.scenario.dt_s)
        if self.recorder.count + (self._pending_row is not None) >= n:
            return True
        return self.source.covered(d, self.outbox.now)
