"""The vehicle's own telemetry messages by id: which Telemetry builder answers each, with the vehicle's state."""

from __future__ import annotations

from collections.abc import Mapping

from fcbridge.link.constants import mavlink
from fcbridge.link.framing import MavCodec, MAVLinkMessage
from sim.vehicle.commands import CommandHandler
from sim.vehicle.counters import VehicleCounters
from sim.vehicle.guided import GuidedTargets
from sim.vehicle.links import Link
from sim.vehicle.targeting import TargetBehaviour
from sim.vehicle.telemetry import Telemetry

__all__ = ["VehicleMessages", "boot_ms"]

_MSG = mavlink


def boot_ms(boot_s: float) -> int:
    """time_boot_ms of the vehicle time boot_s: the nearest millisecond."""
    return int(round(boot_s * 1000.0))


class VehicleMessages:
    """Builds a telemetry message by id as it goes out on a link now (streams and MAV_CMD_REQUEST_MESSAGE).

    The mode, arming and counters come from the vehicle's collaborators at the moment of the call; before
    arming every builder reports the aircraft parked.
    """

    def __init__(
        self,
        *,
        echo_attitude_target: bool,
        telemetry: Telemetry,
        commands: CommandHandler,
        targets: TargetBehaviour,
        guided: GuidedTargets,
        codecs: Mapping[Link, MavCodec],
        counts: VehicleCounters,
    ) -> None:
        self._echo = echo_attitude_target
        self._telemetry = telemetry
        self._commands = commands
        self._targets = targets
        self._guided = guided
        self._codecs = codecs
        self._n = counts

    def message(self, link: Link, msg_id: int, boot_s: float) -> MAVLinkMessage | None:
        """The telemetry message msg_id as it goes out on link at boot_s (None if there is none to send)."""
        tm, ms, cmds = self._telemetry, boot_ms(boot_s), self._commands
        tm.parked = not cmds.armed
        if msg_id == _MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            msg = tm.position(ms)
            if link is Link.COMPANION:
                tm.note_reported_position(msg)
            return msg
        if msg_id == _MSG.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            return self._attitude_target(boot_s)
        if msg_id == _MSG.MAVLINK_MSG_ID_SYS_STATUS:
            return tm.sys_status(
                cmds.mode, cmds.armed, {lk: c.counters() for lk, c in self._codecs.items()}, self._n, boot_s
            )
        if msg_id == _MSG.MAVLINK_MSG_ID_HEARTBEAT:
            return tm.heartbeat(cmds.mode, cmds.armed, self._targets.flying(cmds.armed))
        if msg_id == _MSG.MAVLINK_MSG_ID_SYSTEM_TIME:
            return tm.system_time(ms)
        if msg_id == _MSG.MAVLINK_MSG_ID_ATTITUDE:
            return tm.attitude(ms)
        if msg_id == _MSG.MAVLINK_MSG_ID_SCALED_IMU:
            return tm.imu(ms)
        if msg_id == _MSG.MAVLINK_MSG_ID_VFR_HUD:
            return tm.hud(cmds.armed)
        if msg_id == _MSG.MAVLINK_MSG_ID_HOME_POSITION:
            return tm.home(boot_s)
        if msg_id == _MSG.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return tm.autopilot_version()
        return self._extra_message(msg_id, ms, boot_s)

    def _extra_message(self, msg_id: int, ms: int, boot_s: float) -> MAVLinkMessage | None:
        """The messages beyond the lockstep protocol's: the other IMU forms and what ground stations ask for."""
        tm = self._telemetry
        if msg_id == _MSG.MAVLINK_MSG_ID_RAW_IMU:
            return tm.raw_imu(boot_s)
        if msg_id == _MSG.MAVLINK_MSG_ID_HIGHRES_IMU:
            return tm.highres_imu(boot_s)
        if msg_id == _MSG.MAVLINK_MSG_ID_GPS_RAW_INT:
            return tm.gps_raw_int(boot_s)
        if msg_id == _MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return tm.local_position(ms)
        if msg_id == _MSG.MAVLINK_MSG_ID_BATTERY_STATUS:
            return tm.battery_status(boot_s)
        if msg_id == _MSG.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return tm.extended_sys_state(self._targets.in_air(self._commands.armed))
        if msg_id == _MSG.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
            return self._servo_output_raw(boot_s)
        return None

    def _servo_output_raw(self, boot_s: float) -> MAVLinkMessage:
        """SERVO_OUTPUT_RAW in ArduPlane's default channel order: aileron, elevator, throttle, rudder (µs).

        Trim 1500 µs and ±500 µs full for the surfaces (only the rudder is modelled, the others sit at trim);
        the throttle 1000–2000 µs, 1000 while disarmed.
        """
        armed = self._commands.armed
        rudder = self._targets.rudder(boot_s) if armed else 0.0
        throttle = self._telemetry.throttle if self._telemetry.throttle is not None else 0.5
        thr_us = 1000 + round(1000.0 * throttle) if armed else 1000
        return _MSG.MAVLink_servo_output_raw_message(
            int(round(boot_s * 1e6)) & 0xFFFFFFFF, 0, 1500, 1500, thr_us, 1500 + round(500.0 * rudder), 0, 0, 0, 0
        )

    def _attitude_target(self, boot_s: float) -> MAVLinkMessage | None:
        """The echo of the held target: only once a target was accepted in this GUIDED engagement.

        It carries the command actually applied (clipped, or the per-axis fallback) and the
        time_boot_ms of the last accepted target.
        """
        g = self._guided
        if not self._echo or not self._commands.engaged or g.time_boot_ms is None:
            return None
        return self._telemetry.attitude_target(g.time_boot_ms, self._targets.command(boot_s), g.pitch_rad, g.yaw_rad)
