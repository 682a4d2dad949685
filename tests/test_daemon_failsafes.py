"""Tests for fcbridge.daemon.engagement against scripted autopilots: the autopilot's own failsafes win over the daemon.

An autopilot that leaves the engaged mode by its own (or anyone else's) hand gets no mode command from
the daemon afterwards, neither a re-engagement nor on exit; a mode the daemon did not set is never an
engagement; ArduPlane's guided fence recovery forbids engaging; the exit never goes to a manual mode.
"""

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.config import ConfigError, load_config
from fcbridge.daemon.core import DaemonCore
from fcbridge.daemon.options import DaemonOptions
from support.mavlink_peer import PeerConfig, ScriptedAutopilot, run_session

pytestmark = pytest.mark.loopback  # the sessions fly more than a unit test's ticks

WALL = 1.7e9
RTL = {"ardupilot": 11, "px4": (4 << 16) | (5 << 24)}
START = {"ardupilot": 5, "px4": 3 << 16}  # FBWA / POSCTL


def _core(*sets: str, **opts) -> DaemonCore:
    o = {"autopilot": "auto", "system_id": None, "auto_engage": True, "enforce_solve_budget": False}
    o.update(opts)
    return DaemonCore(load_config(None, list(sets)), DaemonOptions(**o), wall_clock=lambda: WALL)


def _mode_commands(peer, after: float = -1.0) -> list[float]:
    return [t for t, k, d in peer.log if k == "command" and d[0] == mavlink.MAV_CMD_DO_SET_MODE and t > after]


def _set(times: list[float], **state):
    """An event that sets the peer's attributes (its mode, armed, ...) and notes when it struck in ``times``."""

    def event(p, now):
        for k, v in state.items():
            setattr(p, k, now if v == "now" else v)
        times.append(now)

    return event


def _shutdown_into(core, peer) -> None:
    core.shutdown()
    for frames in core.take_outgoing():
        peer.receive(b"".join(frames), peer.t or 0.0)


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_an_autopilot_failsafe_to_rtl_gets_no_mode_command_afterwards_nor_on_exit(autopilot):
    peer = ScriptedAutopilot(PeerConfig(autopilot=autopilot, armed=True, initial_mode=START[autopilot]))
    core = _core()
    failsafe_at: list[float] = []
    s = run_session(core, peer, 12.0, events={7.0: _set(failsafe_at, mode=RTL[autopilot])})
    assert core.engaged_at_s is not None and failsafe_at  # it flew, then the failsafe struck
    assert _mode_commands(peer, after=failsafe_at[0]) == []
    assert peer.mode == RTL[autopilot]
    assert any("released" in txt for _, txt in s.texts), s.texts[-5:]
    _shutdown_into(core, peer)
    assert _mode_commands(peer, after=failsafe_at[0]) == [] and peer.mode == RTL[autopilot]


def _arm_commands(peer, after: float = -1.0) -> list[float]:
    return [t for t, k, d in peer.log if k == "command" and d[0] == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and t > after]


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_a_disarm_by_anyone_else_is_never_followed_by_an_arm_command(autopilot):
    # a ground station's disarm in flight (MAVSDK's action.disarm on fcbridge's simulator): the daemon used to
    # arm the vehicle again within a retry period
    peer = ScriptedAutopilot(PeerConfig(autopilot=autopilot, armed=True, initial_mode=START[autopilot]))
    core = _core()
    disarmed_at: list[float] = []
    s = run_session(core, peer, 12.0, events={6.0: _set(disarmed_at, armed=False)})
    assert core.engaged_at_s is not None and disarmed_at and not peer.armed
    assert [txt for _, txt in s.texts if "disarmed" in txt] == ["FCB: disarmed: released, no arm or mode cmds"]
    assert _arm_commands(peer, after=disarmed_at[0]) == [] and _mode_commands(peer, after=disarmed_at[0]) == []
    assert core.engagement.released and not core.engagement.engaged


def test_a_disarmed_heartbeat_out_of_place_does_not_release_but_is_never_answered_by_arming():
    # one HEARTBEAT that says disarmed between armed ones (a glitch, or forged on an unsigned link): the daemon
    # flies on once the vehicle says armed again, and it sent no arm command meanwhile
    peer = ScriptedAutopilot(PeerConfig(autopilot="ardupilot", armed=True, initial_mode=START["ardupilot"]))
    core = _core()
    sent_at: list[float] = []  # each state in a HEARTBEAT at once (next_hb now)
    events = {6.0: _set(sent_at, armed=False, next_hb="now"), 6.3: _set(sent_at, armed=True, next_hb="now")}
    s = run_session(core, peer, 12.0, events=events)
    assert len(sent_at) == 2 and peer.armed
    assert any("not armed" in txt for t, txt in s.texts if sent_at[0] <= t <= sent_at[1] + 0.1), s.texts
    assert _arm_commands(peer, after=sent_at[0]) == []
    assert not core.engagement.released and core.engagement.engaged


