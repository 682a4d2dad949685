"""Tests for fcbridge.daemon.core: the socket-free daemon driven with bytes and a fake clock against scripted autopilots."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.config import load_config
from fcbridge.daemon.core import DaemonCore
from fcbridge.daemon.loop import ControllerDaemon
from fcbridge.daemon.options import DaemonOptions
from fcbridge.daemon.profiles.ardupilot import TYPE_MASK_ANGLES_ONLY
from fcbridge.daemon.profiles.px4 import TYPE_MASK_ATTITUDE_THRUST
from fcbridge.link.framing import MavCodec
from fcbridge.link.geometry import euler_from_quaternion
from support.fakes import CaptureLink
from support.mavlink_peer import PeerConfig, ScriptedAutopilot, run_session

WALL = 1.7e9  # a fixed wall clock: MAVLink signing and tlogs only


def _config(*extra: str):
    # the acceptance scenario: a turn away from the references (χ0 60°, γ0 8°, φ0 20°) back to (0, 0)
    return load_config(
        None, ["scenario.course0_deg=60", "scenario.flight_path0_deg=8", "scenario.roll0_deg=20", *extra]
    )


def _core(config=None, **opts) -> DaemonCore:
    o = {"autopilot": "auto", "system_id": None, "auto_engage": True, "enforce_solve_budget": False}
    o.update(opts)
    return DaemonCore(config or _config(), DaemonOptions(**o), wall_clock=lambda: WALL)


# Session lengths: the fake-clock sessions are deterministic; measured, the last excursion beyond 2° / 1° is at
# 9.0 s (PX4), 10.1–10.2 s (ArduPlane, with 20 % loss, across the time_boot_ms wrap, around a stale hold) and
# 12.3 s (around a 2 s link loss), so each flight ends ≥ 1.7 s after that plus the 5 s hold checked.
def _held_within(session, last_s: float, chi_deg: float, gamma_deg: float) -> tuple[float, float]:
    h = np.array(session.peer.history)
    tail = h[h[:, 0] >= h[-1, 0] - last_s]
    chi, gamma = np.degrees(np.abs(tail[:, 1])).max(), np.degrees(np.abs(tail[:, 2])).max()
    assert chi < chi_deg and gamma < gamma_deg, (chi, gamma, session.texts[-10:])
    return chi, gamma


def _targets(session):
    return [m for _, m in session.daemon_frames if m.get_type() == "SET_ATTITUDE_TARGET"]


def _commands(peer, command: int) -> list[tuple[float, tuple]]:
    return [(t, d) for t, k, d in peer.log if k == "command" and d[0] == command]


# -- the injected clock --------------------------------------------------------------------------------
def test_engagement_time_is_read_from_the_injected_clock_not_perf_counter():
    now = [5000.0]
    d = ControllerDaemon(
        _config(), DaemonOptions(auto_engage=True), clock=lambda: now[0], wall_clock=lambda: WALL, link=CaptureLink()
    )
    veh = MavCodec(1, 1)
    m = veh.mav
    for k in range(5):
        now[0] += 0.01
        t = 1000 + 10 * k
        d.process_datagram(veh.encode(m.heartbeat_encode(1, 3, 129 | 64 | 8, 15, 4)))
        for msg in (
            m.attitude_encode(t, 0.3, 0.1, 0.2, 0, 0, 0),
            m.global_position_int_encode(t, 0, 0, 100000, 100000, 2400, 600, -300, 0),
            m.scaled_imu_encode(t, 0, 0, -1000, 0, 0, 0, 0, 0, 0),
        ):
            d.process_datagram(veh.encode(msg))
    assert d.engaged_wall_s == pytest.approx(5000.01)
    assert d.record.count == 5  # one tick per complete set, the engaging one included
    d.close()


# -- asynchronous telemetry ----------------------------------------------------------------------------
@pytest.mark.loopback
def test_an_ardupilot_like_peer_is_detected_asked_for_streams_and_flown_to_the_references():
    peer = ScriptedAutopilot(PeerConfig(autopilot="ardupilot", armed=False))
    s = run_session(_core(), peer, 17.0)
    assert s.core.profile.name == "ardupilot" and not s.core.lockstep
    # streams asked for with SET_MESSAGE_INTERVAL at the configured 25 Hz and measured
    asked = {int(d[1]) for _, d in _commands(peer, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)}
    assert asked == {
        mavlink.MAVLINK_MSG_ID_ATTITUDE,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink.MAVLINK_MSG_ID_RAW_IMU,
        mavlink.MAVLINK_MSG_ID_VFR_HUD,  # the stall guard's airspeed
    }
    assert min(s.core.streams.rates(peer.t).values()) > 20.0
    # GUIDED with DO_SET_MODE, then armed; never disarmed
    assert any(int(d[2]) == 15 for _, d in _commands(peer, mavlink.MAV_CMD_DO_SET_MODE))
    assert all(d[1] == 1.0 for _, d in _commands(peer, mavlink.MAV_CMD_COMPONENT_ARM_DISARM))
    # angles only: roll and pitch in q, rates and thrust ignored; the pitch target moves
    tg = _targets(s)
    assert all(m.type_mask == TYPE_MASK_ANGLES_ONLY for m in tg)
    pitches = [euler_from_quaternion(m.q)[1] for m in tg]
    assert np.ptp(pitches) > math.radians(2)
    # the roll target respects the autopilot's LIM_ROLL_CD (45°), read at link-up
    assert max(abs(euler_from_quaternion(m.q)[0]) for m in tg) <= math.radians(45) + 1e-6
    _held_within(s, 5.0, 2.0, 1.0)


@pytest.mark.loopback
def test_the_control_tick_runs_at_the_configured_rate_on_the_daemons_clock():
    peer = ScriptedAutopilot(PeerConfig(autopilot="ardupilot", armed=False))
    core = _core()
    run_session(core, peer, 8.0)
    t = np.array([tt for tt, m in peer.targets if m.type_mask == TYPE_MASK_ANGLES_ONLY])
    t = t[t > t[0] + 3.0]
    assert np.median(np.diff(t)) == pytest.approx(core.config.scenario.dt_s, abs=0.0021)
    assert core.record.count > 400


@pytest.mark.loopback
def test_with_a_fifth_of_the_telemetry_lost_it_still_converges():
    peer = ScriptedAutopilot(PeerConfig(autopilot="ardupilot", armed=False, telemetry_loss=0.2, seed=3))
    s = run_session(_core(), peer, 17.0)
    _held_within(s, 5.0, 2.0, 1.0)


@pytest.mark.loopback
def test_a_px4_like_peer_gets_the_setpoint_stream_before_offboard_and_attitude_with_thrust():
    peer = ScriptedAutopilot(PeerConfig(autopilot="px4", armed=False, initial_mode=3 << 16))
    s = run_session(_core(_config("autopilot.thrust=0.6")), peer, 16.0)
    assert s.core.profile.name == "px4"
    first_target = peer.targets[0][0]
    offboard = [t for t, d in _commands(peer, mavlink.MAV_CMD_DO_SET_MODE) if int(d[2]) == 6]
    assert offboard and offboard[0] >= first_target + 1.0 - 1e-9 and peer.offboard_refused == 0
    tg = _targets(s)
    assert all(m.type_mask == TYPE_MASK_ATTITUDE_THRUST for m in tg)
    # thrust 0 until the first EXTENDED_SYS_STATE says in the air, the configured thrust from then on
    thrusts = [round(m.thrust, 6) for m in tg]
    k = thrusts.index(0.6)
    assert set(thrusts[:k]) <= {0.0} and set(thrusts[k:]) == {0.6} and k < len(thrusts) // 10
    # the stream never pauses for more than 0.5 s once started (PX4 needs > 2 Hz)
    times = np.array([t for t, _ in peer.targets])
    assert np.diff(times).max() < 0.5
    _held_within(s, 5.0, 2.0, 1.0)


@pytest.mark.loopback
def test_stale_telemetry_holds_says_so_and_resumes_bumpless():
    def silence(peer, now):
        peer.cfg.telemetry_loss = 1.0

    def speak(peer, now):
        peer.cfg.telemetry_loss = 0.0

    peer = ScriptedAutopilot(PeerConfig(autopilot="ardupilot", armed=False))
    s = run_session(_core(), peer, 21.0, events={10.0: silence, 11.5: speak})
    assert any("stale: holding" in txt for _, txt in s.texts)
    # while stale only the hold's wings-level target goes out (from stale_after_s after the silence)
    t0 = 1000.0
    held = [m for t, m in peer.targets if t0 + 10.0 + 0.3 + 0.05 < t < t0 + 11.5]
    assert held and all(list(m.q) == [1.0, 0.0, 0.0, 0.0] for m in held)
    assert s.core.stale_holds > 0
    assert any("re-engaged" in txt for t, txt in s.texts if t > t0 + 11.5)
    _held_within(s, 5.0, 2.0, 1.0)


@pytest.mark.loopback
def test_after_a_link_loss_the_daemon_waits_for_the_vehicle_and_re_engages_bumpless():
    def cut(peer, now):
        peer.silent = True

    def restore(peer, now):
        peer.silent = False

    peer = ScriptedAutopilot(PeerConfig(autopilot="ardupilot", armed=False))
    # 1.5 s: shorter than the stale hold (autopilot.hold_s), after which the daemon would hand over for good
    s = run_session(_core(), peer, 20.0, events={8.0: cut, 9.5: restore})
    assert s.exit_reason is None and s.core.link_losses == 1
    after = [txt for t, txt in s.texts if t > 1009.5]
    assert "FCB: link to vehicle up" in after and any("re-engaged" in txt for txt in after)
    _held_within(s, 5.0, 2.0, 1.0)


@pytest.mark.loopback
def test_an_autopilot_reboot_is_detected_and_the_streams_are_requested_again():
    peer = ScriptedAutopilot(PeerConfig(autopilot="ardupilot", armed=False))
    s = run_session(_core(), peer, 14.0, events={8.0: lambda p, now: p.reboot(now)})
    t_reboot = next(t for t, k, _ in peer.log if k == "reboot")
    again = [t for t, _ in _commands(peer, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL) if t > t_reboot]
    assert len(again) >= 3 and again[0] - t_reboot < 1.0
    assert any("rebooted" in txt for _, txt in s.texts) and s.core.reboots == 1
    assert min(s.core.streams.rates(peer.t).values()) > 20.0


@pytest.mark.loopback
def test_time_boot_ms_wrapping_around_mid_flight_is_flown_through():
    peer = ScriptedAutopilot(PeerConfig(autopilot="ardupilot", armed=False, boot_ms0=(1 << 32) - 6_000))
    s = run_session(_core(), peer, 17.0)
    assert s.core.source.boot_clock.wraps == 1 and s.core.reboots == 0
    _held_within(s, 5.0, 2.0, 1.0)


# -- stream set-up -------------------------------------------------------------------------------------
@pytest.mark.loopback
def test_a_refused_set_message_interval_falls_back_to_request_data_stream():
    peer = ScriptedAutopilot(PeerConfig(autopilot="ardupilot", armed=False, refuse_set_message_interval=True))
    s = run_session(_core(), peer, 8.0)
    groups = {d[0] for _, k, d in peer.log if k == "request_data_stream"}
    assert {
        mavlink.MAV_DATA_STREAM_EXTRA1,
        mavlink.MAV_DATA_STREAM_POSITION,
        mavlink.MAV_DATA_STREAM_RAW_SENSORS,
    } <= groups
    assert s.core.streams.fell_back and s.core.streams.refusals >= 1
    assert min(s.core.streams.rates(peer.t).values()) > 20.0


@pytest.mark.loopback
def test_rates_below_what_the_controller_needs_are_warned_about():
    peer = ScriptedAutopilot(PeerConfig(autopilot="ardupilot", armed=False, ignore_rate_requests=True))
    s = run_session(_core(), peer, 9.0)
    warned = [txt for _, txt in s.texts if "Hz needed" in txt]
    assert any(txt.startswith("FCB: ATTITUDE 4") for txt in warned), s.texts


# -- exit ----------------------------------------------------------------------------------------------
def test_on_exit_the_vehicle_is_put_back_in_the_mode_it_had_and_never_disarmed():
    peer = ScriptedAutopilot(PeerConfig(autopilot="ardupilot", armed=True, initial_mode=5))
    core = _core()
    run_session(core, peer, 6.0)
    assert peer.mode == 15
    core.shutdown()
    for frames in core.take_outgoing():
        peer.receive(b"".join(frames), 2000.0)
    assert peer.mode == 5 and peer.armed
    assert not any(d[1] == 0.0 for _, d in _commands(peer, mavlink.MAV_CMD_COMPONENT_ARM_DISARM))


def test_a_configured_exit_mode_is_used_instead():
    peer = ScriptedAutopilot(PeerConfig(autopilot="ardupilot", armed=True, initial_mode=5))
    core = _core(_config("autopilot.exit_mode=11"))  # RTL
    run_session(core, peer, 6.0)
    core.shutdown()
    texts = []
    for frames in core.take_outgoing():
        for m in MavCodec(255, 190).decode(b"".join(frames)):
            if m.get_type() == "STATUSTEXT":
                texts.append(m.text)
        peer.receive(b"".join(frames), 2000.0)
    assert peer.mode == 11 and any("set to RTL" in t for t in texts)


# -- shared links --------------------------------------------------------------------------------------
class _Gcs:
    """A ground station on the same link: its HEARTBEAT (MAV_AUTOPILOT_INVALID) comes first."""

    def __init__(self) -> None:
        self.codec, self.next = MavCodec(255, 190), 0.0

    def step(self, now):
        if now < self.next:
            return []
        self.next = now + 1.0
        return [
            (
                now,
                self.codec.encode(
                    mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)
                ),
            )
        ]

    def receive(self, data, now):
        return []


@pytest.mark.loopback
def test_on_a_shared_link_the_first_autopilot_is_flown_and_other_vehicles_are_ignored():
    ours = ScriptedAutopilot(PeerConfig(autopilot="ardupilot", armed=False, system_id=3, seed=5))
    # another vehicle heard later, at other angles, with its own telemetry on the same link
    other = ScriptedAutopilot(
        PeerConfig(autopilot="ardupilot", armed=False, system_id=7, seed=6, course0_deg=-120, flight_path0_deg=-5)
    )
    other.next_hb = 0.5
    s = run_session(_core(), ours, 22.0, others=(_Gcs(), other))
    core = s.core
    assert (core.target_system, core.target_component) == (3, 1)
    assert core.codec.system_id == 3 and core.codec.component_id == 191
    assert core.foreign_ignored > 100
    assert all(m.target_system == 3 for m in _targets(s))
    assert other.mode != 15 and not other.targets  # nothing reached the other vehicle
    _held_within(s, 5.0, 2.0, 1.0)


@pytest.mark.loopback
def test_an_explicit_target_system_is_flown_even_when_another_speaks_first():
    first = ScriptedAutopilot(PeerConfig(autopilot="ardupilot", armed=False, system_id=3, seed=5))
    wanted = ScriptedAutopilot(PeerConfig(autopilot="ardupilot", armed=False, system_id=7, seed=6))
    wanted.next_hb = 0.3
    s = run_session(_core(system_id=7), first, 8.0, others=(wanted,))
    assert s.core.codec.system_id == 7 and wanted.mode == 15 and first.mode != 15


# -- fcbridge's own simulator keeps lockstep -----------------------------------------------------------
def test_auto_detection_keeps_lockstep_for_a_peer_that_stamps_sets_with_one_time():
    core = _core()
    veh = MavCodec(1, 1)
    m = veh.mav
    core.receive(veh.encode(m.heartbeat_encode(1, 3, 129, 0, 4)), 10.0)
    for msg in _set_msgs(m, 1000):
        core.receive(veh.encode(msg), 10.01)
    assert core.profile.name == "fcbridge" and core.lockstep


def test_a_simulator_restarted_after_a_link_loss_is_heard_at_once_not_taken_for_late_copies():
    # its clock starts at 0 again within a minute of the old session's last set: the daemon ignored its sets
    # (and stayed in STREAMS) until the new clock passed the old stamps
    from fcbridge.daemon.phase import Phase

    core = _core(autopilot="fcbridge")
    veh = MavCodec(1, 1)
    m = veh.mav

    def fly(t0_ms: int, now: float, seconds: float) -> float:
        core.receive(veh.encode(m.heartbeat_encode(1, 3, 129, 0, 4)), now)
        for k in range(int(seconds * 100)):
            for msg in _set_msgs(m, t0_ms + 10 * k):
                core.receive(veh.encode(msg), now)
            core.poll(now)
            now += 0.01
        return now

    now = fly(1000, 10.0, 3.0)
    assert core.phase is Phase.READY and core.source.triplets.last_set_ms == 3990
    core.poll(now + 2.0)  # silence: the link is lost
    assert core.phase is Phase.WAITING and core.link_losses == 1
    fly(100, now + 2.5, 0.5)  # the restarted simulator, its clock at 0.1 s
    assert core.phase is Phase.READY and core.source.triplets.last_set_ms == 590
    assert core.source.triplets.stale_sets == 0


def test_a_command_to_the_daemon_long_or_int_is_answered_unsupported_and_one_to_the_autopilot_is_not():
    # unanswered, a ground station (MAVSDK sends COMMAND_INT) retries and times out
    core = _core(autopilot="fcbridge")
    veh, gcs = MavCodec(1, 1), MavCodec(255, 190)
    core.receive(veh.encode(veh.mav.heartbeat_encode(1, 3, 129, 0, 4)), 10.0)
    core.take_outgoing()
    cmd = mavlink.MAV_CMD_REQUEST_MESSAGE
    core.receive(gcs.encode(gcs.mav.command_long_encode(1, 191, cmd, 0, 148, 0, 0, 0, 0, 0, 0)), 10.1)
    core.receive(gcs.encode(gcs.mav.command_int_encode(1, 191, 0, cmd, 0, 0, 148, 0, 0, 0, 0, 0, 0)), 10.2)
    core.receive(gcs.encode(gcs.mav.command_int_encode(1, 1, 0, cmd, 0, 0, 148, 0, 0, 0, 0, 0, 0)), 10.3)
    rx = MavCodec(9, 9)
    acks = [m for frames in core.take_outgoing() for m in rx.decode(b"".join(frames)) if m.get_type() == "COMMAND_ACK"]
    assert [(a.command, a.result, a.target_system, a.target_component) for a in acks] == [
        (cmd, mavlink.MAV_RESULT_UNSUPPORTED, 255, 190)
    ] * 2


def _set_msgs(m, t):
    return (
        m.attitude_encode(t, 0.3, 0.1, 0.2, 0, 0, 0),
        m.global_position_int_encode(t, 0, 0, 100000, 100000, 2400, 600, -300, 0),
        m.scaled_imu_encode(t, 0, 0, -1000, 0, 0, 0, 0, 0, 0),
    )


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_engagement_waits_for_telemetry_sampled_after_the_vehicle_armed(seed):
    # the vehicle reports a level attitude until armed (as our simulator does); a tick between the arm ACK
    # and the next ATTITUDE must not start the controller from that parked attitude
    peer = ScriptedAutopilot(PeerConfig(autopilot="ardupilot", armed=False, parked_until_armed=True, seed=seed))
    s = run_session(_core(), peer, 4.0)
    engaged = [t for t, text in s.texts if text.startswith("FCB: engaged")]
    assert engaged, s.texts
    first = [m for t, m in s.daemon_frames if t >= engaged[0] and m.get_type() == "SET_ATTITUDE_TARGET"][0]
    roll, pitch, _ = euler_from_quaternion(first.q)
    # bumpless from the armed aircraft: φ0 = 20° (rolling out towards level at 1/0.4 s once engaged, so a
    # sample or two later ≈ 16–20°), θ0 = γ0 + incidence ≈ 11.6°; the parked sample would give 0°, 0°
    assert 12.0 < math.degrees(roll) <= 20.0 + 1e-6
    assert math.degrees(pitch) > 6.0


def test_a_repeated_param_request_list_is_answered_once_per_interval_and_counted():
    # every value answers a PARAM_REQUEST_LIST: a ground station repeating it (or a hostile one) must not fill
    # the link the targets share; the values sent reach every ground station on the link anyway
    now = [100.0]
    d = ControllerDaemon(
        _config(), DaemonOptions(auto_engage=False), clock=lambda: now[0], wall_clock=lambda: WALL, link=CaptureLink()
    )
    gcs = MavCodec(255, 190)
    count = len(d.core.gcs.params.values())

    def values_after(request_at: float) -> int:
        now[0] = request_at
        d.link.sent.clear()
        d.process_datagram(gcs.encode(gcs.mav.param_request_list_encode(1, 191)))
        frames = [m for data in d.link.sent for m in MavCodec(1, 1).decode(data)]
        return sum(m.get_type() == "PARAM_VALUE" for m in frames)

    interval = d.core.gcs.LIST_INTERVAL_S
    assert values_after(100.0) == count  # the first: every value
    assert [values_after(100.0 + k * interval / 10) for k in range(1, 10)] == [0] * 9  # repeats within it: none
    assert values_after(100.0 + interval) == count  # the next interval: every value again
    assert d.faults()["param_list_repeats"] == 9
    d.close()
