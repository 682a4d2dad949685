"""Tests for fcbridge.daemon.telemetry_sync: lockstep triplets, time_boot_ms on the daemon's clock, the IMU messages."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcbridge.daemon.telemetry_sync import (
    BootClock,
    LatestSamples,
    TripletSync,
    decode_telemetry,
    imu_load_factor_from_wire,
)
from fcbridge.link.drops import WireValueError

WRAP = 1 << 32


def _set(t_ms: int) -> list:
    return [
        mavlink.MAVLink_attitude_message(t_ms, 0.1, 0.05, 0.2, 0, 0, 0),
        mavlink.MAVLink_global_position_int_message(t_ms, 0, 0, 0, 0, 2500, 0, 0, 0),
        mavlink.MAVLink_scaled_imu_message(t_ms, 0, 0, -1000, 0, 0, 0, 0, 0, 0),
    ]


def test_a_complete_set_is_acted_on_once_and_duplicates_are_counted():
    sync = TripletSync()
    done = [sync.offer(m.get_type(), decode_telemetry(m)) for m in _set(1000)]
    assert done[:2] == [None, None] and done[2] is not None and done[2].time_boot_ms == 1000
    again = [sync.offer(m.get_type(), decode_telemetry(m)) for m in _set(1000)]
    assert again == [None, None, None] and sync.stale_sets == 3


def test_a_set_after_a_reboot_starts_afresh():
    sync = TripletSync()
    for m in _set(500_000):
        sync.offer(m.get_type(), decode_telemetry(m))
    done = [sync.offer(m.get_type(), decode_telemetry(m)) for m in _set(100)]  # more than a minute back
    assert done[2] is not None and sync.stale_sets == 0


def _offer_set(sync: TripletSync, t_ms: int):
    return [sync.offer(m.get_type(), decode_telemetry(m)) for m in _set(t_ms)][2]


def test_a_jump_back_beyond_the_reboot_jump_is_a_restart_and_a_shorter_one_a_late_copy():
    sync = TripletSync(reboot_jump_s=1.0)
    assert _offer_set(sync, 8_000) is not None
    assert _offer_set(sync, 7_500) is None and sync.stale_sets == 3  # half a second late: a reordered copy
    st = _offer_set(sync, 200)  # a simulator restarted 8 s into its clock: its clock starts again
    assert st is not None and st.restarted and sync.restarts == 1
    nxt = _offer_set(sync, 210)
    assert nxt is not None and not nxt.restarted


def test_after_a_link_loss_any_step_back_is_a_restart_and_a_step_forward_continues():
    sync = TripletSync(reboot_jump_s=1.0)
    _offer_set(sync, 8_000)
    sync.forget()
    st = _offer_set(sync, 7_990)  # within the late-copy window, but no copy outlives the silence
    assert st is not None and st.restarted and sync.stale_sets == 0
    sync.forget()
    on = _offer_set(sync, 12_000)  # the same vehicle, its clock running on through the silence
    assert on is not None and not on.restarted
    assert _offer_set(sync, 11_990) is None and sync.stale_sets == 3  # the silence is over: a late copy again


@pytest.mark.parametrize("latency_seed", [0, 1, 2])
def test_jittered_arrivals_map_to_the_send_times_within_the_least_latency(latency_seed):
    rng = np.random.default_rng(latency_seed)
    clock = BootClock()
    offset = 1000.0 - 5.0  # daemon time 1000 s at boot time 5 s
    errs = []
    for k in range(500):
        boot_ms = 5000 + 20 * k
        sent = offset + boot_ms / 1000.0
        s = clock.map(boot_ms, sent + float(rng.uniform(0.002, 0.030)))  # 2–30 ms of transport jitter
        errs.append(s.time_s - sent)
    # after a few samples the mapping keeps the least latency seen: the jitter does not move it
    assert max(abs(e) for e in errs[50:]) < 0.004
    assert np.ptp(errs[50:]) < 0.002


def test_the_32_bit_wrap_is_unwrapped_and_not_taken_for_a_reboot():
    clock = BootClock()
    t = [clock.map((WRAP - 40 + 20 * k) % WRAP, 100.0 + 0.02 * k) for k in range(6)]
    assert all(not s.rebooted for s in t) and clock.wraps == 1
    assert np.allclose(np.diff([s.time_s for s in t]), 0.02)


def test_a_late_copy_from_before_the_wrap_maps_before_it():
    clock = BootClock()
    clock.map(WRAP - 20, 100.0)
    after = clock.map(10, 100.03)
    late = clock.map(WRAP - 10, 100.04)
    assert late.time_s < after.time_s and not late.rebooted and clock.wraps == 1


def test_a_jump_back_beyond_the_threshold_is_a_reboot_and_small_steps_back_are_reordering():
    clock = BootClock(reboot_jump_s=1.0)
    clock.map(600_000, 50.0)
    reordered = clock.map(599_700, 50.01)
    assert not reordered.rebooted and reordered.time_s < 50.0
    rb = clock.map(300, 52.0)
    assert rb.rebooted and clock.reboots == 1
    assert clock.map(320, 52.02).time_s == pytest.approx(52.02, abs=1e-9)


def test_boot_clock_rejects_bad_settings():
    with pytest.raises(ValueError, match="reboot_jump_s"):
        BootClock(reboot_jump_s=0.0)
    with pytest.raises(ValueError, match="drift"):
        BootClock(drift=-1.0)


def test_target_stamps_are_the_autopilots_time_for_a_daemon_time():
    clock = BootClock()
    clock.map(WRAP - 5, 10.0)
    assert clock.to_boot_ms(10.010) == 5  # wraps like time_boot_ms


@pytest.mark.parametrize(
    ("msg", "nz"),
    [
        (mavlink.MAVLink_scaled_imu_message(1, 0, 0, -1500, 0, 0, 0, 0, 0, 0), 1.5),
        (mavlink.MAVLink_raw_imu_message(2_000_000, 0, 0, -1200, 0, 0, 0, 0, 0, 0), 1.2),  # ArduPilot SITL: milli-g
        (mavlink.MAVLink_highres_imu_message(3_000_000, 0, 0, -2 * 9.80665, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0), 2.0),
    ],
)
def test_the_load_factor_comes_from_whichever_imu_message_arrives(msg, nz):
    s = imu_load_factor_from_wire(msg)
    assert s.load_factor == pytest.approx(nz)
    assert s.time_boot_ms in (1, 2000, 3000)


def test_a_non_finite_highres_acceleration_is_a_wire_error():
    msg = mavlink.MAVLink_highres_imu_message(1, 0, 0, math.nan, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    with pytest.raises(WireValueError):
        imu_load_factor_from_wire(msg)


def test_latest_samples_keep_the_newest_and_say_what_is_stale():
    s = LatestSamples()
    att = decode_telemetry(_set(1)[0])
    pos = decode_telemetry(_set(1)[1])
    assert s.offer(att, 10.0) and s.offer(pos, 10.1)
    assert not s.offer(att, 9.9)  # reordered: older than the one kept
    assert s.stale(10.2, 0.3) is None
    assert s.stale(10.35, 0.3) == "attitude"
    assert s.stale(11.0, 0.3) == "attitude and velocity"
    assert s.load_factor == 1.0  # no IMU yet: level flight
