"""Floods: ~10k datagrams/s into every port of a real-time run for 5 s; control keeps its rate."""

import json
import socket
import threading
import time

import numpy as np
import pytest

from fcbridge.link.framing import MavCodec
from support.processes import fcbridge_run, parse_daemon_link

# xdist: the floods and the other CPU-bound child-process tests run one after another on one worker
pytestmark = [pytest.mark.loopback, pytest.mark.timeout(120), pytest.mark.xdist_group("cpu_bound_loopback")]


def _flood(addr, stop: threading.Event, rate_hz: float, seed: int, counter: list[int]) -> None:
    rng = np.random.default_rng(seed)
    codec = MavCodec(77, 42)  # a foreign system: valid frames nobody should act on
    frames = [
        codec.encode(codec.mav.heartbeat_encode(6, 8, 0, 0, 4)),
        codec.encode(codec.mav.set_attitude_target_encode(0, 1, 1, 5, [1, 0, 0, 0], 0, 9.0, 0, 0.5)),
        codec.encode(codec.mav.param_set_encode(1, 191, b"FCB_KP11", 40.0, 9)),
    ]
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    burst = max(1, int(rate_hz / 100))
    next_t = time.monotonic()
    while not stop.is_set():
        for _ in range(burst):
            pick = int(rng.integers(4))
            data = (
                rng.integers(0, 256, size=int(rng.integers(8, 200)), dtype=np.uint8).tobytes()
                if pick == 3
                else frames[pick]
            )
            try:
                s.sendto(data, addr)
                counter[0] += 1
            except OSError:
                pass
        next_t += 0.01
        time.sleep(max(0.0, next_t - time.monotonic()))
    s.close()


def test_flooding_every_port_keeps_the_control_rate_and_counts_drops(tmp_path):
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))  # held open for the whole run: no one else can take the port
    gport = gcs.getsockname()[1]
    gcs.settimeout(0.5)
    # the vehicle binds any free companion port; the daemon's first log line names it and the daemon's own
    p = fcbridge_run(tmp_path, "--realtime", "--duration", "9", "--gcs", f"udpout:127.0.0.1:{gport}")
    ports = None
    deadline = time.monotonic() + 30
    lines = []
    while ports is None and time.monotonic() < deadline:
        line = p.stderr.readline()
        lines.append(line)
        ports = parse_daemon_link(line)
        if "engaged" in line or not line:
            break
    assert ports, "".join(lines)
    cport, daemon_port = ports
    # the vehicle's GCS-side socket: learnt from its first datagram, as a GCS would
    _, vehicle_gcs_addr = gcs.recvfrom(4096)
    drain = threading.Thread(target=lambda: [None for _ in p.stderr], daemon=True)  # keep stderr flowing
    drain.start()
    time.sleep(2.0)  # engaged and flying
    stop = threading.Event()
    counts = [[0], [0], [0]]
    threads = [
        threading.Thread(target=_flood, args=(a, stop, 10_000, i, counts[i]), daemon=True)
        for i, a in enumerate((("127.0.0.1", cport), vehicle_gcs_addr, ("127.0.0.1", daemon_port)))
    ]
    for t in threads:
        t.start()
    time.sleep(5.0)
    stop.set()
    for t in threads:
        t.join(5)
    out = p.stdout.read()
    p.wait(timeout=60)
    drain.join(10)
    assert p.returncode == 0, out
    s = json.loads((tmp_path / "summary.json").read_text())
    sent = [c[0] for c in counts]
    assert min(sent) > 20_000, sent  # ≥ 4k/s actually sent into each port
    # control kept its rate through the flood: ≥ 90 % of the nominal ticks
    assert s["ticks"] >= 0.9 * s["expected_ticks"], (s["ticks"], s["expected_ticks"])
    assert s["dropped_packets"] > 1000  # the garbage was counted, not acted on
    assert s["faults"]["dropped"] > 10_000  # the daemon's share: foreign datagrams dropped unparsed
    assert s["final_abs_error_rad"]["chi"] < 0.05 and s["final_abs_error_rad"]["gamma"] < 0.05
    # the strict flag (issue #11): this 9 s run starts outside the region E, so only its tail can be certified;
    # the flags themselves are re-checked tick by tick in test_run_loopback
    assert s["certified_nominal_fraction"] > 0.0 and s["in_region_fraction"] > 0.0
    gcs.close()
