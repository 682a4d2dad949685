"""A real ArduPlane SITL for the `sitl` tier: unpack, start one instance per test, take off by script, record.

The binary comes from the environment variable ``FCB_ARDUPLANE_SITL``: a gzipped SITL build (as CI's
``../shared/sitl/arduplane.gz``) or an unpacked one (``build/sitl/bin/arduplane`` of an ArduPilot
checkout). Parameter defaults: ``FCB_ARDUPLANE_PARM`` if set, else ``plane.parm`` beside the binary,
then this module's overrides. Without the variable the tier is skipped (``sitl_binary``).

One SITL per test: ``-I N`` moves its ports to 5760 + 10 N (SERIAL0, the scripted ground station here),
5762 + 10 N (SERIAL1, the daemon's link) and 5763 + 10 N; N is picked from the xdist worker and free
ports, so tests run in parallel. The SITL runs in its own process group in a temporary directory
(it writes eeprom.bin and logs/ there) and is killed with its group on ``close``.

Boot and take-off run on the synthetic clock at ``--speedup`` (the SITL alone keeps up at 5×);
``set_speedup(1)`` (the SITL's ``SIM_SPEEDUP``) returns it to real time before the daemon flies: the
daemon's control clock, target timeouts and stale-telemetry checks are wall-clock.
"""

from __future__ import annotations

import gzip
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

ENV_BINARY = "FCB_ARDUPLANE_SITL"
ENV_PARM = "FCB_ARDUPLANE_PARM"
HOME = "-35.363261,149.165230,584,0"
SKIP_REASON = (
    f"no ArduPlane SITL: set {ENV_BINARY} to a SITL build of ArduPlane (the gzipped binary, or "
    "build/sitl/bin/arduplane of an ArduPilot checkout after `./waf configure --board sitl && ./waf plane`); "
    f"{ENV_PARM} names its parameter file (default: plane.parm beside it; in an ArduPilot checkout "
    "Tools/autotest/default_params/plane.parm)"
)
# for a scripted flight: no arming checks, MAVLink 2 on SERIAL1, a climb-out to 80 m, no GCS failsafe
BASE_PARAMS = {
    "ARMING_CHECK": 0,
    "SERIAL1_PROTOCOL": 2,
    "TKOFF_ALT": 80,
    "THR_FAILSAFE": 0,
    "FS_GCS_ENABL": 0,
    "RTL_AUTOLAND": 0,
}
PLANE_MODES = {"MANUAL": 0, "CIRCLE": 1, "FBWA": 5, "RTL": 11, "LOITER": 12, "TAKEOFF": 13, "GUIDED": 15}
MANUAL_MODES = (0, 2, 3, 4)  # MANUAL, STABILIZE, TRAINING, ACRO
RECORDED = ("HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT", "VFR_HUD", "SERVO_OUTPUT_RAW", "STATUSTEXT")
DAEMON_COMPONENT = 191
# the daemon's messages ArduPilot routes from SERIAL1 to the ground station on SERIAL0, recorded under their type
DAEMON_RECORDED = ("PARAM_VALUE",)


def sitl_binary() -> Path:
    """The SITL binary or gzip named by FCB_ARDUPLANE_SITL; skips the test without it."""
    value = os.environ.get(ENV_BINARY, "")
    if not value:
        pytest.skip(SKIP_REASON)
    path = Path(value)
    if not path.is_file():
        pytest.fail(f"{ENV_BINARY}={value}: no such file")
    return path


def default_parm(binary: Path) -> Path | None:
    """plane.parm beside the binary (CI's layout), or FCB_ARDUPLANE_PARM."""
    value = os.environ.get(ENV_PARM, "")
    if value:
        return Path(value)
    beside = binary.parent / "plane.parm"
    return beside if beside.is_file() else None


def unpack(binary: Path, into: Path) -> Path:
    """An executable copy of the SITL in `into` (gunzipped when it is a .gz)."""
    out = into / "arduplane"
    with binary.open("rb") as f:
        gz = f.read(2) == b"\x1f\x8b"
    if gz:
        with gzip.open(binary, "rb") as src, out.open("wb") as dst:
            shutil.copyfileobj(src, dst)
    else:
        shutil.copyfile(binary, out)
    out.chmod(0o755)
    return out


def _ports_free(instance: int) -> bool:
    for port in (5760 + 10 * instance, 5762 + 10 * instance, 5763 + 10 * instance):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


_NEXT = [0]


