"""Energy and stall protection: ArduPlane's TECS height kept with the aircraft (MAV_CMD_DO_REPOSITION), the daemon's
stall guard (fcbridge.daemon.stall_guard), and ArduPlane's rudder left to its own coordination (type_mask 196)."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from fcbridge.config import ConfigError, load_config
from fcbridge.daemon.profiles import PROFILES
from fcbridge.daemon.profiles.ardupilot import ArduPilotProfile
from fcbridge.daemon.profiles.base import TargetInputs
from fcbridge.daemon.stall_guard import StallGuard, StallGuardSettings, guarded_command
from fcbridge.link.constants import mavlink
from fcbridge.link.framing import MavCodec
from fcbridge.link.geometry import quaternion_from_euler
from fcbridge.plant import GRAVITY_M_S2
from sim.vehicle.links import Link
from support.core_pair import fly_cores
from test_personalities import THR_IGNORE, Core

# -- the guard's logic ---------------------------------------------------------------------------------


def test_the_tripped_guard_levels_the_wings_and_turns_the_flight_path_down_never_up():
    s = StallGuardSettings()
    for gamma_deg in (-10.0, -3.0, 0.0, 5.0, 15.0):
        gamma, v = math.radians(gamma_deg), 12.0
        phi, n = guarded_command(np.array([0.5, 1.8]), gamma, v, s)
        rate = GRAVITY_M_S2 * (n - math.cos(gamma)) / v  # wings level: γ̇ = g (n − cos γ) / V
        assert phi == 0.0
        assert rate <= -s.recovery_rate_s * (gamma - math.radians(s.descent_deg)) + 1e-9
        assert gamma_deg < s.descent_deg or rate <= 1e-9  # never nose-up above the descent
    # a push already commanded is kept; the lowest load factor is respected
    assert guarded_command(np.array([0.0, 0.1]), 0.0, 12.0, s)[1] == pytest.approx(0.1)
    assert guarded_command(np.array([0.0, -2.0]), 0.3, 12.0, s)[1] == 0.0


def test_the_guard_trips_below_the_margin_says_so_once_and_resumes_above_the_hysteresis():
    settings = StallGuardSettings(min_airspeed_m_s=10.0, margin_m_s=3.0, hysteresis_m_s=2.0)  # trip 12, resume 14
    g = StallGuard(settings, ("ARSPD_FBW_MIN", "AIRSPEED_MIN"))
    g.on_parameter("ARSPD_FBW_MIN", 9.0)
    g.on_parameter("AIRSPEED_MIN", float("nan"))  # garbage is ignored
    g.on_parameter("AIRSPEED_MIN", 500.0)
    g.on_parameter("FW_AIRSPD_MIN", 20.0)  # not this autopilot's
    assert g.min_airspeed_m_s == 9.0 and g.min_from == "ARSPD_FBW_MIN"
    texts = []
    for t, v in enumerate([15.0, 12.5, 11.9, 11.0, 13.0, 13.9, 14.1, 14.5]):
        g.on_airspeed(v, float(t))
        texts.append(g.update(float(t)))
        if v == 13.0:
            assert g.tripped  # inside the hysteresis band
    said = [x for x in texts if x is not None]
    assert len(said) == 2 and "stall guard" in said[0] and "resuming" in said[1]
    assert not g.tripped and g.trips == 1
    g.on_airspeed(5.0, 10.0)
    assert g.update(12.0) is None and not g.tripped  # an airspeed older than 1 s is not acted on
    g.on_airspeed(11.96, 13.0)  # just under the trip point 12: said as under it, not "12.0 < 12.0"
    assert g.update(13.0) == "FCB: airspeed 11.9 < 12.0: stall guard, level"


@pytest.mark.parametrize(
    "setting",
    [
        "autopilot.min_airspeed_m_s=0",
        "autopilot.min_airspeed_m_s=nan",
        "autopilot.min_airspeed_m_s=fast",
        "autopilot.stall_margin_m_s=0",
        "autopilot.stall_margin_m_s=-1",
        "autopilot.stall_hysteresis_m_s=-0.5",
        "autopilot.stall_guard=1",
        "autopilot.stall_guard=yes",
    ],
)
def test_garbage_stall_guard_settings_are_rejected(setting):
    with pytest.raises(ConfigError):
        load_config(None, [setting])


def test_stall_guard_settings_load():
    ap = load_config(None, ["autopilot.stall_margin_m_s=4", "autopilot.stall_guard=false"]).autopilot
    assert ap.stall_margin_m_s == 4.0 and ap.stall_guard is False


# -- ArduPlane's DO_REPOSITION in the personality --------------------------------------------------------


def _reposition(c: Core, alt_m: float, *, long: bool = False, lat_e7: int = 473_977_420) -> int:
    m = c.daemon.mav
    if long:
        msg = m.command_long_encode(1, 1, mavlink.MAV_CMD_DO_REPOSITION, 0, -1, 0, 0, 0, 47.39, 8.54, alt_m)
    else:
        msg = m.command_int_encode(
            1, 1, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 0, lat_e7, 85_455_940, alt_m
        )
    return [x.result for _, x in c.send(Link.COMPANION, msg) if x.get_type() == "COMMAND_ACK"][0]


def _climb(c: Core, seconds: float, every_s: float | None) -> float:
    """Wings level at +5° pitch for ``seconds``, with DO_REPOSITION to the plane's own height every ``every_s``."""
    for k in range(int(round(seconds * 10))):
        if every_s is not None and k % round(every_s * 10) == 0:
            alt = c.config.home_altitude_m - c.core.aircraft_state.down_m
            assert _reposition(c, alt) == mavlink.MAV_RESULT_ACCEPTED
        c.send(Link.COMPANION, c.target(0.0, math.radians(5.0), THR_IGNORE | 128 | 4, 0.0))
        c.run(0.1, step_s=0.01)
    return c.core._telemetry.airspeed_m_s