def test_a_guided_the_daemon_did_not_set_is_not_an_engagement():
    # a fence recovery (or a ground station) puts the aircraft in GUIDED; the daemon was not asked to engage
    peer = ScriptedAutopilot(PeerConfig(autopilot="ardupilot", armed=True, initial_mode=5))
    core = _core(auto_engage=False)
    s = run_session(core, peer, 8.0, events={3.0: lambda p, now: setattr(p, "mode", 15)})
    assert peer.mode == 15 and core.engaged_at_s is None
    assert not any("engaged" in txt for _, txt in s.texts)
    assert _mode_commands(peer) == []
    assert [txt for _, txt in s.texts if "not the daemon's" in txt] == ["FCB: GUIDED not the daemon's: not flying"]


@pytest.mark.parametrize("autopilot, mode", [("ardupilot", 15), ("px4", 6 << 16)])
def test_the_pilots_return_to_the_daemons_mode_after_a_release_is_told_once_and_not_flown(autopilot, mode):
    # released by the pilot's mode change, then put back in GUIDED / OFFBOARD by hand: the aircraft flies the
    # autopilot's own level hold, and the ground station hears why once
    peer = ScriptedAutopilot(PeerConfig(autopilot=autopilot, armed=True, initial_mode=START[autopilot]))
    core = _core()
    pilot_at: list[float] = []
    events = {6.0: _set(pilot_at, mode=START[autopilot]), 8.0: _set(pilot_at, mode=mode)}
    s = run_session(core, peer, 12.0, events=events)
    assert core.engaged_at_s is not None and len(pilot_at) == 2 and peer.mode == mode
    assert _mode_commands(peer, after=pilot_at[0]) == []
    name = "GUIDED" if autopilot == "ardupilot" else "OFFBOARD"
    texts = [txt for _, txt in s.texts]
    # whole, not cut at STATUSTEXT's 50 characters; the release is the one reason told (the vehicle stayed armed)
    assert f"FCB: in {core.profile.mode_name(START[autopilot])}: released, no mode cmds" in texts
    assert not any("holding" in txt for txt in texts), texts
    assert [txt for txt in texts if "not the daemon's" in txt] == [f"FCB: {name} not the daemon's: not flying"]
    assert not core.engagement.engaged


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_a_manual_mode_and_a_disarm_in_one_heartbeat_is_told_as_the_release_alone(autopilot):
    # the pilot's manual mode and disarm at once (or a vehicle restarted in its start mode): the release is the
    # one reason told; "not armed in GUIDED: holding" after it said the daemon would fly again
    peer = ScriptedAutopilot(PeerConfig(autopilot=autopilot, armed=True, initial_mode=START[autopilot]))
    core = _core()
    at: list[float] = []
    s = run_session(core, peer, 10.0, events={6.0: _set(at, mode=START[autopilot], armed=False, next_hb="now")})
    assert core.engaged_at_s is not None and at and not peer.armed
    texts = [txt for t, txt in s.texts if t >= at[0]]
    assert f"FCB: in {core.profile.mode_name(START[autopilot])}: released, no mode cmds" in texts, texts
    assert not any("holding" in txt for txt in texts), texts
    assert _arm_commands(peer, after=at[0]) == [] and _mode_commands(peer, after=at[0]) == []


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
@pytest.mark.parametrize("change", ["rtl", "disarm"])
def test_a_failsafe_or_a_disarm_during_a_link_loss_is_obeyed_when_the_link_returns(autopilot, change):
    # the daemon forgot the vehicle's state at the link loss and asked for its mode and arming before the first
    # HEARTBEAT after it: a vehicle the pilot had disarmed meanwhile was armed again
    peer = ScriptedAutopilot(PeerConfig(autopilot=autopilot, armed=True, initial_mode=START[autopilot]))
    core = _core()
    at: list[float] = []
    state = {"mode": RTL[autopilot]} if change == "rtl" else {"armed": False}
    events = {6.0: _set(at, silent=True), 6.5: _set(at, **state), 7.5: _set(at, silent=False)}
    s = run_session(core, peer, 11.0, events=events)
    assert core.engaged_at_s is not None and len(at) == 3 and core.link_losses == 1
    assert _arm_commands(peer, after=at[0]) == [] and _mode_commands(peer, after=at[0]) == []
    assert peer.armed == (change == "rtl") and core.engagement.released and not core.engagement.engaged
    texts = [txt for t, txt in s.texts if t >= at[2]]
    assert any("released" in txt for txt in texts), texts
    _shutdown_into(core, peer)
    assert _mode_commands(peer, after=at[0]) == []  # on exit neither


