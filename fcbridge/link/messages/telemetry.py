"""SI ⇄ wire translations of the vehicle's telemetry: ATTITUDE, GLOBAL_POSITION_INT, SCALED_IMU, VFR_HUD, HOME_POSITION."""

from __future__ import annotations

import math
from dataclasses import dataclass

from fcbridge.link.constants import mavlink
from fcbridge.link.drops import WireValueError
from fcbridge.link.framing import MAVLinkMessage
from fcbridge.link.messages._wire import finite_field, need_finite, round_clip

__all__ = [
    "AttitudeTelemetry",
    "attitude_to_wire",
    "attitude_from_wire",
    "PositionTelemetry",
    "global_position_to_wire",
    "global_position_from_wire",
    "ImuTelemetry",
    "scaled_imu_to_wire",
    "scaled_imu_from_wire",
    "HudTelemetry",
    "vfr_hud_to_wire",
    "vfr_hud_from_wire",
    "HomePosition",
    "home_position_to_wire",
    "home_position_from_wire",
]

_UINT16_MAX = 65535


@dataclass(frozen=True, slots=True)
class AttitudeTelemetry:
    """ATTITUDE (30): Euler angles (rad) and their rates (rad/s), NED, at time_boot_ms."""

    time_boot_ms: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    yaw_rate_rad_s: float


def attitude_to_wire(a: AttitudeTelemetry) -> mavlink.MAVLink_attitude_message:
    need_finite(
        roll_rad=a.roll_rad,
        pitch_rad=a.pitch_rad,
        yaw_rad=a.yaw_rad,
        roll_rate_rad_s=a.roll_rate_rad_s,
        pitch_rate_rad_s=a.pitch_rate_rad_s,
        yaw_rate_rad_s=a.yaw_rate_rad_s,
    )
    return mavlink.MAVLink_attitude_message(
        int(a.time_boot_ms) & 0xFFFFFFFF,
        a.roll_rad,
        a.pitch_rad,
        a.yaw_rad,
        a.roll_rate_rad_s,
        a.pitch_rate_rad_s,
        a.yaw_rate_rad_s,
    )


def attitude_from_wire(msg: MAVLinkMessage) -> AttitudeTelemetry:
    return AttitudeTelemetry(
        time_boot_ms=int(msg.time_boot_ms),
        roll_rad=finite_field(msg, "roll"),
        pitch_rad=finite_field(msg, "pitch"),
        yaw_rad=finite_field(msg, "yaw"),
        roll_rate_rad_s=finite_field(msg, "rollspeed"),
        pitch_rate_rad_s=finite_field(msg, "pitchspeed"),
        yaw_rate_rad_s=finite_field(msg, "yawspeed"),
    )


@dataclass(frozen=True, slots=True)
class PositionTelemetry:
    """GLOBAL_POSITION_INT (33) in SI: WGS84 degrees, metres, NED m/s; heading None if unknown.

    Wire resolution: 1e-7 deg, 1 mm, 1 cm/s, 0.01 deg.
    """

    time_boot_ms: int
    latitude_deg: float
    longitude_deg: float
    altitude_msl_m: float
    relative_altitude_m: float
    v_north_m_s: float
    v_east_m_s: float
    v_down_m_s: float
    heading_rad: float | None

    @property
    def ground_speed_m_s(self) -> float:
        return math.hypot(self.v_north_m_s, self.v_east_m_s)

    @property
    def course_rad(self) -> float:
        """χ = atan2(v_E, v_N)."""
        return math.atan2(self.v_east_m_s, self.v_north_m_s)

    @property
    def flight_path_rad(self) -> float:
        """γ = atan2(−v_D, ‖v_NE‖)."""
        return math.atan2(-self.v_down_m_s, self.ground_speed_m_s)


