"""The shared test support itself: waits fail with what they waited for, unmarked tests stay in process,
and the GCS relay and the /proc port lookup work over real sockets."""

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from support.fakes import CaptureLink, FakeClock
from support.mavproxy import GcsRelay
from support.processes import pids_with_arg, udp_ports_of, wait_until


def test_wait_until_returns_the_first_truthy_value_and_names_what_timed_out():
    calls = []
    assert wait_until(lambda: calls.append(1) or len(calls) >= 3 and "ok", 1.0, "three calls") == "ok"
    with pytest.raises(AssertionError, match=r"the impossible: not within 0.05 s"):
        wait_until(lambda: False, 0.05, "the impossible")


def test_an_unmarked_test_cannot_start_a_process_or_open_an_ip_socket():
    with pytest.raises(AssertionError, match="starts a child process: mark it `loopback`"):
        subprocess.run([sys.executable, "-c", "pass"], check=False)
    with pytest.raises(AssertionError, match="opens an IP socket: mark it `loopback`"):
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    a, b = socket.socketpair()  # a local pair (asyncio's self-pipe) stays allowed
    a.close()
    b.close()


def test_fakes_record_and_tick():
    link, clock = CaptureLink(), FakeClock(5.0)
    assert link.send(bytearray(b"ab")) and link.sent == [b"ab"] and link.recv(1.0) is None
    clock.advance(0.25)
    assert clock() == 5.25


@pytest.mark.loopback
def test_gcs_relay_forwards_both_ways_once_each_side_has_spoken():
    with (
        GcsRelay() as relay,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as vehicle,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs,
    ):
        vehicle.settimeout(2.0)
        gcs.settimeout(2.0)
        gcs.sendto(b"hello from the gcs", ("127.0.0.1", relay.mavproxy_port))  # dropped: no vehicle yet
        wait_until(lambda: relay._peer, 2.0, "the relay learning the GCS")
        vehicle.sendto(b"telemetry", ("127.0.0.1", relay.vehicle_port))
        assert gcs.recv(100) == b"telemetry"
        gcs.sendto(b"command", ("127.0.0.1", relay.mavproxy_port))
        assert vehicle.recv(100) == b"command"


@pytest.mark.loopback
def test_udp_ports_of_and_pids_with_arg_see_this_process():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        assert s.getsockname()[1] in udp_ports_of(os.getpid())
    marker = "fcbridge-test-marker-7f3a"
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)", marker])
    try:
        assert wait_until(lambda: pids_with_arg(marker), 5.0, "the child by its argument") == [p.pid]
    finally:
        p.kill()
        p.wait(5)


@pytest.mark.loopback
def test_an_unmarked_test_that_flies_a_whole_closed_loop_fails_and_says_to_mark_it(pytester):
    # the guard of tests/conftest.py in a session of its own (a child pytest): 500 ticks pass, 501 fail
    tests = Path(__file__).resolve().parent
    pytester.makeini(f"[pytest]\npythonpath = {tests} {tests.parent}\nmarkers =\n    loopback: integration\n")
    pytester.makeconftest((tests / "conftest.py").read_text(encoding="utf-8"))
    pytester.makepyfile(
        test_inner="""
        import numpy as np
        import pytest
        from fcbridge.config import load_config
        from fcbridge.controller import build_controller
        from fcbridge.gains import resolve_gains
        from fcbridge.gains import plant_from_config

        def _fly(n):
            cfg = load_config(None)
            ctl = build_controller(cfg, resolve_gains(cfg), plant_from_config(cfg), "off")
            for _ in range(n):
                ctl.tick(np.zeros(2), np.zeros(2), 0.01)

        def test_short():
            _fly(500)

        def test_long():
            _fly(501)

        @pytest.mark.loopback
        def test_long_marked():
            _fly(501)
        """
    )
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-p", "no:xdist", "-p", "no:randomly")
    result.assert_outcomes(passed=3, errors=1)
    result.stdout.fnmatch_lines(["*test_long flies a whole closed loop (501 control ticks): mark it `loopback`*"])
