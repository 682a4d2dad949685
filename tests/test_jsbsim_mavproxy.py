"""A real-time JSBSim run watched by the real MAVProxy: the ground station sees the aircraft move."""

import os
import sys
import time

import pytest

from tests.test_vehicle import MAVPROXY, Proc, _free_udp_port, procs  # noqa: F401

pytestmark = [pytest.mark.jsbsim, pytest.mark.loopback, pytest.mark.timeout(120)]


@pytest.mark.skipif(not MAVPROXY.exists(), reason="mavproxy.py is not installed in this venv")
def test_mavproxy_sees_the_jsbsim_aircraft_moving(procs, tmp_path):
    gport = _free_udp_port()
    env = dict(os.environ, HOME=str(tmp_path), PYTHONUNBUFFERED="1")
    env.pop("MAVLINK20", None)
    mp = Proc([sys.executable, str(MAVPROXY), f"--master=udpin:127.0.0.1:{gport}", "--no-state",
               "--cmd=set param_ftp False"], env=env, stdin=True)
    procs.append(mp)
    time.sleep(2.0)  # MAVProxy listening before the vehicle starts pushing
    run = Proc([sys.executable, "-m", "fcbridge.cli", "--sim", "jsbsim", "--realtime", "--duration", "25",
                "--out", str(tmp_path / "run"), "--companion-port", "0", "--gcs", f"udpout:127.0.0.1:{gport}",
                "--no-plot"], env=dict(os.environ, PYTHONUNBUFFERED="1"))
    procs.append(run)
    mp.wait_text(r"Detected vehicle 1:1", 40.0)
    run.wait_text(r"engaged", 30.0)

    def sample():
        mark = len(mp.text)
        mp.write("status GLOBAL_POSITION_INT")
        m = mp.wait_text(r"lat\s*:\s*(-?\d+).*?lon\s*:\s*(-?\d+)", 10.0, start=mark)
        mark = len(mp.text)
        mp.write("status ATTITUDE")
        a = mp.wait_text(r"roll\s*:\s*(-?[\d.e-]+).*?yaw\s*:\s*(-?[\d.e-]+)", 10.0, start=mark)
        return int(m.group(1)), int(m.group(2)), float(a.group(1)), float(a.group(2))

    lat1, lon1, roll1, yaw1 = sample()
    time.sleep(3.0)
    lat2, lon2, roll2, yaw2 = sample()
    # 25 m/s for 3 s is ≈ 75 m ≈ 6.7e-4 deg: far more than the 1e-7 deg resolution of the message
    moved_deg = ((lat2 - lat1) ** 2 + (lon2 - lon1) ** 2) ** 0.5 * 1e-7
    assert moved_deg > 3e-4, (lat1, lon1, lat2, lon2)
    assert (roll1, yaw1) != (roll2, yaw2)
    mp.write("set requireexit True")
    mp.write("exit")
    mp.p.stdin.close()
    mp.p.wait(timeout=20)
    run.stop(20.0)
