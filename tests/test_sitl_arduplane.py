"""The daemon on a real ArduPlane SITL (ArduPilot's own flight code): the `sitl` tier.

Skipped unless FCB_ARDUPLANE_SITL names a SITL build (tests/support/sitl.py says how); CI's .ci/run sets it.
Each test takes off by script on SERIAL0 at 5× speed, returns the SITL to real time and flies
`fcbridge daemon --autopilot ardupilot --engage` on SERIAL1 from the climb-out.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fcbridge.summary import read_record_csv
from support.sitl import (
    MANUAL_MODES,
    PLANE_MODES,
    ArduPlaneSitl,
    TcpRelay,
    course_deg,
    daemon_argv,
    flight_path_deg,
)

pytestmark = [pytest.mark.loopback, pytest.mark.sitl, pytest.mark.timeout(240)]

GUIDED = PLANE_MODES["GUIDED"]
RUDDER_TRIM_US = 1500  # SERVO4_TRIM of the stock SITL plane
AIRSPEED_MIN_M_S = 10.0  # ARSPD_FBW_MIN of the stock SITL plane.parm
# east, at TRIM_ARSPD_CM; the ardupilot profile's own outer loop (its defaults, designed on the SITL's
# identified pitch response)
DAEMON_SETS = ("scenario.course_ref_deg=90", "scenario.airspeed_m_s=22")
FCB_PARAMETERS = 16  # the daemon's table: 8 gains, mode, k_max, δ, ρ, rate, roll and load-factor limits
RHO_SET = 2e-4  # a new stage-2 regulariser: a new design with the same gains and region, the flight as before


@pytest.fixture
def sitl(tmp_path: Path, mavutil: Any, request: pytest.FixtureRequest) -> Iterator[ArduPlaneSitl]:
    params = getattr(request, "param", None) or {}
    s = ArduPlaneSitl(tmp_path, mavutil, params=params)
    try:
        s.take_off(altitude_m=60.0)
        s.set_speedup(1)
        s.gcs.mav.request_data_stream_send(1, 1, 0, 10, 1)
        s.start_recording()
        yield s
    finally:
        s.close()


def start_daemon(
    sitl: ArduPlaneSitl, duration_s: float, tmp_path: Path, url: str | None = None, *sets: str, out: Path | None = None
) -> subprocess.Popen:
    log = (tmp_path / "daemon.log").open("w")
    folder = ["--out", str(out)] if out is not None else []
    return subprocess.Popen(
        daemon_argv(url or sitl.daemon_url, duration_s, *DAEMON_SETS, *sets) + folder,
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
    )


def stop(p: subprocess.Popen, timeout: float) -> int:
    try:
        return p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait(5)
        raise AssertionError("the daemon did not end by itself") from None


def wait_mode(sitl: ArduPlaneSitl, mode: int, timeout: float) -> float:
    deadline = time.monotonic() + timeout
    while sitl.mode() != mode:
        assert time.monotonic() < deadline, f"mode {mode} not within {timeout} s (mode {sitl.mode()})"
        time.sleep(0.05)
    return time.monotonic()


def ground_station_session(sitl: ArduPlaneSitl, name: str, value: float, timeout: float = 15.0) -> dict[str, float]:
    """From SERIAL0, as MAVProxy would: the daemon's parameter list (component 191, routed by ArduPilot from
    SERIAL1), then a PARAM_SET of ``name`` until the daemon echoes ``value``; returns the values read before it."""
    t0 = time.monotonic()
    sitl.request_daemon_params()
    params: dict[str, float] = {}
    while len(params) < FCB_PARAMETERS:
        assert time.monotonic() < t0 + timeout, f"{len(params)} of the daemon's parameters within {timeout} s"
        time.sleep(0.1)
        params = {m.param_id: m.param_value for _, m in sitl.record.since("PARAM_VALUE", t0)}
    t_set = time.monotonic()
    sitl.set_daemon_param(name, value)
    while not any(m.param_id == name for _, m in sitl.record.since("PARAM_VALUE", t_set)):
        assert time.monotonic() < t_set + timeout, f"no echo of {name} within {timeout} s"
        time.sleep(0.1)
    echo = [m.param_value for _, m in sitl.record.since("PARAM_VALUE", t_set) if m.param_id == name]
    assert echo[-1] == pytest.approx(value, rel=1e-6), echo
    return params


def released_at(sitl: ArduPlaneSitl, t_engaged: float, t_exit: float) -> float:
    """When the SITL first reported a mode other than GUIDED after the engagement (t_exit if it never did)."""
    left = [t for t, hb in sitl.record.since("HEARTBEAT", t_engaged) if t <= t_exit and hb.custom_mode != GUIDED]
    return min(left, default=t_exit)


def amplitude(values: list[float]) -> float:
    return (max(values) - min(values)) / 2.0 if values else math.inf


def test_course_change_on_arduplane_sitl(sitl: ArduPlaneSitl, tmp_path: Path) -> None:
    """90° course change from the climb-out: χ and γ converge, no γ oscillation, rudder centred, airspeed kept.

    Meanwhile the ground station on SERIAL0 reads the daemon's parameters and sets one through ArduPilot's routing,
    and the flight's run folder (--out) rechecks with `fcbridge verify` across the design that change flies."""
    duration = 30.0
    d = start_daemon(sitl, duration, tmp_path, out=tmp_path / "flight")
    try:
        t_engaged = wait_mode(sitl, GUIDED, 20.0)
        params = ground_station_session(sitl, "FCB_RHO", RHO_SET)
        assert stop(d, duration + 20.0) == 0, (tmp_path / "daemon.log").read_text()[-3000:]
    finally:
        if d.poll() is None:
            d.kill()
    # the flight ends where the daemon hands the mode back, before it writes its run folder and exits
    t_end = released_at(sitl, t_engaged, time.monotonic())
    time.sleep(1.0)
    log = (tmp_path / "daemon.log").read_text()
    gpi = [(t, m) for t, m in sitl.record.since("GLOBAL_POSITION_INT", t_engaged) if t <= t_end - 0.5]
    last5 = [m for t, m in gpi if t >= t_end - 5.5]
    chi = [course_deg(m) for m in last5]
    gamma = [flight_path_deg(m) for m in last5]
    assert last5, log[-2000:]
    assert max(abs((c - 90.0 + 180.0) % 360.0 - 180.0) for c in chi) <= 3.0, f"χ over the last 5 s: {chi}"
    assert max(abs(g) for g in gamma) <= 1.0, f"γ over the last 5 s: {gamma}"
    after = [flight_path_deg(m) for t, m in gpi if t >= t_engaged + 15.0]
    assert amplitude(after) <= 1.0, f"γ oscillates after convergence: amplitude {amplitude(after):.2f}°"
    rudder = [m.servo4_raw for t, m in sitl.record.since("SERVO_OUTPUT_RAW", t_end - 5.5) if t <= t_end - 0.5]
    assert rudder and max(abs(r - RUDDER_TRIM_US) for r in rudder) <= 50, f"rudder {min(rudder)}..{max(rudder)} µs"
    airspeed = [m.airspeed for t, m in sitl.record.since("VFR_HUD", t_engaged) if t <= t_end]
    print(  # the numbers, for the log of a CI run (pytest -s)
        f"SITL course change: χ {min(chi):.1f}..{max(chi):.1f}°, γ {min(gamma):.2f}..{max(gamma):.2f}° (last 5 s), "
        f"γ amplitude after 15 s {amplitude(after):.2f}°, rudder {min(rudder)}..{max(rudder)} µs, "
        f"airspeed ≥ {min(airspeed):.1f} m/s"
    )
    assert min(airspeed) >= AIRSPEED_MIN_M_S + 3.0, f"airspeed down to {min(airspeed):.1f} m/s"
    assert sitl.mode() not in MANUAL_MODES, f"left in mode {sitl.mode()}"
    assert len(params) == FCB_PARAMETERS, sorted(params)
    designs = np.unique(read_record_csv(tmp_path / "flight" / "record.csv")["design"])
    assert designs.size == 2, designs  # the one engaged, and the one FCB_RHO flies
    rho = json.loads((tmp_path / "flight" / f"design-{int(designs[1])}.json").read_text())["config"]["compensation"]
    assert rho["rho"] == pytest.approx(RHO_SET)
    check = subprocess.run(
        [sys.executable, "-m", "fcbridge.cli", "verify", str(tmp_path / "flight")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert check.returncode == 0 and "summary.json: its ticks" in check.stdout, check.stdout + check.stderr


def test_a_telemetry_gap_on_arduplane_sitl_is_held_and_flown_through(sitl: ArduPlaneSitl, tmp_path: Path) -> None:
    """The SITL's telemetry cut mid-flight until the daemon holds (longer than its stale limit, shorter than its
    link timeout): the daemon holds wings level, re-engages from the measurement, and χ, γ converge again;
    ArduPlane stays in GUIDED throughout."""
    duration = 30.0
    relay = TcpRelay(int(sitl.daemon_url.rsplit(":", 1)[1]))
    d = start_daemon(sitl, duration, tmp_path, relay.url)
    try:
        t_engaged = wait_mode(sitl, GUIDED, 20.0)
        time.sleep(10.0)  # converged (the course test's γ is within 1° from 15 s on; here only the gap matters)
        t_cut = time.monotonic()
        relay.mute_until(b"stale: holding")
        held = relay.unmuted.wait(2.0)
        gap_s = time.monotonic() - t_cut
        assert held, f"no hold within 2 s of the cut: {(tmp_path / 'daemon.log').read_text()[-2000:]}"
        assert stop(d, duration + 20.0) == 0, (tmp_path / "daemon.log").read_text()[-3000:]
    finally:
        relay.close()
        if d.poll() is None:
            d.kill()
    t_end = time.monotonic()
    time.sleep(1.0)
    log = (tmp_path / "daemon.log").read_text()
    assert relay.dropped_bytes > 0
    assert "re-engaged" in log[log.index("stale: holding") :], log[-3000:]
    # through the gap and the recovery (the daemon's exit later restores the mode it engaged from)
    modes = {int(m.custom_mode) for t, m in sitl.record.since("HEARTBEAT", t_engaged + 1.0) if t <= t_cut + 8.0}
    assert modes == {GUIDED}, f"modes around the gap: {sorted(modes)}"
    gpi = [(t, m) for t, m in sitl.record.since("GLOBAL_POSITION_INT", t_cut) if t <= t_end - 0.5]
    gamma_after = [flight_path_deg(m) for _, m in gpi]
    last5 = [m for t, m in gpi if t >= t_end - 5.5]
    chi = [course_deg(m) for m in last5]
    gamma = [flight_path_deg(m) for m in last5]
    print(  # the numbers, for the log of a CI run (pytest -s)
        f"SITL telemetry gap {gap_s:.2f} s: |γ| ≤ {max(map(abs, gamma_after)):.2f}° after it; last 5 s: χ "
        f"{min(chi):.1f}..{max(chi):.1f}°, γ {min(gamma):.2f}..{max(gamma):.2f}°"
    )
    assert max(abs(g) for g in gamma_after) <= 5.0, f"γ after the gap: {gamma_after}"
    assert max(abs((c - 90.0 + 180.0) % 360.0 - 180.0) for c in chi) <= 3.0, f"χ over the last 5 s: {chi}"
    assert max(abs(g) for g in gamma) <= 1.0, f"γ over the last 5 s: {gamma}"


def test_a_pilots_mode_during_a_link_loss_wins_on_arduplane_sitl(sitl: ArduPlaneSitl, tmp_path: Path) -> None:
    """The daemon's telemetry cut beyond its link timeout while the ground station puts the plane in FBWA: when
    the telemetry returns, the daemon reads the vehicle's HEARTBEAT before it asks for anything, and lets the
    plane go (it used to command GUIDED again at once, and on exit the mode it had engaged from)."""
    fbwa = PLANE_MODES["FBWA"]
    relay = TcpRelay(int(sitl.daemon_url.rsplit(":", 1)[1]))
    log = tmp_path / "daemon.log"
    # the stale hold's safe mode as late as this SITL allows (80 % of its 3 s guided timeout): the gap ends before
    d = start_daemon(sitl, 0.0, tmp_path, relay.url, "autopilot.hold_s=2.4")
    try:
        wait_mode(sitl, GUIDED, 20.0)
        time.sleep(4.0)
        t_cut = time.monotonic()
        relay.mute_until(b"a text the daemon never sends")
        while "link to vehicle lost" not in log.read_text():
            assert time.monotonic() < t_cut + 3.0, f"no link loss: {log.read_text()[-2000:]}"
            time.sleep(0.02)
        sitl.command(176, 1, fbwa)  # MAV_CMD_DO_SET_MODE from the ground station, on SERIAL0
        wait_mode(sitl, fbwa, 3.0)
        relay.unmute()
        print(f"SITL link gap {time.monotonic() - t_cut:.2f} s")  # for the log of a CI run (pytest -s)
        t_back = time.monotonic()
        time.sleep(5.0)
        d.terminate()
        stop(d, 10.0)
        time.sleep(2.0)
    finally:
        relay.close()
        if d.poll() is None:
            d.kill()
    text = log.read_text()
    after = text[text.index("link to vehicle lost") :]
    assert "released" in after and "re-engaged" not in after, after[-2000:]
    # FBWA from the ground station's change on, through the daemon's exit; the stale hold's safe mode (LOITER)
    # only if the cut outlasted it on a loaded machine; never GUIDED again
    modes = {int(m.custom_mode) for _, m in sitl.record.since("HEARTBEAT", t_back + 1.5)}
    assert GUIDED not in modes and modes <= {fbwa, PLANE_MODES["LOITER"]}, f"modes after the gap: {sorted(modes)}"


# FS_SHORT_ACTN / FS_LONG_ACTN 1: CIRCLE, then RTL, also from GUIDED (0 would keep flying GUIDED)
@pytest.mark.parametrize("sitl", [{"THR_FAILSAFE": 1, "FS_SHORT_ACTN": 1, "FS_LONG_ACTN": 1}], indirect=True)
def test_rc_failsafe_wins_on_arduplane_sitl(sitl: ArduPlaneSitl, tmp_path: Path) -> None:
    """SIM_RC_FAIL mid-flight: ArduPlane's failsafe takes the mode and the daemon never takes it back."""
    d = start_daemon(sitl, 0.0, tmp_path)
    try:
        wait_mode(sitl, GUIDED, 20.0)
        time.sleep(4.0)
        t_fail = time.monotonic()
        sitl.set_param("SIM_RC_FAIL", 1)
        deadline = time.monotonic() + 10.0
        while not any("Failsafe" in m.text for _, m in sitl.record.since("STATUSTEXT", t_fail)):
            assert time.monotonic() < deadline, "ArduPlane's RC failsafe did not trigger"
            time.sleep(0.05)
        time.sleep(6.0)  # the short (CIRCLE) and the long (RTL) failsafe
        d.terminate()
        stop(d, 10.0)
        time.sleep(2.0)
    finally:
        if d.poll() is None:
            d.kill()
    # every mode change after the failsafe, as ArduPlane announces it ("Flight mode = N"), and the HEARTBEATs:
    # its own RC failsafe goes to CIRCLE (short), then RTL; any other mode came from the daemon
    texts = sitl.record.since("STATUSTEXT", t_fail)
    changes = [int(m.text.rsplit("=", 1)[1]) for _, m in texts if m.text.startswith("Flight mode =")]
    # the HEARTBEATs from one heartbeat period after ArduPlane's first failsafe mode change on (until then GUIDED is
    # still the mode it flies, however long its FS_SHORT_TIMEOUT took)
    t_change = next((t for t, m in texts if m.text.startswith("Flight mode =")), t_fail)
    modes = [int(m.custom_mode) for _, m in sitl.record.since("HEARTBEAT", t_change + 1.5)]
    failsafe_modes = {PLANE_MODES["CIRCLE"], PLANE_MODES["RTL"]}
    assert set(changes) <= failsafe_modes, f"a mode command after the failsafe: mode changes {changes}"
    assert set(modes) <= failsafe_modes, f"a mode command after the failsafe: modes {sorted(set(modes))}"


def test_engage_never_arms_an_arduplane_sitl_standing_on_the_ground(tmp_path: Path, mavutil: Any) -> None:
    """Disarmed on the ground, ArduPlane says STANDBY (not is_flying()): `--engage` sends no arm command and says so."""
    s = ArduPlaneSitl(tmp_path, mavutil)
    try:
        s.gcs.wait_heartbeat(timeout=20)
        s.set_speedup(1)
        s.gcs.mav.request_data_stream_send(1, 1, 0, 10, 1)
        s.start_recording()
        t0 = time.monotonic()
        d = start_daemon(s, 30.0, tmp_path)
        log_path = tmp_path / "daemon.log"
        try:
            deadline = time.monotonic() + 30.0
            while "not arming" not in log_path.read_text():
                assert time.monotonic() < deadline and d.poll() is None, log_path.read_text()[-3000:]
                time.sleep(0.2)
            time.sleep(3.0)  # well past the daemon's arm retry period
        finally:
            d.send_signal(signal.SIGINT)
            stop(d, 15.0)
        log = log_path.read_text()
        heartbeats = [m for _, m in s.record.since("HEARTBEAT", t0)]
        assert heartbeats and not any(m.base_mode & 128 for m in heartbeats), "the SITL was armed"
        assert GUIDED not in {m.custom_mode for m in heartbeats}, "a disarmed SITL on the ground was put in GUIDED"
        statuses = {m.system_status for m in heartbeats}
        # never MAV_STATE_ACTIVE (4): not flying throughout (CALIBRATING while it initialises, then STANDBY)
        assert 4 not in statuses and 3 in statuses, statuses
        assert log.count("FCB: not flying (STANDBY): not arming") == 1, log[-3000:]
    finally:
        s.close()
