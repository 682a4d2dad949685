"""Tests for fcbridge.daemon.profiles.px4_checks: PX4's OFFBOARD preconditions read at link-up and the thrust held
at 0 until the vehicle reports itself in the air (EXTENDED_SYS_STATE)."""

import pytest

from fcbridge.config import load_config
from fcbridge.daemon import DaemonCore, DaemonOptions
from fcbridge.daemon.profiles.px4_checks import PX4_PRECONDITION_PARAMS, Px4Preconditions
from fcbridge.link.framing import MavCodec
from support.core_pair import fly_cores
from support.mavlink_peer import PeerConfig, ScriptedAutopilot, run_session

SAFE = {"COM_RCL_EXCEPT": 4, "COM_RC_IN_MODE": 0, "COM_OBL_RC_ACT": 5, "COM_OF_LOSS_T": 1.0}


def _warnings(values: dict[str, float]) -> list[str]:
    checks = Px4Preconditions()
    return [w for name, v in values.items() for w in checks.on_parameter(name, v)]


@pytest.mark.parametrize(
    "changed, named",
    [
        ({"COM_RCL_EXCEPT": 0}, "COM_RCL_EXCEPT"),
        ({"COM_RCL_EXCEPT": 3}, "COM_RCL_EXCEPT"),  # mission and hold excepted, offboard not
        ({"COM_RCL_EXCEPT": 0, "COM_RC_IN_MODE": 2}, "COM_RC_IN_MODE"),
        ({"COM_OBL_RC_ACT": 6}, "COM_OBL_RC_ACT=6 Terminate"),
        ({"COM_OBL_RC_ACT": 7}, "COM_OBL_RC_ACT=7 Disarm"),
        ({"COM_OBL_RC_ACT": 2}, "COM_OBL_RC_ACT=2 Stabilized"),
        ({"COM_OF_LOSS_T": 10.0}, "COM_OF_LOSS_T=10s"),
    ],
)
def test_each_unsafe_precondition_is_warned_naming_its_parameter(changed, named):
    assert _warnings(SAFE) == []
    warnings = _warnings({**SAFE, **changed})
    assert len(warnings) == 1 and named in warnings[0] and len(warnings[0]) <= 50, warnings


@pytest.mark.parametrize("safe", [{"COM_RCL_EXCEPT": 0, "COM_RC_IN_MODE": 4}, {"COM_RCL_EXCEPT": 7}])
def test_offboard_without_rc_is_fine_when_excepted_or_sticks_disabled(safe):
    assert _warnings({**SAFE, **safe}) == []


def test_a_non_finite_or_foreign_parameter_is_ignored():
    checks = Px4Preconditions()
    assert checks.on_parameter("COM_OBL_RC_ACT", float("nan")) == [] and checks.values == {}
    assert checks.on_parameter("LIM_ROLL_CD", 6.0) == []


def test_the_landed_state_gates_the_thrust_and_going_down_is_said():
    checks = Px4Preconditions()
    assert not checks.airborne  # unknown: on the ground
    assert checks.on_landed_state(1) == ["FCB: vehicle not in the air: thrust 0"]
    assert checks.on_landed_state(2) == [] and checks.airborne
    assert checks.on_landed_state(2) == []
    assert checks.on_landed_state(1) and not checks.airborne


@pytest.mark.loopback
def test_the_daemon_reads_the_preconditions_at_link_up_and_tells_the_ground_station():
    bad = {"FENCE_ACTION": 0.0, "COM_RCL_EXCEPT": 0, "COM_RC_IN_MODE": 1, "COM_OBL_RC_ACT": 6, "COM_OF_LOSS_T": 5.0}
    peer = ScriptedAutopilot(PeerConfig(autopilot="px4", armed=True, initial_mode=3 << 16, params=bad))
    opts = DaemonOptions(autopilot="auto", system_id=None, enforce_solve_budget=False)
    core = DaemonCore(load_config(None, []), opts, wall_clock=lambda: 1.7e9)
    s = run_session(core, peer, 3.0)
    asked = {d for _, k, d in peer.log if k == "param_read"}
    assert set(PX4_PRECONDITION_PARAMS) <= asked
    texts = [t for _, t in s.texts]
    for name in ("COM_RCL_EXCEPT", "COM_OBL_RC_ACT", "COM_OF_LOSS_T"):
        assert sum(name in t for t in texts) == 1, (name, texts)


def _thrusts(sent: list[tuple[float, bytes]]) -> list[tuple[float, float]]:
    codec = MavCodec(255, 190)
    out = []
    for t, data in sent:
        for m in codec.decode(data):
            if m.get_type() == "SET_ATTITUDE_TARGET":
                out.append((t, float(m.thrust)))
    return out


@pytest.mark.loopback
@pytest.mark.timeout(120)
def test_engage_on_the_ground_sends_thrust_0_until_the_vehicle_is_in_the_air():
    # the simulated PX4 held on the ground (SIM_LANDED 1, a hand launch before the throw), thrown at 8 s
    sent: list[tuple[float, bytes]] = []
    throw_s = 8.0
    fly_cores(
        "px4",
        ["autopilot.thrust=0.6"],
        duration_s=10.0,
        vehicle_params={"SIM_LANDED": 1},
        events={throw_s: lambda v: v.params.set("SIM_LANDED", 0)},
        sent=sent,
    )
    thrusts = _thrusts(sent)
    before = [th for t, th in thrusts if t < throw_s]
    after = [th for t, th in thrusts if t > throw_s + 1.5]  # EXTENDED_SYS_STATE streams at 1 Hz
    assert len(before) > 100 and set(before) == {0.0}
    assert after and all(th > 0.05 for th in after)  # the airspeed loop's thrust around the trim 0.6
