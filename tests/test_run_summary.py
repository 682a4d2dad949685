"""fcbridge.run's summary bookkeeping: every dropped frame is counted once in summary.json's dropped_packets."""

import math

from fcbridge.config import load_config
from fcbridge.daemon.loop import ControllerDaemon
from fcbridge.daemon.options import DaemonOptions
from fcbridge.link.framing import MavCodec
from fcbridge.link.messages.telemetry import AttitudeTelemetry, attitude_to_wire
from fcbridge.run import _dropped
from support.fakes import CaptureLink


def test_dropped_packets_counts_each_dropped_frame_once():
    daemon = ControllerDaemon(load_config(None), DaemonOptions(enforce_solve_budget=False), link=CaptureLink())
    vehicle = MavCodec(1, 1)
    good = vehicle.encode(attitude_to_wire(AttitudeTelemetry(1000, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0)))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    # a non-finite field: packed by hand, a sender's own codec would refuse it
    nan = vehicle.encode(attitude_to_wire(AttitudeTelemetry(1001, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0)))
    msg = vehicle.mav.decode(bytearray(nan))
    msg.roll = math.nan
    nan = msg.pack(vehicle.mav, force_mavlink1=False)
    for dg in (bytes(bad_crc), nan, b"\xfd\x00garbage"):
        daemon.process_datagram(dg)
    dropped_frames = int(sum(daemon.codec.counters().dropped.values()))
    assert dropped_frames == 3
    assert _dropped(daemon.faults(), {}) == dropped_frames
    daemon.close()


def test_dropped_packets_adds_the_vehicle_side():
    daemon = ControllerDaemon(load_config(None), DaemonOptions(enforce_solve_budget=False), link=CaptureLink())
    vrep = {"codec_dropped": {"companion": 2, "gcs": 1}, "foreign_dropped": {"companion": 4}}
    assert _dropped(daemon.faults(), vrep) == 7
    daemon.close()
