"""Fixtures shared by every test module, and the guard that keeps unmarked tests in process."""

from __future__ import annotations

import multiprocessing.process
import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

# The suite imports the project in each xdist worker and in hundreds of child processes (the vehicle, the
# daemon, the sweep's workers); compiled from source every time (PYTHONDONTWRITEBYTECODE, as some container
# images set it) that costs seconds per process. Bytecode goes to __pycache__/ (gitignored); set before the
# project's imports below, and for the children through the environment they inherit.
sys.dont_write_bytecode = False
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)

from fcbridge.controller import Controller  # noqa: E402
from support.processes import stop_quietly  # noqa: E402


@pytest.fixture
def mavutil(monkeypatch: pytest.MonkeyPatch) -> Iterator[Any]:
    """pymavlink's mavutil speaking MAVLink 2 with the ardupilotmega dialect."""
    monkeypatch.setenv("MAVLINK20", "1")
    from pymavlink import mavutil as mu

    mu.set_dialect("ardupilotmega")
    yield mu


@pytest.fixture
def procs() -> Iterator[list[Any]]:
    """Append every child started (Proc, VehicleProcess, Popen, a relay): each is ended after the test, pass or fail."""
    started: list[Any] = []
    yield started
    for p in reversed(started):  # the daemon before the vehicle it flies
        stop_quietly(p)


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    """An empty output directory for one `fcbridge run`."""
    out = tmp_path / "run"
    out.mkdir()
    return out


@pytest.fixture(scope="session")
def matplotlib_agg() -> None:
    """matplotlib on its file backend, its font cache built: on a new machine the first import runs `fc-list`
    (a child process), which belongs to no test. Session-scoped, so set up before the in-process guard below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.font_manager  # noqa: F401  (builds ~/.cache/matplotlib on first use)


pytest_plugins = ["pytester"]  # test_support runs the guard below in a pytest of its own

_real_socket_init = socket.socket.__init__


# A whole closed-loop flight is an integration test, whether it runs over loopback or in process: more than
# this many control ticks (5 s at the default 100 Hz) in one test puts it in the `loopback` tier.
UNIT_TEST_MAX_TICKS = 500


@pytest.fixture(autouse=True)
def _unit_tests_stay_in_process(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    # `pytest -m "not loopback"` must be fast unit tests only: a test that starts a child process or opens an
    # IP socket without the loopback marker fails at once and says so (local socket pairs stay allowed); one
    # that flies a whole closed loop fails at its teardown
    if request.node.get_closest_marker("loopback") is not None:
        yield
        return
    name = request.node.nodeid

    def popen(self: subprocess.Popen, *args: Any, **kwargs: Any) -> None:
        raise AssertionError(f"{name} starts a child process: mark it `loopback`")

    def sock(self: socket.socket, family: int = -1, type: int = -1, proto: int = -1, fileno: Any = None) -> None:
        if fileno is None and family in (-1, socket.AF_INET, socket.AF_INET6):
            raise AssertionError(f"{name} opens an IP socket: mark it `loopback`")
        _real_socket_init(self, family, type, proto, fileno)

    def process_start(self: multiprocessing.process.BaseProcess) -> None:
        raise AssertionError(f"{name} starts a worker process: mark it `loopback`")

    ticks = 0
    real_tick = Controller.tick

    def tick(self: Controller, *args: Any, **kwargs: Any) -> Any:
        nonlocal ticks
        ticks += 1
        return real_tick(self, *args, **kwargs)

    monkeypatch.setattr(subprocess.Popen, "__init__", popen)
    monkeypatch.setattr(multiprocessing.process.BaseProcess, "start", process_start)
    monkeypatch.setattr(socket.socket, "__init__", sock)
    monkeypatch.setattr(Controller, "tick", tick)
    yield
    # counted here, not raised in the tick: the daemon core would take an exception there for a failed tick
    assert ticks <= UNIT_TEST_MAX_TICKS, f"{name} flies a whole closed loop ({ticks} control ticks): mark it `loopback`"