def test_ardupilot_do_reposition_in_guided_moves_tecs_height_on_command_int_only():
    c = Core("ardupilot")
    assert c.ack(400, 1) == 0
    assert _reposition(c, 600.0) == mavlink.MAV_RESULT_FAILED  # not in GUIDED, no change-mode flag
    assert c.ack(176, 1, 15) == 0
    assert _reposition(c, 600.0, lat_e7=950_000_000) == mavlink.MAV_RESULT_DENIED  # check_latlng
    assert _reposition(c, 600.0, long=True) != mavlink.MAV_RESULT_ACCEPTED  # 4.1: COMMAND_INT only
    kept = _climb(c, 12.0, every_s=0.5)
    cut = Core("ardupilot")
    assert cut.ack(400, 1) == 0 and cut.ack(176, 1, 15) == 0
    lost = _climb(cut, 12.0, every_s=None)
    assert kept > lost + 3.0, (kept, lost)


# -- in process: the daemon against the personalities ---------------------------------------------------


class _NoReposition(ArduPilotProfile):
    """The ardupilot profile without its energy commands (TECS keeps the height where GUIDED was entered)."""

    def energy_commands(self, *args: float) -> list:
        return []


class _Mask71(ArduPilotProfile):
    """The ardupilot profile as it was: every angle forced (type_mask 71) with the measured yaw in q."""

    def targets(self, inputs: TargetInputs) -> list:
        i = inputs
        roll = min(max(i.roll_cmd_rad, -self.roll_max_rad), self.roll_max_rad)
        q = quaternion_from_euler(roll, self.pitch_target(i), i.yaw_rad)
        ts, tc = i.target_system, i.target_component
        return [mavlink.MAVLink_set_attitude_target_message(i.time_boot_ms, ts, tc, 71, list(q), 0, 0, 0, 0)]


def _fly(autopilot: str, sets: list[str], duration_s: float = 30.0, servo: bool = False):
    """The flight, the modelled airspeed after each physics step, and (``servo``) servo4_raw every 0.1 s."""
    speeds: list[float] = []
    servo4: list[tuple[float, int]] = []
    asked = [-1.0]
    codec, rx = MavCodec(1, 191), MavCodec(1, 191)  # asked on the companion link, as the daemon would

    def observe(vehicle, daemon, now):
        v = vehicle._telemetry.airspeed_m_s
        speeds.append(v if v is not None else vehicle.aircraft_state.airspeed_m_s)
        if servo and now - asked[-1] >= 0.1:
            asked.append(now)
            req = codec.mav.command_long_encode(
                1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 0, 0, 0, 0, 0, 0
            )
            out = vehicle.receive(Link.COMPANION, codec.encode(req), boot_s=now, wall_s=now)
            for o in out:
                servo4.extend((now, m.servo4_raw) for m in rx.decode(o.frame) if m.get_type() == "SERVO_OUTPUT_RAW")

    flight = fly_cores(autopilot, sets, duration_s=duration_s, observe=observe)
    assert flight.engaged
    return flight, np.array(speeds), servo4


