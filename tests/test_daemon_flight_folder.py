"""`fcbridge daemon --out DIR`: a flight on a vehicle the daemon does not simulate leaves a run folder that
`fcbridge verify` rechecks, as a `fcbridge run` does (real processes and sockets on loopback)."""

import json
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from fcbridge.summary import read_record_csv
from support.processes import REPO, child_env, start_vehicle
from support.processes import daemon as _daemon

pytestmark = pytest.mark.loopback

DURATION_S = 4.0
DT_S = 0.01  # the embedded scenario's control period


def _verify(out) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "fcbridge.cli", "verify", str(out)],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=child_env(),
        timeout=60,
    )


@pytest.mark.timeout(120)
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_a_daemon_flight_with_out_leaves_a_run_folder_that_verify_rechecks(procs, tmp_path, autopilot):
    v = start_vehicle(realtime=True, autopilot=autopilot)
    procs.append(v)
    out = tmp_path / "flight"
    d = _daemon(v.companion_port, "--engage", "--duration", f"{DURATION_S:g}", "--out", str(out))
    procs.append(d)
    assert d.p.wait(60) == 0, d.text[-3000:]
    d.stop()  # the output pump has read the last lines
    assert f"run folder: {out}" in d.text, d.text[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    rec = read_record_csv(out / "record.csv")
    expected = round(DURATION_S / DT_S)
    assert summary["plant"] == "vehicle" and summary["autopilot"] == autopilot
    assert summary["expected_ticks"] == expected and summary["stopped_early"] is False
    # real time on a shared machine: a tick or two can fall on either side of the end
    assert summary["ticks"] == rec["t_s"].size and 0.9 * expected <= summary["ticks"] <= expected
    cert = summary["certificate"]
    assert cert["covers_plant_flown"] is False and cert["command_path"] == f"{autopilot} pitch loop"
    assert rec["lmi_ok"].any(), "no tick passed the sector LMI: nothing was rechecked"
    assert (out / "daemon.tlog").stat().st_size > 0
    assert json.loads((out / "design.json").read_text())["region"] is not None  # the flags had a region to check
    r = _verify(out)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "verify: OK" in r.stdout and "summary.json: its ticks" in r.stdout, r.stdout


@pytest.mark.timeout(120)
def test_a_ground_stations_change_in_flight_is_a_new_design_each_tick_rechecks_against(mavutil, procs, tmp_path):
    # FCB_ROLL_MAX lowered in flight: the region no longer fits, the daemon flies uncertified until a region is
    # designed for the new limit; each tick's flags were checked against the design flown then, and the folder
    # keeps every one (design.json, design-1.json, ...), so the whole flight rechecks
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        gport = s.getsockname()[1]
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gport}", source_system=255)
    v = start_vehicle(realtime=True, gcs_url=f"udpout:127.0.0.1:{gport}")
    procs.append(v)
    out = tmp_path / "flight"
    d = _daemon(v.companion_port, "--engage", "--duration", "10", "--out", str(out))
    procs.append(d)
    d.wait_text(r"FCB: engaged", 40.0)
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:  # the ground station hears the vehicle (and so knows where to send)
        gcs.recv_match(blocking=True, timeout=0.1)
    gcs.mav.param_set_send(1, 191, b"FCB_ROLL_MAX", 40.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    d.wait_text(r"FCB: region designed for these gains", 30.0)
    assert d.p.wait(60) == 0, d.text[-3000:]
    gcs.close()
    numbers = np.unique(read_record_csv(out / "record.csv")["design"])
    assert numbers.size >= 2 and numbers[0] == 0, numbers
    for n in numbers[1:]:
        assert json.loads((out / f"design-{int(n)}.json").read_text())["limits"]["u_max"][0] == pytest.approx(
            np.radians(40.0)
        )
    r = _verify(out)
    assert r.returncode == 0 and "verify: OK" in r.stdout, r.stdout + r.stderr
