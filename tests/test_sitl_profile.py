"""The ardupilot profile's TECS altitude hold (MAV_CMD_DO_REPOSITION to the aircraft), checked on the wire."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.daemon.profiles.ardupilot import REPOSITION_PERIOD_S, ArduPilotProfile, reposition_here
from fcbridge.link.framing import MavCodec

HERE = (-353632610, 1491652300, 650.0)


def _wire(msgs):
    codec, rx = MavCodec(3, 191), MavCodec(255, 190)
    return [m for f in msgs for m in rx.decode(codec.encode(f))]


def test_reposition_moves_the_guided_waypoint_to_the_aircraft_and_never_changes_the_mode():
    (m,) = _wire([reposition_here(3, 1, *HERE)])
    assert m.get_type() == "COMMAND_INT" and m.command == mavlink.MAV_CMD_DO_REPOSITION
    assert (m.x, m.y, m.frame) == (HERE[0], HERE[1], mavlink.MAV_FRAME_GLOBAL)
    assert m.z == 650.0 and m.target_system == 3
    assert int(m.param2) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE == 0


def test_reposition_refuses_what_is_not_a_position():
    for bad in ((0, 0, 600.0), (-353632610, 1491652300, math.nan), (950_000_000, 0, 1.0)):
        assert reposition_here(1, 1, *bad) is None


def test_the_profile_repositions_at_its_period():
    p = ArduPilotProfile()
    sent = [len(p.energy_commands(0.01 * k, 1, 1, -35.363261, 149.16523, 650.0)) for k in range(200)]  # 2 s
    assert sum(sent) == round(2.0 / REPOSITION_PERIOD_S)
    assert p.energy_commands(10.0, 1, 1, math.nan, 149.0, 650.0) == []
