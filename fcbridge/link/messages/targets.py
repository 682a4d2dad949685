"""SI ⇄ wire translation of the roll / load-factor target (SET_ATTITUDE_TARGET 82, ATTITUDE_TARGET 83)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from fcbridge.link.addressing import message_target
from fcbridge.link.constants import (
    AUTOPILOT_COMPONENT_ID,
    THRUST_HOLD_CRUISE,
    TYPE_MASK_ROLL_LOAD,
    mavlink,
)
from fcbridge.link.drops import WireValueError
from fcbridge.link.framing import MAVLinkMessage
from fcbridge.link.geometry import (
    euler_from_quaternion,
    load_factor_from_wind_pitch_rate,
    quaternion_from_euler,
    wind_pitch_rate_from_load_factor,
)
from fcbridge.link.messages._wire import need_finite
from fcbridge.plant import GRAVITY_M_S2

__all__ = [
    "RollLoadTarget",
    "attitude_target_to_wire",
    "attitude_target_report_to_wire",
    "attitude_target_from_wire",
]

# The target encoding (SET_ATTITUDE_TARGET, id 82):
#     type_mask       = 5   (ignore body roll rate and body yaw rate)
#     q               = quaternion of (φ_cmd, θ_ref, ψ_measured), ZYX Euler, (w, x, y, z)
#     body_pitch_rate = g (n_z,cmd − cos γ cos φ_cmd) / V      (wind-axis pitch rate, zero sideslip)
#     thrust          = 0.5, meaning "hold cruise airspeed" (the autopilot's own airspeed loop)
# The receiver inverts n_z = cos γ cos φ + V q / g with its own γ and V. The exact n_z also travels
# as NAMED_VALUE_FLOAT "NZ_TGT" with the same time_boot_ms.

_QUAT_NORM_TOL = 1e-2  # senders normalise in float32; anything further off is not a rotation


def _need_airspeed(airspeed_m_s: float, gravity_m_s2: float) -> None:
    need_finite(airspeed_m_s=airspeed_m_s, gravity_m_s2=gravity_m_s2)
    if airspeed_m_s <= 0.0 or gravity_m_s2 <= 0.0:
        raise ValueError(f"airspeed_m_s and gravity_m_s2 must be > 0, got {airspeed_m_s}, {gravity_m_s2}")


@dataclass(frozen=True, slots=True)
class RollLoadTarget:
    """A decoded roll / load-factor target in SI units.

    time_boot_ms stays an integer: in lockstep it is matched exactly against the telemetry time.
    roll_rad, pitch_rad, yaw_rad: the target attitude φ_cmd, θ_ref, ψ_measured from q.
    load_factor: n_z,cmd in g, None when the pitch rate is ignored (roll-only target).
    thrust: None when ignored; THRUST_HOLD_CRUISE (0.5) means "hold cruise airspeed".
    target ids are 0 for ATTITUDE_TARGET, which has none.
    """

    time_boot_ms: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    load_factor: float | None
    body_pitch_rate_rad_s: float | None
    thrust: float | None
    type_mask: int
    target_system: int = 0
    target_component: int = 0


def _target_fields(
    roll_rad: float,
    pitch_rad: float,
    yaw_rad: float,
    load_factor: float,
    flight_path_rad: float,
    airspeed_m_s: float,
    gravity_m_s2: float,
) -> tuple[list[float], float]:
    need_finite(
        roll_rad=roll_rad,
        pitch_rad=pitch_rad,
        yaw_rad=yaw_rad,
        load_factor=load_factor,
        flight_path_rad=flight_path_rad,
    )
    _need_airspeed(airspeed_m_s, gravity_m_s2)
    q = list(quaternion_from_euler(roll_rad, pitch_rad, yaw_rad))
    rate = wind_pitch_rate_from_load_factor(load_factor, roll_rad, flight_path_rad, airspeed_m_s, gravity_m_s2)
    return q, rate


def attitude_target_to_wire(
    *,
    time_boot_ms: int,
    roll_rad: float,
    pitch_rad: float,
    yaw_rad: float,
    load_factor: float,
    flight_path_rad: float,
    airspeed_m_s: float,
    target_system: int = 1,
    target_component: int = AUTOPILOT_COMPONENT_ID,
    gravity_m_s2: float = GRAVITY_M_S2,
) -> mavlink.MAVLink_set_attitude_target_message:
    """SET_ATTITUDE_TARGET for (φ_cmd, n_z,cmd): q from (roll, pitch, yaw), pitch rate from n_z and γ.

    type_mask = 5; body_pitch_rate = g (n_z − cos γ cos φ)/V; thrust = 0.5 (hold cruise airspeed).
    Raises ValueError on non-finite input: a bad target is never put on the wire.
    """
    q, rate = _target_fields(roll_rad, pitch_rad, yaw_rad, load_factor, flight_path_rad, airspeed_m_s, gravity_m_s2)
    return mavlink.MAVLink_set_attitude_target_message(
        int(time_boot_ms) & 0xFFFFFFFF,
        target_system,
        target_component,
        TYPE_MASK_ROLL_LOAD,
        q,
        0.0,
        rate,
        0.0,
        THRUST_HOLD_CRUISE,
    )


def attitude_target_report_to_wire(
    *,
    time_boot_ms: int,
    roll_rad: float,
    pitch_rad: float,
    yaw_rad: float,
    load_factor: float,
    flight_path_rad: float,
    airspeed_m_s: float,
    gravity_m_s2: float = GRAVITY_M_S2,
) -> mavlink.MAVLink_attitude_target_message:
    """ATTITUDE_TARGET (83), the autopilot's echo of the target it holds, in the same encoding."""
    q, rate = _target_fields(roll_rad, pitch_rad, yaw_rad, load_factor, flight_path_rad, airspeed_m_s, gravity_m_s2)
    return mavlink.MAVLink_attitude_target_message(
        int(time_boot_ms) & 0xFFFFFFFF, TYPE_MASK_ROLL_LOAD, q, 0.0, rate, 0.0, THRUST_HOLD_CRUISE
    )


