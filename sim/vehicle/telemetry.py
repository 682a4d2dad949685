"""The vehicle's telemetry: the MAVLink messages built from the measured aircraft sample (sim.vehicle.measurement)."""

from __future__ import annotations

import enum
import hashlib
import math
from collections.abc import Callable, Mapping
from typing import Protocol

import numpy as np

from fcbridge.link.constants import mavlink
from fcbridge.link.drops import CodecCounters
from fcbridge.link.framing import MAVLinkMessage
from fcbridge.link.messages.housekeeping import HeartbeatInfo, heartbeat_to_wire
from fcbridge.link.messages.targets import attitude_target_report_to_wire
from fcbridge.link.messages.telemetry import (
    AttitudeTelemetry,
    HomePosition,
    HudTelemetry,
    ImuTelemetry,
    PositionTelemetry,
    attitude_to_wire,
    global_position_from_wire,
    global_position_to_wire,
    home_position_to_wire,
    scaled_imu_to_wire,
    vfr_hud_to_wire,
)
from fcbridge.link.params import Int32Encoding
from sim.plants.aircraft import AircraftState, AttitudeCommand
from sim.vehicle.config import VehicleConfig
from sim.vehicle.counters import VehicleCounters
from sim.vehicle.links import Link
from sim.vehicle.measurement import Measured, body_from_ned, measure, parked

__all__ = ["CAPABILITIES", "HeartbeatRules", "Telemetry", "vehicle_uid"]

_EARTH_RADIUS_M = 6378137.0
_MSG = mavlink

_SENSORS = (
    _MSG.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | _MSG.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | _MSG.MAV_SYS_STATUS_SENSOR_3D_MAG  # MAVSDK's health_all_ok needs a magnetometer present and healthy
    | _MSG.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | _MSG.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
    | _MSG.MAV_SYS_STATUS_SENSOR_GPS
    | _MSG.MAV_SYS_STATUS_AHRS
    | _MSG.MAV_SYS_STATUS_PREARM_CHECK
    | _MSG.MAV_SYS_STATUS_GEOFENCE  # present and healthy, never enabled: no fence, no breach
)
_CONTROLS = (
    _MSG.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | _MSG.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | _MSG.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | _MSG.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)
# ArduPlane's AUTOPILOT_VERSION capabilities (GCS_MAVLink_Plane.cpp + GCS_Common.cpp) that this vehicle honours
# or answers: missions are INT (an empty one downloads; uploads are refused), parameters C-cast encoded (a
# personality whose integers travel bytewise, as PX4's, advertises PARAM_ENCODE_BYTEWISE instead)
CAPABILITIES = (
    _MSG.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | _MSG.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | _MSG.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | _MSG.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | _MSG.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | _MSG.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | _MSG.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
)
_G = 9.80665
# the earth field in NED at the home (CMAC, roughly: 0.24 G north, 0.05 G east, 0.51 G up), gauss
_MAG_NED_G = (0.24, 0.05, -0.51)
_BATTERY_CELLS, _CELL_FULL_V, _BATTERY_MINUTES = 3, 4.2, 60.0


def vehicle_uid(system_id: int) -> tuple[int, list[int]]:
    """AUTOPILOT_VERSION uid (64 bit) and uid2 (18 bytes), derived from the system id: distinct per vehicle."""
    digest = hashlib.sha256(f"fcbridge-sim/{system_id}".encode()).digest()
    return int.from_bytes(digest[:8], "little") or 1, list(digest[8:26])


class HeartbeatRules(Protocol):
    """What the telemetry asks of the personality: HEARTBEAT.autopilot, its manual mode, and base_mode per mode."""

    autopilot: int
    manual_mode: enum.IntEnum
    int32_encoding: Int32Encoding  # how its integer parameters travel, as AUTOPILOT_VERSION says

    def base_flags(self, mode: enum.IntEnum) -> int:
        """HEARTBEAT.base_mode of mode, without SAFETY_ARMED."""
        ...


