"""An ArduPlane on the ground is never armed by the daemon: its HEARTBEAT's system_status says whether it flies
(ACTIVE exactly while is_flying(), GCS_MAVLINK_Plane::vehicle_system_status), fcbridge.daemon.profiles.safety."""

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.daemon.profiles.safety import ArduPlaneSafety, SimulatorSafety
from fcbridge.link.framing import MavCodec
from support.core_pair import fly_cores


@pytest.mark.parametrize(
    "status, airborne, on_ground",
    [
        (mavlink.MAV_STATE_ACTIVE, True, False),
        (mavlink.MAV_STATE_STANDBY, False, True),
        (mavlink.MAV_STATE_CRITICAL, False, False),  # a failsafe, in the air or not: no arming, nothing said
        (mavlink.MAV_STATE_EMERGENCY, False, False),
        (255, False, False),
    ],
)
def test_arduplane_is_airborne_only_while_its_heartbeat_says_active(status, airborne, on_ground):
    s = ArduPlaneSafety()
    assert not s.airborne and not s.landed_reported  # nothing heard yet: not known to fly
    s.on_system_status(status)
    assert (s.airborne, s.landed_reported) == (airborne, on_ground)
    s.on_system_status(mavlink.MAV_STATE_ACTIVE)
    assert s.airborne and not s.landed_reported


def test_the_simulator_starts_in_the_air_whatever_its_heartbeat_says():
    s = SimulatorSafety()
    s.on_system_status(mavlink.MAV_STATE_STANDBY)
    assert s.airborne


def _sent(sent: list[tuple[float, bytes]]) -> list:
    codec = MavCodec(255, 190)
    return [m for _, data in sent for m in codec.decode(data)]


@pytest.mark.loopback
@pytest.mark.timeout(120)
@pytest.mark.parametrize("landed", [1, 0])
def test_engage_arms_the_simulated_arduplane_only_at_its_air_start(landed):
    # SIM_LANDED 1: the ardupilot personality says STANDBY, as ArduPlane standing on a runway does
    sent: list[tuple[float, bytes]] = []
    seen_armed: list[bool] = []
    flight = fly_cores(
        "ardupilot",
        duration_s=4.0,
        vehicle_params={"SIM_LANDED": landed},
        sent=sent,
        observe=lambda v, _d, _t: seen_armed.append(v.armed),
    )
    msgs = _sent(sent)
    arms = [m for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    modes = [m for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_DO_SET_MODE]
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    if landed:
        # disarmed on the ground: not armed, and not put in GUIDED either (the pilot finds the mode they left)
        assert not arms and not modes and not seen_armed and not flight.engaged
        assert texts.count("FCB: not flying (STANDBY): not arming") == 1, texts
    else:
        assert arms and flight.engaged and not any("not arming" in t for t in texts), texts