def attitude_target_from_wire(
    msg: MAVLinkMessage, *, flight_path_rad: float, airspeed_m_s: float, gravity_m_s2: float = GRAVITY_M_S2
) -> RollLoadTarget:
    """Decode SET_ATTITUDE_TARGET or ATTITUDE_TARGET with the receiver's γ and V.

    n_z = cos γ cos φ + V q / g. Raises WireValueError if the attitude is ignored (no φ), q is
    not a rotation, or any used field is non-finite or out of range.
    """
    need_finite(flight_path_rad=flight_path_rad)
    _need_airspeed(airspeed_m_s, gravity_m_s2)
    name = msg.get_type()
    mask = int(msg.type_mask)
    if mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
        raise WireValueError(name, "type_mask", mask, "ignores the attitude, so there is no roll target")
    q = [float(c) for c in msg.q]
    if not all(map(math.isfinite, q)):
        raise WireValueError(name, "q", q, "non-finite")
    norm = math.sqrt(sum(c * c for c in q))
    if abs(norm - 1.0) > _QUAT_NORM_TOL:
        raise WireValueError(name, "q", q, "not a unit quaternion")
    roll, pitch, yaw = euler_from_quaternion([c / norm for c in q])
    load_factor: float | None = None
    rate: float | None = None
    if not mask & mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE:
        rate = float(msg.body_pitch_rate)
        if not math.isfinite(rate):
            raise WireValueError(name, "body_pitch_rate", rate, "non-finite")
        load_factor = load_factor_from_wind_pitch_rate(rate, roll, flight_path_rad, airspeed_m_s, gravity_m_s2)
        if not math.isfinite(load_factor):
            raise WireValueError(name, "body_pitch_rate", rate, "gives a non-finite load factor")
    thrust: float | None = None
    if not mask & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
        thrust = float(msg.thrust)
        if not (math.isfinite(thrust) and -1.0 <= thrust <= 1.0):
            raise WireValueError(name, "thrust", thrust, "outside [-1, 1]")
    target = message_target(msg)
    return RollLoadTarget(
        time_boot_ms=int(msg.time_boot_ms),
        roll_rad=roll,
        pitch_rad=pitch,
        yaw_rad=yaw,
        load_factor=load_factor,
        body_pitch_rate_rad_s=rate,
        thrust=thrust,
        type_mask=mask,
        target_system=target.system_id if target else 0,
        target_component=target.component_id if target else 0,
    )