def pick_instance() -> int:
    """An -I instance whose three TCP ports are free; xdist workers take disjoint series (worker k: 10 + k + 8 j)."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    k = int(worker[2:]) if worker[2:].isdigit() else 0
    for _ in range(40):
        instance = 10 + k + 8 * _NEXT[0]
        _NEXT[0] = (_NEXT[0] + 1) % 40
        if _ports_free(instance):
            return instance
    raise AssertionError("no free SITL instance ports")


@dataclass
class Record:
    """Telemetry heard on SERIAL0: (wall time, message) per type, appended by the reader thread."""

    rows: dict[str, list[tuple[float, Any]]] = field(
        default_factory=lambda: {t: [] for t in (*RECORDED, *DAEMON_RECORDED)}
    )
    lock: threading.Lock = field(default_factory=threading.Lock)

    def since(self, kind: str, t0: float) -> list[tuple[float, Any]]:
        with self.lock:
            return [r for r in self.rows[kind] if r[0] >= t0]

    def last(self, kind: str) -> Any:
        with self.lock:
            return self.rows[kind][-1][1] if self.rows[kind] else None


class ArduPlaneSitl:
    """One running SITL with its scripted ground station on SERIAL0 (see the module docstring)."""

    def __init__(self, workdir: Path, mavutil: Any, params: dict[str, float] | None = None, speedup: int = 5) -> None:
        binary = sitl_binary()
        self.workdir = workdir
        self.instance = pick_instance()
        exe = unpack(binary, workdir)
        extra = workdir / "extra.parm"
        extra.write_text("".join(f"{k} {v}\n" for k, v in {**BASE_PARAMS, **(params or {})}.items()))
        parm = default_parm(binary)
        defaults = f"{parm},{extra}" if parm is not None else str(extra)
        argv = [str(exe), "-S", "--model", "plane", "--speedup", str(speedup), f"-I{self.instance}"]
        argv += ["--home", HOME, "--defaults", defaults]
        self.log = (workdir / "sitl.log").open("w")
        self.proc = subprocess.Popen(
            argv,
            cwd=workdir,
            stdout=self.log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
        self.record = Record()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.gcs = self._connect(mavutil)

    @property
    def daemon_url(self) -> str:
        return f"tcp:127.0.0.1:{5762 + 10 * self.instance}"

    def _connect(self, mavutil: Any) -> Any:
        deadline = time.monotonic() + 20.0
        while True:
            try:
                return mavutil.mavlink_connection(
                    f"tcp:127.0.0.1:{5760 + 10 * self.instance}", source_system=255, autoreconnect=False
                )
            except OSError:
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    raise AssertionError(f"SITL did not open SERIAL0: {self.log_text()}") from None
                time.sleep(0.1)

    def log_text(self) -> str:
        self.log.flush()
        return (self.workdir / "sitl.log").read_text(errors="replace")[-2000:]

    # -- the ground station's script (before the reader thread runs) -------------------------------
    def _recv(self, kind: str | list[str], timeout: float) -> Any:
        m = self.gcs.recv_match(type=kind, blocking=True, timeout=timeout)
        if m is None:
            raise AssertionError(f"no {kind} from the SITL within {timeout} s")
        return m

    def take_off(self, altitude_m: float = 60.0, timeout_s: float = 60.0) -> None:
        """GPS fix ≥ 3 and the EKF on GPS, TAKEOFF (13), arm (21196), climb to `altitude_m` above home."""
        g = self.gcs
        g.wait_heartbeat(timeout=20)
        g.mav.request_data_stream_send(1, 1, 0, 10, 1)  # every stream at 10 Hz to the ground station
        deadline = time.monotonic() + timeout_s
        using_gps = 0
        while using_gps < 2:  # both EKF cores: the altitude does not jump when they switch to GPS later
            m = self._recv(["STATUSTEXT", "GPS_RAW_INT"], max(0.1, deadline - time.monotonic()))
            if m.get_type() == "STATUSTEXT" and "is using GPS" in m.text:
                using_gps += 1
        self.command(176, 1, PLANE_MODES["TAKEOFF"])
        self.command(400, 1, 21196)
        while True:
            m = self._recv("GLOBAL_POSITION_INT", max(0.1, deadline - time.monotonic()))
            if m.relative_alt / 1000.0 >= altitude_m:
                return

    def command(self, command: int, *params: float) -> None:
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self.gcs.mav.command_long_send(1, 1, command, 0, *p)

    def set_param(self, name: str, value: float) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mavlink

        self.gcs.mav.param_set_send(1, 1, name.encode(), float(value), mavlink.MAV_PARAM_TYPE_REAL32)

    def request_daemon_params(self) -> None:
        """PARAM_REQUEST_LIST to the daemon (component 191 on SERIAL1), through ArduPilot's routing."""
        self.gcs.mav.param_request_list_send(1, DAEMON_COMPONENT)

    def set_daemon_param(self, name: str, value: float) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mavlink

        self.gcs.mav.param_set_send(1, DAEMON_COMPONENT, name.encode(), float(value), mavlink.MAV_PARAM_TYPE_REAL32)

    def set_speedup(self, speedup: float) -> None:
        self.set_param("SIM_SPEEDUP", speedup)

    # -- recording ---------------------------------------------------------------------------------
    def start_recording(self) -> None:
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                m = self.gcs.recv_match(blocking=True, timeout=0.2)
            except (OSError, ValueError):
                return
            if m is None:
                continue
            kind, component = m.get_type(), m.get_srcComponent()
            if not (
                (kind in RECORDED and component == 1) or (kind in DAEMON_RECORDED and component == DAEMON_COMPONENT)
            ):
                continue
            with self.record.lock:
                self.record.rows[m.get_type()].append((time.monotonic(), m))

    def mode(self) -> int | None:
        hb = self.record.last("HEARTBEAT")
        return None if hb is None else int(hb.custom_mode)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        try:
            self.gcs.close()
        except OSError:
            pass
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=5)
        self.log.close()