def test_engage_on_any_lets_a_pilots_guided_hand_over():
    peer = ScriptedAutopilot(PeerConfig(autopilot="ardupilot", armed=True, initial_mode=5))
    core = _core("autopilot.engage_on=any", auto_engage=False)
    run_session(core, peer, 8.0, events={3.0: lambda p, now: setattr(p, "mode", 15)})
    assert core.engaged_at_s is not None and _mode_commands(peer) == []


@pytest.mark.parametrize("action, refused", [(6, True), (7, True), (1, False), (0, False)])
def test_a_guided_fence_recovery_forbids_engaging_with_a_clear_message(action, refused):
    peer = ScriptedAutopilot(
        PeerConfig(autopilot="ardupilot", armed=True, initial_mode=5, params={"FENCE_ACTION": action})
    )
    core = _core()
    s = run_session(core, peer, 6.0)
    assert any(d == "FENCE_ACTION" for _, k, d in peer.log if k == "param_read")
    if refused:
        assert _mode_commands(peer) == [] and peer.mode == 5 and core.engaged_at_s is None
        assert any("FENCE_ACTION" in txt and "not engaging" in txt for _, txt in s.texts), s.texts
    else:
        assert peer.mode == 15 and core.engaged_at_s is not None


@pytest.mark.parametrize("autopilot, manual, safe", [("ardupilot", 0, 12), ("px4", 1 << 16, (4 << 16) | (3 << 24))])
def test_the_exit_never_restores_a_manual_mode_but_the_safe_mode(autopilot, manual, safe):
    peer = ScriptedAutopilot(PeerConfig(autopilot=autopilot, armed=True, initial_mode=manual))
    core = _core()
    run_session(core, peer, 6.0)
    assert core.engaged_at_s is not None
    _shutdown_into(core, peer)
    assert peer.mode == safe and peer.armed


def test_the_exit_leaves_the_mode_alone_once_the_vehicle_is_out_of_the_daemons_mode():
    peer = ScriptedAutopilot(PeerConfig(autopilot="ardupilot", armed=True, initial_mode=5))
    core = _core()
    run_session(core, peer, 6.0, events={4.0: lambda p, now: setattr(p, "mode", 12)})  # the pilot: LOITER
    _shutdown_into(core, peer)
    assert peer.mode == 12


@pytest.mark.parametrize(
    "key, value",
    [("engage_on", '"pilot"'), ("engage_on", "3"), ("safe_mode", '"manual"'), ("hold_s", "0"), ("hold_s", "nan")],
)
def test_the_failsafe_settings_refuse_garbage(key, value):
    with pytest.raises(ConfigError, match=f"autopilot.{key}"):
        load_config(None, [f"autopilot.{key}={value}"])


HOLD = {"ardupilot": 12, "px4": (4 << 16) | (3 << 24)}  # LOITER / Hold


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_stale_telemetry_holds_wings_level_then_commands_the_safe_mode_within_the_guided_timeout(autopilot):
    peer = ScriptedAutopilot(PeerConfig(autopilot=autopilot, armed=True, initial_mode=START[autopilot]))
    core = _core("autopilot.hold_s=5")  # longer than ArduPlane's 3 s guided timeout allows: capped
    cut = 8.0
    s = run_session(
        core, peer, 14.0, events={cut: lambda p, now: p.streams.clear()}
    )  # telemetry stops, HEARTBEAT goes on
    t_cut = 1000.0 + cut
    assert core.engaged_at_s is not None and core.engaged_at_s < t_cut
    commands = [t for t in _mode_commands(peer) if t > t_cut]
    assert len(commands) == 1, commands  # the safe mode, once
    t_safe = commands[0]
    limit = 0.8 * 3.0 if autopilot == "ardupilot" else 5.0
    assert peer.mode == HOLD[autopilot]
    if autopilot == "ardupilot":
        assert t_safe - t_cut < 3.0  # inside ArduPlane's guided timeout: it never flies its own way back
    held = [m for t, m in peer.targets if t_cut + 0.5 < t < t_safe]
    assert held and all(list(m.q) == [1.0, 0.0, 0.0, 0.0] for m in held)  # wings level at trim pitch
    assert t_safe - t_cut >= limit - 0.1  # timed from the last fresh sample, just before the cut
    assert not [t for t, _ in peer.targets if t > t_safe + 0.05]  # released: nothing more on the wire
    assert any("commanded" in txt for _, txt in s.texts) and any("wings level" in txt for _, txt in s.texts)