class Telemetry:
    """Measures the aircraft once per physics step and builds every telemetry message from that sample.

    It also remembers the γ last reported to the companion, decoded from the wire (targets are inverted
    with what the daemon saw, not with the exact state). The personality picks the HEARTBEAT's autopilot.

    While ``parked`` (the core sets it: disarmed) every builder reports the aircraft standing still at its
    position (``parked``), so velocity and position agree before the flight starts; the sample itself and its
    noise draws are unchanged, so a lockstep run from arming on is as before.
    """

    def __init__(
        self,
        config: VehicleConfig,
        state: AircraftState,
        rules: HeartbeatRules,
        *,
        wall_clock_unix: Callable[[], float],
    ) -> None:
        self._cfg = config
        self._personality = rules
        self._unix = wall_clock_unix
        # the radius of the home's parallel, R cos(lat₀): east metres to longitude, computed once
        self._parallel_radius_m = _EARTH_RADIUS_M * math.cos(math.radians(config.home_latitude_deg))
        self._rng = np.random.default_rng(config.noise.seed)
        self._sample = measure(state, config.noise, self._rng)
        self.parked = False
        self._reported_gamma = self._sample.flight_path_rad
        self._reported_position: MAVLinkMessage | None = None  # sent, γ not decoded yet
        self.throttle: float | None = None  # the throttle last commanded (0..1, angle personalities), for VFR_HUD
        self.airspeed_m_s: float | None = None  # an energy model's airspeed for VFR_HUD (None: the aircraft's)

    @property
    def sample(self) -> Measured:
        """The sample as reported: the aircraft's, or parked."""
        return parked(self._sample) if self.parked else self._sample

    def update(self, state: AircraftState) -> None:
        """A new physics state: take the next sample (draws the next noise)."""
        self._sample = measure(state, self._cfg.noise, self._rng)

    def attitude(self, ms: int) -> MAVLinkMessage:
        m = self.sample
        return attitude_to_wire(
            AttitudeTelemetry(
                ms, m.roll_rad, m.pitch_rad, m.yaw_rad, m.roll_rate_rad_s, m.pitch_rate_rad_s, m.yaw_rate_rad_s
            )
        )

    def position(self, ms: int) -> MAVLinkMessage:
        m, c = self.sample, self._cfg
        lat, lon = self._lat_lon(m)
        return global_position_to_wire(
            PositionTelemetry(
                ms,
                lat,
                lon,
                c.home_altitude_m - m.down_m,
                -m.down_m,
                m.v_north_m_s,
                m.v_east_m_s,
                m.v_down_m_s,
                m.yaw_rad,
            )
        )

    def note_reported_position(self, msg: MAVLinkMessage) -> None:
        """This GLOBAL_POSITION_INT went to the companion: its decoded γ is what targets are inverted with.

        The decoding waits for the first read of reported_gamma (or settle_reported), so a lockstep set
        goes out before it.
        """
        self._reported_position = msg

    @property
    def reported_gamma(self) -> float:
        """γ of the GLOBAL_POSITION_INT last sent to the companion, as the daemon decodes it (rad)."""
        self.settle_reported()
        return self._reported_gamma

    def settle_reported(self) -> None:
        """Decode the γ of a GLOBAL_POSITION_INT noted since the last read."""
        if self._reported_position is not None:
            self._reported_gamma = global_position_from_wire(self._reported_position).flight_path_rad
            self._reported_position = None

    def imu(self, ms: int) -> MAVLinkMessage:
        m = self.sample
        # specific force in body axes, zero angle of attack and sideslip, constant airspeed:
        # x = sin γ (gravity along the flight path), y = 0 (coordinated), z = −n_z
        return scaled_imu_to_wire(
            ImuTelemetry(
                ms,
                math.sin(m.flight_path_rad),
                0.0,
                -m.load_factor,
                m.roll_rate_rad_s,
                m.pitch_rate_rad_s,
                m.yaw_rate_rad_s,
            )
        )

    def raw_imu(self, boot_s: float) -> MAVLinkMessage:
        """RAW_IMU as ArduPilot sends IMU 0: time_usec, specific force in milli-g, gyro mrad/s, mag milligauss."""
        m, i16 = self.sample, 2**15 - 1
        mag = body_from_ned(_MAG_NED_G, m.roll_rad, m.pitch_rad, m.yaw_rad)
        clip = lambda v: max(-i16, min(i16, round(v)))
        return _MSG.MAVLink_raw_imu_message(
            int(boot_s * 1e6),
            clip(1000.0 * math.sin(m.flight_path_rad)),
            0,
            clip(-1000.0 * m.load_factor),
            clip(1000.0 * m.roll_rate_rad_s),
            clip(1000.0 * m.pitch_rate_rad_s),
            clip(1000.0 * m.yaw_rate_rad_s),
            *(clip(1000.0 * c) for c in mag),
            0,
            3500,
        )

    def highres_imu(self, boot_s: float) -> MAVLinkMessage:
        """HIGHRES_IMU as PX4 sends it: time_usec, specific force in m/s², gyro rad/s, mag gauss."""
        m, c = self.sample, self._cfg
        mag = body_from_ned(_MAG_NED_G, m.roll_rad, m.pitch_rad, m.yaw_rad)
        alt = c.home_altitude_m - m.down_m
        pressure_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
        q_hpa = 0.5 * 1.225 * m.airspeed_m_s**2 / 100.0
        return _MSG.MAVLink_highres_imu_message(
            int(boot_s * 1e6),
            _G * math.sin(m.flight_path_rad),
            0.0,
            -_G * m.load_factor,
            m.roll_rate_rad_s,
            m.pitch_rate_rad_s,
            m.yaw_rate_rad_s,
            *mag,
            pressure_hpa,
            q_hpa,
            alt,
            35.0,
            0x1FFF,
            0,
        )

    def gps_raw_int(self, boot_s: float) -> MAVLinkMessage:
        """GPS_RAW_INT: a 3D fix at the reported position, ground speed and course."""
        m, c = self.sample, self._cfg
        lat, lon = self._lat_lon(m)
        speed = math.hypot(m.v_north_m_s, m.v_east_m_s)
        cog = (
            int(round(math.degrees(math.atan2(m.v_east_m_s, m.v_north_m_s)) * 100.0)) % 36000 if speed > 0.1 else 65535
        )
        return _MSG.MAVLink_gps_raw_int_message(
            int(boot_s * 1e6),
            _MSG.GPS_FIX_TYPE_3D_FIX,
            round(lat * 1e7),
            round(lon * 1e7),
            round((c.home_altitude_m - m.down_m) * 1000.0),
            80,
            120,
            round(speed * 100.0),
            cog,
            12,
        )

    def local_position(self, ms: int) -> MAVLinkMessage:
        """LOCAL_POSITION_NED: position and velocity relative to home (m, m/s)."""
        m = self.sample
        return _MSG.MAVLink_local_position_ned_message(
            ms & 0xFFFFFFFF, m.north_m, m.east_m, m.down_m, m.v_north_m_s, m.v_east_m_s, m.v_down_m_s
        )

    @staticmethod
    def battery_fraction(boot_s: float) -> float:
        """A 3S battery that runs from full to empty in an hour of vehicle time."""
        return max(0.0, 1.0 - boot_s / (60.0 * _BATTERY_MINUTES))

    def battery_status(self, boot_s: float) -> MAVLinkMessage:
        frac = self.battery_fraction(boot_s)
        cell_mv = int(round(1000.0 * (3.5 + (_CELL_FULL_V - 3.5) * frac)))
        voltages = [cell_mv] * _BATTERY_CELLS + [65535] * (10 - _BATTERY_CELLS)
        return _MSG.MAVLink_battery_status_message(
            0,
            _MSG.MAV_BATTERY_FUNCTION_ALL,
            _MSG.MAV_BATTERY_TYPE_LIPO,
            2500,
            voltages,
            1500,
            round(5000 * (1.0 - frac)),
            -1,
            round(100.0 * frac),
        )

    @staticmethod
    def extended_sys_state(in_air: bool) -> MAVLinkMessage:
        """EXTENDED_SYS_STATE: in the air (armed and flying), on the ground (parked, or held there) otherwise."""
        landed = _MSG.MAV_LANDED_STATE_IN_AIR if in_air else _MSG.MAV_LANDED_STATE_ON_GROUND
        return _MSG.MAVLink_extended_sys_state_message(_MSG.MAV_VTOL_STATE_UNDEFINED, landed)

    def hud(self, armed: bool) -> MAVLinkMessage:
        m = self.sample
        return vfr_hud_to_wire(
            HudTelemetry(
                m.airspeed_m_s if self.airspeed_m_s is None or self.parked else self.airspeed_m_s,
                math.hypot(m.v_north_m_s, m.v_east_m_s),
                m.yaw_rad,
                (0.5 if self.throttle is None else self.throttle) if armed else 0.0,
                self._cfg.home_altitude_m - m.down_m,
                -m.v_down_m_s,
            )
        )

    def heartbeat(self, mode: enum.IntEnum, armed: bool, flying: bool) -> MAVLinkMessage:
        """HEARTBEAT: system_status ACTIVE while ``flying`` (the personality's rule), STANDBY otherwise."""
        p = self._personality
        base = p.base_flags(mode)
        if armed:
            base |= _MSG.MAV_MODE_FLAG_SAFETY_ARMED
        status = _MSG.MAV_STATE_ACTIVE if flying else _MSG.MAV_STATE_STANDBY
        return heartbeat_to_wire(HeartbeatInfo(_MSG.MAV_TYPE_FIXED_WING, p.autopilot, base, int(mode), status))

    def sys_status(
        self,
        mode: enum.IntEnum,
        armed: bool,
        codec: Mapping[Link, CodecCounters],
        counts: VehicleCounters,
        boot_s: float = 0.0,
    ) -> MAVLinkMessage:
        """SYS_STATUS with consistent sensor masks and the error counts (see VehicleCore's docstring)."""
        bad_c, bad_g = codec[Link.COMPANION].dropped_total, codec[Link.GCS].dropped_total
        refused = counts.targets_ignored + counts.targets_invalid + counts.targets_stale
        total = bad_c + bad_g + counts.wrong_target + refused
        frames = sum(c.frames_received for c in codec.values())
        drop_rate = int(min(10000, round(10000.0 * total / max(1, frames + total))))
        enabled = _SENSORS & ~_MSG.MAV_SYS_STATUS_GEOFENCE
        if armed and mode is not self._personality.manual_mode:
            enabled |= _CONTROLS
        elif armed:
            enabled |= _MSG.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        present = _SENSORS | _CONTROLS
        clip = lambda v: min(65535, v)
        frac = self.battery_fraction(boot_s)
        volt_mv = int(round(1000.0 * _BATTERY_CELLS * (3.5 + (_CELL_FULL_V - 3.5) * frac)))
        return _MSG.MAVLink_sys_status_message(
            present,
            enabled,
            present,
            0,
            volt_mv,
            1500,
            round(100.0 * frac),
            drop_rate,
            clip(total),
            clip(bad_c),
            clip(bad_g),
            clip(counts.wrong_target),
            clip(refused),
            0,
            0,
            0,
        )

    def system_time(self, ms: int) -> MAVLinkMessage:
        return _MSG.MAVLink_system_time_message(int(self._unix() * 1e6), ms & 0xFFFFFFFF)

    def attitude_target(
        self, time_boot_ms: int, cmd: AttitudeCommand, pitch_rad: float, yaw_rad: float
    ) -> MAVLinkMessage:
        """The echo of the held target: the command actually applied (clipped, or the per-axis fallback)."""
        return attitude_target_report_to_wire(
            time_boot_ms=time_boot_ms,
            roll_rad=cmd.roll_rad,
            pitch_rad=pitch_rad,
            yaw_rad=yaw_rad,
            load_factor=cmd.load_factor,
            flight_path_rad=self.reported_gamma,
            airspeed_m_s=cmd.airspeed_m_s,
        )

    def home(self, boot_s: float) -> MAVLinkMessage:
        c = self._cfg
        return home_position_to_wire(
            HomePosition(c.home_latitude_deg, c.home_longitude_deg, c.home_altitude_m, int(boot_s * 1e6))
        )

    def autopilot_version(self) -> MAVLinkMessage:
        version = (0 << 24) | (1 << 16) | (0 << 8) | _MSG.FIRMWARE_VERSION_TYPE_DEV
        uid, uid2 = vehicle_uid(self._cfg.system_id)
        caps = CAPABILITIES
        if self._personality.int32_encoding is Int32Encoding.BYTEWISE:
            caps = (
                caps & ~_MSG.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                | _MSG.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            )
        return _MSG.MAVLink_autopilot_version_message(
            caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid, uid2
        )

    def _lat_lon(self, m: Measured) -> tuple[float, float]:
        c = self._cfg
        lat = c.home_latitude_deg + math.degrees(m.north_m / _EARTH_RADIUS_M)
        lon = c.home_longitude_deg + math.degrees(m.east_m / self._parallel_radius_m)
        return lat, lon
