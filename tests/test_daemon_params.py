"""Tests for the daemon's FCB_* parameter table: its ranges come from the config's bounds, a parameter
change keeps every other config field, and FCB_MODE starts from the configured compensation."""

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from fcbridge.config import ConfigError
from fcbridge.daemon.loop import ControllerDaemon
from fcbridge.link.params import Int32Encoding, ParamType, int32_to_wire
from fcbridge.validation import CONFIG_BOUNDS, GAIN_ENTRY, RATE_HZ
from support.fakes import captured_daemon, gcs_param_set


def _nudge_kp11(daemon: ControllerDaemon) -> None:
    """A gain change the daemon certifies and applies (a slightly smaller Kp[0,0])."""
    old = daemon.params.value("FCB_KP11")
    gcs_param_set(daemon, "FCB_KP11", old - 0.05)
    assert daemon.params.value("FCB_KP11") != old
    assert daemon.controller.gains.K[0, 0] == pytest.approx(old - 0.05, abs=1e-6)


FAULTY = (
    "compensation.solve_budget_ms=1.5",
    "compensation.fault_rate=0.25",
    'compensation.fault_kinds=["nan"]',
    "compensation.fault_seed=9",
    "compensation.tau_min=0.002",
    "compensation.backend=clarabel",
    "limits.roll_rate_max_deg_s=45",
    "design.bisection_steps=20",
)


@pytest.mark.parametrize("name, value", [("FCB_DELTA", 1.5), ("FCB_ROLL_MAX", 50.0), ("FCB_KP11", None)])
def test_a_parameter_change_keeps_every_other_config_field(name, value):
    d = captured_daemon(*FAULTY)
    before = d.config
    if value is None:
        _nudge_kp11(d)
        expected = before
    else:
        gcs_param_set(d, name, value)
        expected = {
            "FCB_DELTA": before.replace(compensation=dataclasses.replace(before.compensation, delta=1.5)),
            "FCB_ROLL_MAX": before.replace(limits=dataclasses.replace(before.limits, roll_max_deg=50.0)),
        }[name]
    # solve budget, fault injection, τ_min, backend, rate limits, ρ (exact, not float32) all survive
    assert d.config == expected


def test_online_delta_k_keeps_fault_injection_after_a_change():
    d = captured_daemon("compensation.fault_rate=1.0", 'compensation.fault_kinds=["exception"]')
    gcs_param_set(d, "FCB_DELTA", 1.0)
    d.controller.reset(np.array([0.0, 1.0]))
    tk = d.controller.tick(np.array([0.3, 0.1]), np.zeros(2), 0.01)
    # every solve fails on purpose, so the policy falls back: the injection is still wired in
    assert tk.ok and tk.source != "solver" and d.controller.policy.exceptions == 1


@pytest.mark.parametrize(
    "compensation, mode, controller_mode", [("online", 0, "online"), ("off", 1, "off"), ("paper_fixed", 3, "fixed")]
)
def test_fcb_mode_starts_from_the_configured_compensation(compensation, mode, controller_mode):
    d = captured_daemon(f"controller.compensation={compensation}")
    assert d.params.value("FCB_MODE") == mode
    assert d.controller.compensation == controller_mode
    _nudge_kp11(d)  # the first parameter change must not switch the mode
    assert d.controller.compensation == controller_mode


def test_fcb_mode_switches_between_every_mode():
    d = captured_daemon()
    for mode, controller_mode in ((3, "fixed"), (1, "off"), (2, "off"), (0, "online")):
        gcs_param_set(d, "FCB_MODE", mode)
        assert d.params.value("FCB_MODE") == mode and d.controller.compensation == controller_mode
    gcs_param_set(d, "FCB_MODE", 2)
    assert d.controller.gains.source == "paper"


def _sent(daemon: ControllerDaemon, kind: str) -> list:
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    mav = mavlink.MAVLink(None)
    return [m for data in daemon.link.sent for m in (mav.parse_buffer(data) or []) if m.get_type() == kind]


@pytest.mark.parametrize(
    "name, value, why",
    [
        ("FCB_MODE", 7, "not in [0, 3]"),
        ("FCB_MODE", 2.5, "not an integer"),
        ("FCB_KMAX", -3, "not in [0.5, 50]"),
        ("FCB_KP11", 1e9, "not in [-50, 50]"),
        ("FCB_RATE_HZ", 50.0, "read-only: set by dt_s"),
    ],
)
def test_a_value_outside_a_parameter_is_refused_naming_its_range_and_nothing_changes(name, value, why):
    # clamped, FCB_MODE 7 would fly the paper's fixed ΔK and FCB_KMAX −3 would redesign the gains for 0.5; a stored
    # FCB_RATE_HZ 50 would show a rate the daemon does not fly (it keeps its start-up rate)
    d = captured_daemon()
    before, config = dict(d.params.values()), d.config
    compensation, K = d.controller.compensation, d.controller.gains.K.copy()
    gcs_param_set(d, name, value)
    assert dict(d.params.values()) == before and d.config == config
    assert d.controller.compensation == compensation and np.array_equal(d.controller.gains.K, K)
    replies = [m for m in _sent(d, "PARAM_VALUE") if m.param_id == name]
    assert replies and replies[-1].param_value == before[name]
    texts = [m.text for m in _sent(d, "STATUSTEXT")]
    assert f"FCB: {name} rejected: {why}" in texts and all(len(t) <= 50 for t in texts), texts