def global_position_to_wire(p: PositionTelemetry) -> mavlink.MAVLink_global_position_int_message:
    i32, i16 = 2**31 - 1, 2**15 - 1
    if p.heading_rad is None:
        hdg = _UINT16_MAX
    else:
        need_finite(heading_rad=p.heading_rad)
        hdg = int(round(math.degrees(p.heading_rad) * 100.0)) % 36000
    return mavlink.MAVLink_global_position_int_message(
        int(p.time_boot_ms) & 0xFFFFFFFF,
        round_clip(p.latitude_deg * 1e7, -900_000_000, 900_000_000, "latitude_deg"),
        round_clip(p.longitude_deg * 1e7, -1_800_000_000, 1_800_000_000, "longitude_deg"),
        round_clip(p.altitude_msl_m * 1000.0, -i32, i32, "altitude_msl_m"),
        round_clip(p.relative_altitude_m * 1000.0, -i32, i32, "relative_altitude_m"),
        round_clip(p.v_north_m_s * 100.0, -i16, i16, "v_north_m_s"),
        round_clip(p.v_east_m_s * 100.0, -i16, i16, "v_east_m_s"),
        round_clip(p.v_down_m_s * 100.0, -i16, i16, "v_down_m_s"),
        hdg,
    )


def global_position_from_wire(msg: MAVLinkMessage) -> PositionTelemetry:
    lat, lon = msg.lat * 1e-7, msg.lon * 1e-7
    if abs(lat) > 90.0:
        raise WireValueError(msg.get_type(), "lat", msg.lat, "outside ±90°")
    if abs(lon) > 180.0:
        raise WireValueError(msg.get_type(), "lon", msg.lon, "outside ±180°")
    hdg = int(msg.hdg)
    return PositionTelemetry(
        time_boot_ms=int(msg.time_boot_ms),
        latitude_deg=lat,
        longitude_deg=lon,
        altitude_msl_m=msg.alt * 1e-3,
        relative_altitude_m=msg.relative_alt * 1e-3,
        v_north_m_s=msg.vx * 1e-2,
        v_east_m_s=msg.vy * 1e-2,
        v_down_m_s=msg.vz * 1e-2,
        heading_rad=None if hdg == _UINT16_MAX else math.radians(hdg * 0.01),
    )


@dataclass(frozen=True, slots=True)
class ImuTelemetry:
    """SCALED_IMU (26): body-frame specific force in g (FRD), rates in rad/s, field in gauss.

    load_factor n_z = −specific_force_z_g (= −zacc/1000 on the wire); 1 in level flight.
    """

    time_boot_ms: int
    specific_force_x_g: float
    specific_force_y_g: float
    specific_force_z_g: float
    gyro_x_rad_s: float
    gyro_y_rad_s: float
    gyro_z_rad_s: float
    mag_x_gauss: float = 0.0
    mag_y_gauss: float = 0.0
    mag_z_gauss: float = 0.0

    @property
    def load_factor(self) -> float:
        return -self.specific_force_z_g


def scaled_imu_to_wire(m: ImuTelemetry) -> mavlink.MAVLink_scaled_imu_message:
    i16 = 2**15 - 1
    return mavlink.MAVLink_scaled_imu_message(
        int(m.time_boot_ms) & 0xFFFFFFFF,
        round_clip(m.specific_force_x_g * 1000.0, -i16, i16, "specific_force_x_g"),
        round_clip(m.specific_force_y_g * 1000.0, -i16, i16, "specific_force_y_g"),
        round_clip(m.specific_force_z_g * 1000.0, -i16, i16, "specific_force_z_g"),
        round_clip(m.gyro_x_rad_s * 1000.0, -i16, i16, "gyro_x_rad_s"),
        round_clip(m.gyro_y_rad_s * 1000.0, -i16, i16, "gyro_y_rad_s"),
        round_clip(m.gyro_z_rad_s * 1000.0, -i16, i16, "gyro_z_rad_s"),
        round_clip(m.mag_x_gauss * 1000.0, -i16, i16, "mag_x_gauss"),
        round_clip(m.mag_y_gauss * 1000.0, -i16, i16, "mag_y_gauss"),
        round_clip(m.mag_z_gauss * 1000.0, -i16, i16, "mag_z_gauss"),
        0,
    )