class TcpRelay:
    """daemon ⇄ relay ⇄ SITL's SERIAL1 over TCP. ``mute_until(text)`` drops the SITL's bytes (the daemon hears
    nothing, its targets still reach the vehicle: a downlink gap, as a telemetry radio has) until the daemon's
    own bytes carry ``text`` (e.g. its STATUSTEXT on holding), so the gap ends on what the daemon did, not on a
    sleep a loaded machine can overrun."""

    def __init__(self, sitl_port: int) -> None:
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port = self._listener.getsockname()[1]
        self._sitl_port = sitl_port
        self._muted = threading.Event()
        self.unmuted = threading.Event()
        self._until = b""
        self.dropped_bytes = 0
        self._sockets: list[socket.socket] = [self._listener]
        threading.Thread(target=self._accept, daemon=True).start()

    @property
    def url(self) -> str:
        return f"tcp:127.0.0.1:{self.port}"

    def mute_until(self, text: bytes) -> None:
        self._until = text
        self.unmuted.clear()
        self._muted.set()

    def unmute(self) -> None:
        """End the gap now, whatever ``mute_until`` waits for."""
        self._muted.clear()
        self.unmuted.set()

    def _accept(self) -> None:
        try:
            daemon, _ = self._listener.accept()
            sitl = socket.create_connection(("127.0.0.1", self._sitl_port), timeout=5.0)
        except OSError:
            return
        sitl.settimeout(None)
        self._sockets += [daemon, sitl]
        threading.Thread(target=self._pump, args=(sitl, daemon, True), daemon=True).start()
        self._pump(daemon, sitl, False)

    def _pump(self, src: socket.socket, dst: socket.socket, downlink: bool) -> None:
        tail = b""  # the end of the previous chunk: a text split across two reads is still seen
        while True:
            try:
                data = src.recv(65536)
                if not data:
                    return
                if downlink and self._muted.is_set():
                    self.dropped_bytes += len(data)
                    continue
                if not downlink and self._muted.is_set() and self._until in tail + data:
                    self._muted.clear()
                    self.unmuted.set()
                tail = data[-64:]
                dst.sendall(data)
            except OSError:
                return

    def close(self) -> None:
        self._muted.clear()
        for s in self._sockets:
            try:
                s.close()
            except OSError:
                pass


def daemon_argv(url: str, duration_s: float, *sets: str) -> list[str]:
    """`fcbridge daemon` on the SITL's SERIAL1 with --engage."""
    argv = [sys.executable, "-m", "fcbridge.cli", "daemon", "--connect", url, "--autopilot", "ardupilot", "--engage"]
    argv += ["--duration", f"{duration_s:g}"]
    for s in sets:
        argv += ["--set", s]
    return argv


def course_deg(gpi: Any) -> float:
    """χ from GLOBAL_POSITION_INT's velocity (deg, 0..360)."""
    return math.degrees(math.atan2(gpi.vy, gpi.vx)) % 360.0


def flight_path_deg(gpi: Any) -> float:
    """γ from GLOBAL_POSITION_INT's velocity (deg)."""
    return math.degrees(math.atan2(-gpi.vz, math.hypot(gpi.vx, gpi.vy)))