@pytest.mark.parametrize(
    "autopilot, encoding",
    [("px4", Int32Encoding.BYTEWISE), ("ardupilot", Int32Encoding.C_CAST), ("fcbridge", Int32Encoding.C_CAST)],
)
def test_fcb_mode_travels_as_the_vehicles_autopilot_sends_its_integers(autopilot, encoding):
    # MAVProxy and MAVSDK encode an integer for any component of a system as its autopilot does: bytewise
    # for PX4, so FCB_MODE 1 from MAVSDK on a PX4 arrives as the float whose bits are 1
    d = captured_daemon(autopilot=autopilot)
    gcs_param_set(d, "FCB_MODE", int32_to_wire(1, encoding), ParamType.INT32)
    assert d.params.value("FCB_MODE") == 1 and d.controller.compensation == "off"
    reply = [m for m in _sent(d, "PARAM_VALUE") if m.param_id == "FCB_MODE"][-1]
    assert reply.param_type == ParamType.INT32 and reply.param_value == int32_to_wire(1, encoding)
    # MAVProxy sends a companion's integers by C cast even on a PX4: a value only the other encoding makes one
    # of FCB_MODE's is taken so, and echoed so (the sender checks the echo)
    other = next(e for e in Int32Encoding if e is not encoding)
    gcs_param_set(d, "FCB_MODE", int32_to_wire(3, other), ParamType.INT32)
    assert d.params.value("FCB_MODE") == 3 and d.controller.compensation == "fixed"
    reply = [m for m in _sent(d, "PARAM_VALUE") if m.param_id == "FCB_MODE"][-1]
    assert reply.param_value == int32_to_wire(3, other)
    # in neither encoding a value of FCB_MODE (7 either way): refused, nothing changes
    for enc in Int32Encoding:
        gcs_param_set(d, "FCB_MODE", int32_to_wire(7, enc), ParamType.INT32)
    assert d.params.value("FCB_MODE") == 3 and d.controller.compensation == "fixed"
    assert "FCB: FCB_MODE rejected: not in [0, 3]" in [m.text for m in _sent(d, "STATUSTEXT")]


def test_parameter_ranges_are_the_config_bounds():
    d = captured_daemon()
    same = {
        "FCB_KMAX": "design.k_max",
        "FCB_DELTA": "compensation.delta",
        "FCB_RHO": "compensation.rho",
        "FCB_ROLL_MAX": "limits.roll_max_deg",
        "FCB_NZ_MIN": "limits.load_factor_min",
        "FCB_NZ_MAX": "limits.load_factor_max",
    }
    for name, key in same.items():
        p = d.params.definition(name)
        assert (p.min_value, p.max_value) == CONFIG_BOUNDS[key].closed(), name
    rate = d.params.definition("FCB_RATE_HZ")
    assert (rate.min_value, rate.max_value) == RATE_HZ.closed() == (2.0, 500.0)
    for name in ("FCB_KP11", "FCB_KI22"):
        p = d.params.definition(name)
        assert (p.min_value, p.max_value) == GAIN_ENTRY.closed()


def test_a_gain_outside_the_table_is_a_config_error_naming_the_key():
    # the decoupled baseline at 200 m/s: Ki = ω² V / g ≈ 326, beyond the FCB_KI* range
    with pytest.raises(ConfigError, match="controller.gains"):
        captured_daemon("controller.gains=decoupled", "baseline.omega_n=4", "scenario.airspeed_m_s=200")


@pytest.mark.parametrize(
    "name, key",
    [
        ("FCB_DELTA", "compensation.delta"),
        ("FCB_NZ_MIN", "limits.load_factor_min"),
        ("FCB_NZ_MAX", "limits.load_factor_max"),
        ("FCB_ROLL_MAX", "limits.roll_max_deg"),
    ],
)
def test_every_end_of_a_parameter_range_is_applied(name, key):
    # float32(0.01) < 0.01: the stored value must still read as a value the config accepts
    d = captured_daemon()
    section, field = key.split(".")
    for end in CONFIG_BOUNDS[key].closed():
        gcs_param_set(d, name, end)
        assert getattr(getattr(d.config, section), field) == end, (name, end)


@pytest.mark.loopback
def test_the_daemon_command_exits_2_naming_the_key_before_it_connects():
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "fcbridge.cli",
            "daemon",
            "--connect",
            "udpout:127.0.0.1:9",
            "--heartbeat-wait",
            "0.1",
            "--set",
            "controller.gains=decoupled",
            "--set",
            "baseline.omega_n=4",
            "--set",
            "scenario.airspeed_m_s=200",
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "controller.gains" in r.stderr and "Traceback" not in r.stderr, r.stderr


@pytest.mark.parametrize("kind", ["lqr", "decoupled"])
def test_a_new_gain_bound_redesigns_the_configured_kind_and_never_switches_to_the_sound_design(kind):
    d = captured_daemon(f'controller.gains="{kind}"', 'controller.compensation="off"')
    before = d.controller.gains
    assert before.source == kind
    gcs_param_set(d, "FCB_KMAX", 2.0)
    assert d.config.design.k_max == pytest.approx(2.0)
    after = d.controller.gains
    assert after.source == kind
    if kind == "lqr":  # the LQR design spends the k_max budget: a smaller bound gives a smaller K
        assert np.linalg.norm(after.K, 2) <= 2.0 + 1e-9 < np.linalg.norm(before.K, 2)
    else:  # the decoupled PID does not depend on k_max
        np.testing.assert_array_equal(after.K, before.K)