@pytest.mark.loopback
def test_a_sustained_climb_on_ardupilot_keeps_its_airspeed_with_do_reposition(monkeypatch):
    sets = ["scenario.flight_path_ref_deg=5", "autopilot.stall_guard=false"]
    _, kept, _ = _fly("ardupilot", sets)
    monkeypatch.setitem(PROFILES, "ardupilot", _NoReposition)
    _, lost, _ = _fly("ardupilot", sets)
    assert kept[0] - kept.min() < 5.0  # TECS with the aircraft: a few m/s for the climb
    assert lost.min() < 9.0 < kept.min() - 10.0, (kept.min(), lost.min())  # without: down to the stall


@pytest.mark.loopback
def test_ticks_the_stall_guard_flies_are_recorded_as_held_and_never_certified():
    # the guard's command is not K + ΔK: what the certificate proves is not the loop flown on those ticks
    flight = fly_cores("ardupilot", ["scenario.flight_path_ref_deg=15", "scenario.airspeed_m_s=16"], duration_s=30.0)
    rec = flight.daemon.path.recorder.arrays()
    guarded = ~np.isfinite(rec["u_k_roll_rad"]) & np.isfinite(rec["roll_cmd_rad"])
    assert 10 < guarded.sum() < guarded.size, guarded.sum()
    for flag in ("certified", "certified_nominal", "lmi_ok", "in_region", "sampled_ok", "iss_ok"):
        assert not rec[flag][guarded].any(), flag
    assert np.all(np.abs(rec["roll_cmd_rad"][guarded]) < 1e-9)  # the guard's wings level is what is recorded
    assert rec["certified_nominal"][~guarded].any()  # the controller's own ticks are certified where they hold
    assert flight.daemon.faults()["stall_guard_ticks"] == guarded.sum()  # summary.json counts them


@pytest.mark.loopback
@pytest.mark.parametrize("autopilot, v_min_param", [("ardupilot", "ARSPD_FBW_MIN"), ("px4", "FW_AIRSPD_MIN")])
def test_a_climb_the_aircraft_cannot_sustain_stays_above_the_stall_with_the_guard(autopilot, v_min_param, caplog):
    caplog.set_level(logging.INFO, logger="fcbridge.daemon")
    sets = ["scenario.flight_path_ref_deg=15", "scenario.airspeed_m_s=16"]
    _, guarded, _ = _fly(autopilot, sets)
    texts = [r.getMessage() for r in caplog.records]
    # without the guard (and, on PX4, without its airspeed → thrust loop, which alone keeps it just above the
    # stall here) the same climb stalls
    constant_thrust = ["autopilot.airspeed_gain=0", "autopilot.airspeed_integral_gain=0"] if autopilot == "px4" else []
    _, unguarded, _ = _fly(autopilot, [*sets, "autopilot.stall_guard=false", *constant_thrust])
    v_min = 9.0 if autopilot == "ardupilot" else 10.0  # the personalities' ARSPD_FBW_MIN / FW_AIRSPD_MIN
    stall = 0.8 * v_min
    assert guarded.min() > stall + 2.0, guarded.min()
    assert unguarded.min() < stall + 0.5, unguarded.min()
    tripped = [t for t in texts if "stall guard" in t]
    resumed = [t for t in texts if "recovered: resuming" in t]
    assert tripped and resumed, texts[-10:]
    margin = load_config(None).autopilot.stall_margin_m_s
    assert f"< {v_min + margin:.1f}" in tripped[0]  # the autopilot's own minimum, read at link-up, + the margin
    assert "FCB: UNCERTIFIED, the stall guard flies" in texts
    # the margin leaves room for the guard's reaction: the airspeed stays above the minimum + 3 m/s
    assert guarded.min() > v_min + 3.0, guarded.min()


@pytest.mark.loopback
def test_a_course_change_east_centres_the_rudder_and_the_forced_yaw_puts_it_hard_over(monkeypatch):
    sets = ["scenario.course_ref_deg=90", "scenario.course0_deg=-10", "scenario.flight_path0_deg=0"]
    flight, _, servo4 = _fly("ardupilot", sets, duration_s=30.0, servo=True)
    t_end = flight.t_s[-1]
    tail = [abs(s - 1500) for t, s in servo4 if t >= t_end - 5.0]
    assert tail and max(tail) <= 50, max(tail)  # within 10 % of centre (±500 µs full)
    assert abs(math.degrees(flight.course_rad[-1]) - 90.0) < 5.0
    monkeypatch.setitem(PROFILES, "ardupilot", _Mask71)
    flight71, _, servo71 = _fly("ardupilot", sets, duration_s=30.0, servo=True)
    tail71 = [abs(s - 1500) for t, s in servo71 if t >= flight71.t_s[-1] - 5.0]
    assert tail71 and min(tail71) >= 450, min(tail71)  # heading east: ψ 90° → 9000 cd → full rudder
