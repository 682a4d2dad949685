"""Tests for fcbridge.daemon.profiles.px4_checks: PX4's OFFBOARD preconditions read at link-up and the thrust held
at 0 until the vehicle reports itself in the air (EXTENDED_SYS_STATE)."""

import pytest

from fcbridge.config import load_config
from fcbridge.daemon import DaemonCore, DaemonOptions
from fcbridge.daemon.profiles.px4_checks import PX4_PRECONDITION_PARAMS, Px4Preconditions
from fcbridge.link.framing import MavCodec
from sim.vehicle.config import VehicleConfig
from sim.vehicle.core import VehicleCore
from sim.vehicle.links import Link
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


def _sent_of(sent: list[tuple[float, bytes]]) -> list[tuple[float, object]]:
    codec = MavCodec(255, 190)
    return [(t, m) for t, data in sent for m in codec.decode(data)]


def _pilot_arms(vehicle: VehicleCore) -> None:
    """A ground station (another system id) arms the vehicle, as a pilot does before a hand launch."""
    pilot = MavCodec(255, 190)
    vehicle.receive(
        Link.COMPANION,
        pilot.encode(pilot.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)),
        boot_s=0.5,
        wall_s=0.5,
    )


@pytest.mark.loopback
@pytest.mark.timeout(120)
def test_engage_on_the_ground_does_not_arm_says_so_once_and_sends_thrust_0():
    # the simulated PX4 on the ground (SIM_LANDED 1) and disarmed: it reports landed, so no arm command
    sent: list[tuple[float, bytes]] = []
    seen_armed: list[bool] = []
    flight = fly_cores(
        "px4",
        ["autopilot.thrust=0.6"],
        duration_s=5.0,
        vehicle_params={"SIM_LANDED": 1},
        sent=sent,
        observe=lambda v, _d, _t: seen_armed.append(v.armed),
    )
    msgs = _sent_of(sent)
    arms = [m for _, m in msgs if m.get_type() == "COMMAND_LONG" and m.command == 400]
    modes = [m for _, m in msgs if m.get_type() == "COMMAND_LONG" and m.command == 176]
    texts = [m.text for _, m in msgs if m.get_type() == "STATUSTEXT"]
    thrusts = [float(m.thrust) for _, m in msgs if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert not arms and not modes and not seen_armed and not flight.engaged
    assert sum("not arming" in t for t in texts) == 1, texts
    assert len(thrusts) > 100 and set(thrusts) == {0.0}


@pytest.mark.loopback
@pytest.mark.timeout(120)
def test_engage_on_the_ground_already_armed_flies_the_mode_with_thrust_0_and_sends_no_arm():
    sent: list[tuple[float, bytes]] = []
    flight = fly_cores(
        "px4",
        ["autopilot.thrust=0.6"],
        duration_s=5.0,
        vehicle_params={"SIM_LANDED": 1},
        events={0.5: _pilot_arms},
        sent=sent,
    )
    msgs = _sent_of(sent)
    assert flight.engaged
    assert not [m for _, m in msgs if m.get_type() == "COMMAND_LONG" and m.command == 400]
    assert not any("not arming" in m.text for _, m in msgs if m.get_type() == "STATUSTEXT")
    thrusts = [float(m.thrust) for _, m in msgs if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert len(thrusts) > 100 and set(thrusts) == {0.0}


def test_the_px4_personality_reports_its_landed_state_armed_or_not():
    from sim.plants.kinematic import KinematicAircraft, KinematicAircraftConfig

    vehicle = VehicleCore(
        VehicleConfig(autopilot="px4", companion_url="udpin:127.0.0.1:0", gcs_url=None),
        KinematicAircraft(KinematicAircraftConfig()),
        wall_clock_unix=lambda: 1.7e9,
    )
    rx = MavCodec(1, 191)

    def landed_states(t0: float) -> list[int]:
        out = []
        for k in range(300):  # 3 s: EXTENDED_SYS_STATE streams at ≥ 1 Hz by default
            t = t0 + 0.01 * k
            out += [
                m.landed_state
                for o in vehicle.service(boot_s=t, wall_s=t)
                for m in rx.decode(o.frame)
                if m.get_type() == "EXTENDED_SYS_STATE"
            ]
        return out

    assert set(landed_states(0.0)) == {2}  # SIM_LANDED 0: the air start, in the air before arming
    vehicle.params.set("SIM_LANDED", 1)
    assert set(landed_states(3.0)) == {1}  # on the ground
    _pilot_arms(vehicle)
    assert vehicle.armed and set(landed_states(6.0)) == {1}  # armed, still on the ground
