"""Tests for fcbridge.daemon.phase: the session's transition table."""

from fcbridge.daemon.phase import TRANSITIONS, Event, Phase, PhaseState, transition


def test_a_session_goes_from_waiting_to_engaged_and_back_to_waiting_on_a_link_loss():
    p = Phase.WAITING
    for ev, want in (
        (Event.LINK_UP, Phase.DETECTING),
        (Event.PROFILE_KNOWN, Phase.STREAMS),
        (Event.TELEMETRY, Phase.READY),
        (Event.ENGAGE, Phase.ENGAGED),
        (Event.STALE, Phase.HOLDING),
        (Event.ENGAGE, Phase.ENGAGED),
        (Event.DISENGAGE, Phase.HOLDING),
        (Event.LINK_LOST, Phase.WAITING),
    ):
        p = transition(p, ev)
        assert p is want, (ev, p)


def test_events_without_an_entry_leave_the_phase_and_finish_ends_every_phase():
    assert transition(Phase.READY, Event.STALE) is Phase.READY
    assert transition(Phase.WAITING, Event.ENGAGE) is Phase.WAITING  # never engaged without a link
    assert transition(Phase.STREAMS, Event.ENGAGE) is Phase.STREAMS  # nor before telemetry
    assert all(transition(p, Event.FINISH) is Phase.EXITING for p in Phase)
    assert all(transition(Phase.EXITING, ev) is Phase.EXITING for ev in Event)
    assert all(isinstance(k[0], Phase) and isinstance(k[1], Event) for k in TRANSITIONS)


def test_the_shared_state_moves_only_through_the_table():
    s = PhaseState()
    s.fire(Event.ENGAGE)
    assert s.phase is Phase.WAITING
    s.fire(Event.LINK_UP)
    assert s.phase is Phase.DETECTING
