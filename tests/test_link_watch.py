"""Tests for fcbridge.daemon.link_watch: when a silent vehicle counts as lost."""

from fcbridge.daemon.link_watch import LinkWatch
from fcbridge.link.constants import HEARTBEAT_GRACE_S


def _silent_until_lost(w: LinkWatch, last: float, step: float = 0.01) -> float:
    t = last
    while not w.timed_out(t):
        t += step
    return t - last


def test_a_vehicle_at_25_hz_is_lost_after_the_link_timeout():
    w = LinkWatch(heartbeat_wait_s=10.0, link_timeout_s=0.5)
    for k in range(50):
        w.heard(k * 0.04, attitude=True)
    assert 0.5 <= _silent_until_lost(w, 49 * 0.04) < 0.52


def test_a_vehicle_at_1_hz_is_not_lost_between_its_messages_but_after_two_periods():
    w = LinkWatch(heartbeat_wait_s=10.0, link_timeout_s=0.5)
    for k in range(10):
        w.heard(float(k), attitude=True)
        w.heard(k + 0.001)  # the rest of the second's burst
        assert not any(w.timed_out(k + 0.01 * j) for j in range(1, 100))
    assert 2.0 <= _silent_until_lost(w, 9.001) < 2.02


def test_before_any_attitude_the_heartbeat_sets_the_pace_and_the_stretch_is_capped():
    w = LinkWatch(heartbeat_wait_s=10.0, link_timeout_s=0.5)
    w.heard(0.0)  # a HEARTBEAT
    assert not w.timed_out(1.5)
    assert w.timed_out(2.01)
    w.heard(3.0, attitude=True)
    w.heard(13.0, attitude=True)  # a 10 s gap: at most HEARTBEAT_GRACE_S, never longer
    assert _silent_until_lost(w, 13.0) <= HEARTBEAT_GRACE_S + 0.02
    slow = LinkWatch(heartbeat_wait_s=10.0, link_timeout_s=5.0)  # a configured timeout above the cap stands
    slow.heard(0.0, attitude=True)
    assert not slow.timed_out(4.9) and slow.timed_out(5.01)
