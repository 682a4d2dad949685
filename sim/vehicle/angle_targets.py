"""Angle targets as ArduPlane and PX4 fly them: angles from q in the guided mode, else the autopilot navigates."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from fcbridge.link.drops import DropReason, WireValueError
from fcbridge.link.framing import MAVLinkMessage
from sim.plants.aircraft import AircraftState, AttitudeCommand
from sim.vehicle.energy import EnergyModel, stall_load_factor_max
from sim.vehicle.guided import AngleTarget
from sim.vehicle.links import Link
from sim.vehicle.pitch_loop import load_factor_for_pitch, loiter_bank_rad
from sim.vehicle.targeting import Failsafe, TargetContext

__all__ = ["AngleLimitParams", "AngleTargetBehaviour"]


@dataclass(frozen=True, slots=True)
class AngleLimitParams:
    """The names of one autopilot's parameters the angle behaviour reads.

    pitch_max / pitch_min: pitch target clip (deg). pitch_tc: the first-order pitch attitude loop's time
    constant (s), where the personality flies one (``AngleTargetBehaviour.pitch_load_factor``).
    loiter_radius: the radius (m) whose coordinated bank the navigating modes circle at.
    min_airspeed: the minimum airspeed (m/s); the stall is 0.8 of it (sim.vehicle.energy).
    """

    pitch_max: str
    pitch_min: str
    pitch_tc: str
    loiter_radius: str
    min_airspeed: str


class AngleTargetBehaviour:
    """The targets of an angle personality: stored in its guided mode only, flown through the pitch loop.

    Navigation is simplified to two behaviours: circling at the loiter bank (``loiter_modes``, and the guided
    mode once its targets are older than the forced timeout) or wings level at
    pitch 0. The pitch becomes n_z through the pitch loop (``pitch_load_factor``), clipped to NZ_LIM_MIN / NZ_LIM_MAX; roll is the
    plant's to follow. Subclasses read the wire (``read``), say how long a target holds (``forced_timeout_s``)
    and add the autopilot's own refusals and failsafes.
    """

    names: AngleLimitParams
    loiter_modes: frozenset[enum.IntEnum] = frozenset()

    def __init__(self, ctx: TargetContext, guided_mode: enum.IntEnum) -> None:
        self._c = ctx
        self._guided_mode = guided_mode
        self._energy = EnergyModel(ctx.cruise_m_s, ctx.cruise_m_s)
        self._mode: enum.IntEnum | None = None
        self.height_target_m = 0.0  # TECS's height demand: where the guided mode was entered

    def energy_on(self) -> bool:
        """SIM_ENERGY: the airspeed follows thrust, drag and the climb, and the wing stalls (else V is held)."""
        return self._c.params.value("SIM_ENERGY") != 0

    def throttle(self, boot_s: float) -> float:
        """The throttle the autopilot sets now (0..1); the subclass's rule (ArduPlane TECS, PX4 thrust)."""
        raise NotImplementedError

    def advance(self, dt_s: float, boot_s: float) -> None:
        """One physics step of the energy model (airspeed reported in VFR_HUD, throttle as set)."""
        c = self._c
        s = c.aircraft.state()
        self.track_mode()
        if not (self.energy_on() and c.commands.armed):
            return
        throttle = self.throttle(boot_s)
        self._energy.step(s.flight_path_rad, throttle, dt_s)
        c.telemetry.throttle = throttle
        c.telemetry.airspeed_m_s = self._energy.airspeed_m_s

    def on_command(self, msg: MAVLinkMessage) -> int | None:
        return None

    def track_mode(self) -> None:
        """A new mode: TECS's height demand is where it was entered (ModeGuided::_enter: the current location)."""
        c = self._c
        if c.commands.mode is not self._mode:
            self._mode = c.commands.mode
            self.height_target_m = -c.aircraft.state().down_m

    def energy_height_error_m(self) -> float:
        return self.height_target_m + self._c.aircraft.state().down_m

    # ---------------------------------------------------------------- what subclasses give

    def read(self, msg: MAVLinkMessage) -> AngleTarget:
        """The target as this autopilot reads SET_ATTITUDE_TARGET; raises WireValueError."""
        raise NotImplementedError

    def forced_timeout_s(self) -> float:
        """How long an angle target is flown after it arrived."""
        raise NotImplementedError

    def in_air(self, armed: bool) -> bool:
        """In the air while armed (EXTENDED_SYS_STATE); the scenario flies from arming."""
        return armed

    def flying(self, armed: bool) -> bool:
        """HEARTBEAT's ACTIVE while armed (PX4's: armed is active), STANDBY otherwise."""
        return armed

    def note_setpoint(self, boot_s: float) -> None:
        """A valid setpoint arrived (in any mode): PX4 counts it as its offboard signal."""

    def mode_refusal(self, mode: enum.IntEnum, boot_s: float) -> str | None:
        return None

    def failsafe(self, boot_s: float) -> Failsafe | None:
        return None

    def rudder(self, boot_s: float) -> float:
        return 0.0

    def rudder_roll_rad(self, boot_s: float) -> float:
        """The bank the rudder's sideslip adds to the commanded one (0: the rudder is left to coordination)."""
        return 0.0

    # ---------------------------------------------------------------- the command flown

    def pitch_load_factor(self, pitch_target_rad: float, s: AircraftState, roll_rad: float) -> float:
        """n_z that flies the pitch target: a first-order loop with the pitch_tc parameter (PX4's FW_P_TC)."""
        tau = self._c.params.value(self.names.pitch_tc)
        return load_factor_for_pitch(pitch_target_rad, s.pitch_rad, s.flight_path_rad, roll_rad, s.airspeed_m_s, tau)

    def guided_angles(self, boot_s: float) -> tuple[float, float]:
        """(roll, pitch) targets in the guided mode: the fresh ones, else loiter bank / pitch 0."""
        angles, timeout = self._c.guided.angles, self.forced_timeout_s()
        roll = angles.current("roll", boot_s, timeout)
        pitch = angles.current("pitch", boot_s, timeout)
        return (self._loiter_bank() if roll is None else roll), (0.0 if pitch is None else pitch)

    def _loiter_bank(self) -> float:
        return loiter_bank_rad(self._c.cruise_m_s, self._c.params.value(self.names.loiter_radius))

    def command(self, boot_s: float) -> AttitudeCommand:
        c, n = self._c, self.names
        p, s = c.params, c.aircraft.state()
        armed, mode = c.commands.armed, c.commands.mode
        roll_limit = math.radians(p.value("ROLL_LIMIT_DEG"))
        roll_t, pitch_t = 0.0, 0.0
        if armed and mode is self._guided_mode:
            roll_t, pitch_t = self.guided_angles(boot_s)
        elif armed and mode in self.loiter_modes:
            roll_t = self._loiter_bank()
        roll_c = min(roll_limit, max(-roll_limit, roll_t))
        pitch_c = min(math.radians(p.value(n.pitch_max)), max(math.radians(p.value(n.pitch_min)), pitch_t))
        nz = self.pitch_load_factor(pitch_c, s, roll_c)
        nz = min(p.value("NZ_LIM_MAX"), max(p.value("NZ_LIM_MIN"), nz))
        if self.energy_on():  # the wing gives no more than (V / V_stall)²: below the stall the nose drops
            nz = min(nz, stall_load_factor_max(self._energy.airspeed_m_s, p.value(n.min_airspeed)))
        # a forced rudder's sideslip rolls the aircraft past the commanded bank (beyond the limit: it is physics)
        roll = roll_c + self.rudder_roll_rad(boot_s)
        return AttitudeCommand(roll_rad=roll, load_factor=nz, airspeed_m_s=c.cruise_m_s)

    # ---------------------------------------------------------------- timeouts and targets

    def expire(self, boot_s: float) -> None:
        """Stale forced angles are dropped silently (the autopilot navigates again); counted only."""
        c = self._c
        if not c.commands.engaged:
            return
        c.counts.target_timeouts += len(c.guided.angles.expire(boot_s, self.forced_timeout_s()))

    def on_target(self, link: Link, msg: MAVLinkMessage, boot_s: float) -> None:
        """Stored only in the guided mode, dropped silently otherwise (ArduPlane stores it armed or not)."""
        c = self._c
        c.counts.targets_received += 1
        try:
            tgt = self.read(msg)
        except WireValueError:
            c.codecs[link].count_drop(DropReason.INVALID_VALUE)
            c.counts.targets_invalid += 1
            return
        self.note_setpoint(boot_s)
        if c.commands.mode is not self._guided_mode:
            c.counts.targets_ignored += 1
            return
        c.guided.angles.accept(tgt, boot_s)
        self.accepted(tgt, boot_s)
        c.counts.targets_accepted += 1

    def accepted(self, tgt: AngleTarget, boot_s: float) -> None:
        """A target was stored: its thrust, if any, is the throttle reported."""
        if tgt.thrust is not None:
            self._c.telemetry.throttle = tgt.thrust
