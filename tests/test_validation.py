"""Tests for fcbridge.validation: the need_* helpers, Bound, and the shared bound table."""

import math

import numpy as np
import pytest

from fcbridge.config import Config
from fcbridge.config import ConfigError as ConfigErrorFromConfig
from fcbridge.daemon.profiles.pitch_loop import (
    ARDUPLANE_FLIGHT_PATH_GAIN,
    ARDUPLANE_LEAD_S,
    FIRST_ORDER_FLIGHT_PATH_GAIN,
    FIRST_ORDER_LEAD_S,
)
from fcbridge.validation import (
    CONFIG_BOUNDS,
    GAIN_ENTRY,
    RATE_HZ,
    Bound,
    ConfigError,
    need,
    need_choice,
    need_finite,
    need_in_range,
    need_int,
    need_subset,
)


def test_config_error_is_one_class_re_exported_by_config():
    assert ConfigErrorFromConfig is ConfigError and issubclass(ConfigError, ValueError)


def test_message_names_the_key_the_range_and_the_value():
    with pytest.raises(ConfigError) as err:
        need_in_range("scenario.dt_s", -5.0, Bound(0.002, 0.5, unit="s"))
    assert str(err.value) == "scenario.dt_s must be in [0.002, 0.5] s, got -5.0"


@pytest.mark.parametrize(
    "bound, inside, outside",
    [
        (Bound(0.0, 1.0), [0.0, 0.5, 1.0], [-1e-12, 1.0 + 1e-12]),
        (Bound(0.0, 1.0, lo_open=True), [1e-300, 1.0], [0.0, -1.0]),
        (Bound(0.0, 1.0, hi_open=True), [0.0, math.nextafter(1.0, 0.0)], [1.0]),
        (Bound(0.0, math.inf, lo_open=True), [1e-9, 1e300], [0.0]),
    ],
)
def test_bound_ends_inclusive_and_exclusive(bound, inside, outside):
    for v in inside:
        assert need_in_range("k", v, bound) == v
    for v in outside:
        with pytest.raises(ConfigError, match="k must be"):
            need_in_range("k", v, bound)


def test_describe_shows_open_and_closed_ends():
    assert Bound(0.0, 1.0, lo_open=True, unit="g").describe() == "in (0, 1] g"
    assert Bound(0, 2**63, hi_open=True).describe() == "in [0, 2^63)"
    assert Bound(0.0, math.inf, lo_open=True).describe() == "> 0"
    assert Bound(1.0, math.inf).describe() == "≥ 1"


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, "1.0", True, None])
def test_non_numbers_and_non_finite_values_are_refused(value):
    with pytest.raises(ConfigError, match="k must be"):
        need_in_range("k", value, Bound(-math.inf, math.inf))
    with pytest.raises(ConfigError, match="k must be"):
        need_finite("k", value)


def test_need_int_refuses_bools_and_floats_and_compares_exactly():
    b = Bound(0, 2**63, hi_open=True)
    assert need_int("s", 2**63 - 1, b) == 2**63 - 1  # a float comparison would round this to 2^63
    for bad in (2**63, -1, 1.0, True):
        with pytest.raises(ConfigError, match="s must be an integer"):
            need_int("s", bad, b)
    assert need_int("s", np.int64(3).item()) == 3


def test_need_choice_subset_and_plain_need():
    assert need_choice("c", "a", ("a", "b")) == "a"
    with pytest.raises(ConfigError, match="c must be one of a, b, got 'z'"):
        need_choice("c", "z", ("a", "b"))
    assert need_subset("k", ["a"], ("a", "b")) == ("a",)
    for bad in ([], ["a", "z"]):
        with pytest.raises(ConfigError, match="k must be a non-empty list of a, b"):
            need_subset("k", bad, ("a", "b"))
    need(True, "x", "anything", 1)
    with pytest.raises(ConfigError, match="x must be positive, got -1"):
        need(False, "x", "positive", -1)


def test_extremes_are_inside_and_outside_values_are_not():
    for key, b in CONFIG_BOUNDS.items():
        lo, hi = b.extremes()
        assert b.contains(lo) and b.contains(hi), key
        below, above = b.outside()
        assert not b.contains(below) and not b.contains(above), key


def test_reciprocal_bound_maps_every_period_into_the_rate_range():
    dt = CONFIG_BOUNDS["scenario.dt_s"]
    assert RATE_HZ.closed() == (1.0 / dt.hi, 1.0 / dt.lo)
    for period in np.linspace(dt.lo, dt.hi, 997):
        assert RATE_HZ.contains(1.0 / period)
    with pytest.raises(ValueError):
        Bound(0.0, 1.0).reciprocal()


def test_closed_range_is_refused_for_an_open_bound():
    assert Bound(1.0, 2.0).closed() == (1.0, 2.0)
    with pytest.raises(ValueError):
        Bound(0.0, 1.0, lo_open=True).closed()
    with pytest.raises(ValueError):
        Bound(0.0, math.inf).closed()


PROFILE_DEFAULTS = {
    "autopilot.flight_path_gain": (ARDUPLANE_FLIGHT_PATH_GAIN, FIRST_ORDER_FLIGHT_PATH_GAIN),
    "autopilot.pitch_time_constant_s": (ARDUPLANE_LEAD_S, FIRST_ORDER_LEAD_S),
}


def test_every_bounded_key_is_a_config_field_and_its_default_is_inside():
    cfg = Config()
    for key, b in CONFIG_BOUNDS.items():
        section, name = key.split(".")
        value = getattr(getattr(cfg, section), name)
        if value is None:  # an optional key unset by default: each profile supplies its own, inside the bound
            assert key in PROFILE_DEFAULTS, key
            assert all(b.contains(v) for v in PROFILE_DEFAULTS[key]), key
            continue
        assert b.contains(value), key


def test_gain_entry_range_covers_every_designable_gain():
    # |K_ij| ≤ ‖K‖₂ ≤ k_max: the largest accepted k_max bounds every entry of a designed K
    assert GAIN_ENTRY.closed() == (-CONFIG_BOUNDS["design.k_max"].hi, CONFIG_BOUNDS["design.k_max"].hi)
