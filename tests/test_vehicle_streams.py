"""Tests for sim.vehicle.streams: the due schedule as take_due and next_due report it."""

from fcbridge.link.constants import mavlink
from fcbridge.link.params import ParamTable
from sim.vehicle.config import VehicleConfig
from sim.vehicle.links import Link
from sim.vehicle.param_table import vehicle_param_definitions
from sim.vehicle.personalities import personality_for
from sim.vehicle.streams import LockstepPhase, StreamScheduler

_ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE


def _scheduler(lockstep: bool = False) -> StreamScheduler:
    cfg = VehicleConfig(gcs_url=None, lockstep=lockstep)
    personality = personality_for(cfg)
    return StreamScheduler(cfg, ParamTable(vehicle_param_definitions(cfg, personality)), personality)


def _drain(s: StreamScheduler, wall: float, phase: LockstepPhase) -> None:
    s.set_wall(wall)
    s.take_due(phase)


def test_nothing_is_due_before_the_earliest_due_time_and_it_is_due_then():
    s = _scheduler()
    _drain(s, 100.0, LockstepPhase.IDLE)
    t = s.next_due(LockstepPhase.IDLE)
    assert t > 100.0
    s.set_wall(t - 1e-3)
    assert s.take_due(LockstepPhase.IDLE) == []
    s.set_wall(t)
    due = s.take_due(LockstepPhase.IDLE)
    assert due
    assert s.next_due(LockstepPhase.IDLE) > t  # what was taken is rescheduled


def test_next_due_follows_an_interval_change_at_once():
    s = _scheduler()
    _drain(s, 100.0, LockstepPhase.IDLE)
    before = s.next_due(LockstepPhase.IDLE)
    assert before > 100.0
    # a changed interval falls due now (its stagger is 0 for this personality), before anything taken
    s.set_wall(100.0)
    assert s.set_message_interval(Link.COMPANION, float(_ATTITUDE), 1e6) == mavlink.MAV_RESULT_ACCEPTED
    now = s.next_due(LockstepPhase.IDLE)
    assert now == 100.0 < before
    assert (Link.COMPANION, _ATTITUDE) in s.take_due(LockstepPhase.IDLE)
    assert s.next_due(LockstepPhase.IDLE) == before  # ATTITUDE is next due a second later


def test_the_lockstep_phase_decides_whether_the_lockstep_set_is_scheduled():
    s = _scheduler(lockstep=True)
    s.set_wall(100.0)
    assert s.set_message_interval(Link.COMPANION, float(_ATTITUDE), 10_000.0) == mavlink.MAV_RESULT_ACCEPTED
    _drain(s, 100.5, LockstepPhase.FALLBACK)
    # stepping: the lockstep set replaces the stream, so it is never due on its own
    s.set_wall(101.0)
    assert (Link.COMPANION, _ATTITUDE) not in s.take_due(LockstepPhase.STEPPING)
    # flying in real time after a timeout: due again at once, the answer for the other phase not reused
    assert (Link.COMPANION, _ATTITUDE) in s.take_due(LockstepPhase.FALLBACK)