def scaled_imu_from_wire(msg: MAVLinkMessage) -> ImuTelemetry:
    return ImuTelemetry(
        time_boot_ms=int(msg.time_boot_ms),
        specific_force_x_g=msg.xacc * 1e-3,
        specific_force_y_g=msg.yacc * 1e-3,
        specific_force_z_g=msg.zacc * 1e-3,
        gyro_x_rad_s=msg.xgyro * 1e-3,
        gyro_y_rad_s=msg.ygyro * 1e-3,
        gyro_z_rad_s=msg.zgyro * 1e-3,
        mag_x_gauss=msg.xmag * 1e-3,
        mag_y_gauss=msg.ymag * 1e-3,
        mag_z_gauss=msg.zmag * 1e-3,
    )


@dataclass(frozen=True, slots=True)
class HudTelemetry:
    """VFR_HUD (74): airspeed, ground speed, heading, throttle fraction [0, 1], MSL altitude, climb."""

    airspeed_m_s: float
    groundspeed_m_s: float
    heading_rad: float
    throttle_frac: float
    altitude_msl_m: float
    climb_m_s: float


def vfr_hud_to_wire(h: HudTelemetry) -> mavlink.MAVLink_vfr_hud_message:
    need_finite(
        airspeed_m_s=h.airspeed_m_s,
        groundspeed_m_s=h.groundspeed_m_s,
        altitude_msl_m=h.altitude_msl_m,
        climb_m_s=h.climb_m_s,
    )
    heading = round_clip(math.degrees(h.heading_rad), -(2**31), 2**31, "heading_rad") % 360
    throttle = round_clip(h.throttle_frac * 100.0, 0, 100, "throttle_frac")
    return mavlink.MAVLink_vfr_hud_message(
        h.airspeed_m_s, h.groundspeed_m_s, heading, throttle, h.altitude_msl_m, h.climb_m_s
    )


def vfr_hud_from_wire(msg: MAVLinkMessage) -> HudTelemetry:
    return HudTelemetry(
        airspeed_m_s=finite_field(msg, "airspeed"),
        groundspeed_m_s=finite_field(msg, "groundspeed"),
        heading_rad=math.radians(msg.heading),
        throttle_frac=msg.throttle * 0.01,
        altitude_msl_m=finite_field(msg, "alt"),
        climb_m_s=finite_field(msg, "climb"),
    )


@dataclass(frozen=True, slots=True)
class HomePosition:
    """HOME_POSITION (242): WGS84 degrees and MSL metres; the local home origin is (0, 0, 0)."""

    latitude_deg: float
    longitude_deg: float
    altitude_msl_m: float
    time_usec: int = 0


def home_position_to_wire(h: HomePosition) -> mavlink.MAVLink_home_position_message:
    i32 = 2**31 - 1
    return mavlink.MAVLink_home_position_message(
        round_clip(h.latitude_deg * 1e7, -900_000_000, 900_000_000, "latitude_deg"),
        round_clip(h.longitude_deg * 1e7, -1_800_000_000, 1_800_000_000, "longitude_deg"),
        round_clip(h.altitude_msl_m * 1000.0, -i32, i32, "altitude_msl_m"),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        int(h.time_usec),
    )


def home_position_from_wire(msg: MAVLinkMessage) -> HomePosition:
    lat, lon = msg.latitude * 1e-7, msg.longitude * 1e-7
    if abs(lat) > 90.0 or abs(lon) > 180.0:
        raise WireValueError(msg.get_type(), "latitude/longitude", (msg.latitude, msg.longitude), "out of range")
    return HomePosition(lat, lon, msg.altitude * 1e-3, int(getattr(msg, "time_usec", 0)))
