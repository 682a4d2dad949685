"""The autopilot limits a profile reads from the parameters the vehicle reports (fcbridge.daemon.profiles.limits)."""

from __future__ import annotations

import math

import pytest

from fcbridge.daemon.profiles.ardupilot import LIMIT_PARAMS
from fcbridge.daemon.profiles.limits import LimitReader


def _reader() -> tuple[LimitReader, list[tuple[float | None, float | None, float | None]]]:
    applied: list[tuple[float | None, float | None, float | None]] = []
    return LimitReader(LIMIT_PARAMS, 60.0), applied


def test_reported_limits_are_applied_and_a_tighter_roll_is_reported():
    r, applied = _reader()
    assert r.read("LIM_ROLL_CD", 4500, lambda *a: applied.append(a)) == ["FCB: autopilot roll limit 45 < 60 deg"]
    assert r.read("LIM_PITCH_MIN", -2000, lambda *a: applied.append(a)) == []
    assert applied[-1] == pytest.approx((math.radians(45), math.radians(-20), None))


@pytest.mark.parametrize(
    "name, value",
    [("LIM_ROLL_CD", -500), ("LIM_ROLL_CD", 0), ("LIM_ROLL_CD", 12000), ("LIM_PITCH_MAX", -3000),
     ("LIM_PITCH_MIN", 2000), ("PTCH_LIM_MIN_DEG", -95.0)],
)  # fmt: skip
def test_a_value_that_is_no_limit_is_ignored_and_said_so(name, value):
    # a negative roll limit would pin the bank, crossed pitch limits the pitch: the last good limits stay
    r, applied = _reader()
    r.read("LIM_ROLL_CD", 4500, lambda *a: applied.append(a))
    r.read("LIM_PITCH_MAX", 2500, lambda *a: applied.append(a))
    r.read("LIM_PITCH_MIN", -2000, lambda *a: applied.append(a))
    before, n = dict(r.limits), len(applied)
    said = r.read(name, value, lambda *a: applied.append(a))
    assert said == [f"FCB: bad {name}={value:g} ignored"] and len(said[0]) <= 50  # one STATUSTEXT, uncut
    assert r.limits == before and len(applied) == n
