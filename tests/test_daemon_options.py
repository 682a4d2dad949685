"""Tests for the daemon's options and the [autopilot] config section they are validated with."""

import pytest

from fcbridge.config import ConfigError, load_config
from fcbridge.daemon.options import DaemonOptions


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("autopilot.stale_after_s=0.01", "autopilot.stale_after_s"),  # shorter than two periods at 25 Hz
        ("autopilot.min_telemetry_rate_hz=50", "autopilot.min_telemetry_rate_hz"),  # above the rate asked for
        ("autopilot.thrust=1.5", "autopilot.thrust"),
        ("autopilot.exit_mode=-2", "autopilot.exit_mode"),
        ("autopilot.telemetry_rate_hz=0", "autopilot.telemetry_rate_hz"),
    ],
)
def test_bad_autopilot_settings_are_refused_naming_the_key(override, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_config(None, [override])


def test_the_autopilot_section_round_trips_with_its_defaults():
    c = load_config(None, ["autopilot.stale_after_s=0.5", "autopilot.exit_mode=11"])
    assert c.autopilot.stale_after_s == 0.5 and c.autopilot.exit_mode == 11


@pytest.mark.parametrize(
    "kw",
    [
        {"system_id": 0},
        {"system_id": 256},
        {"autopilot": "inav"},
        {"telemetry": "sometimes"},
        {"link_timeout_s": 0.0},
        {"duration_s": float("inf")},
    ],
)
def test_bad_daemon_options_are_refused(kw):
    with pytest.raises(ValueError):
        DaemonOptions(**kw)


def test_the_defaults_are_todays_daemon_for_fcbridge_run():
    o = DaemonOptions()
    assert (o.system_id, o.autopilot, o.telemetry) == (1, "fcbridge", "auto")
