"""fcbridge: a MAVLink flight-control bridge running a certified MIMO PID with online gain compensation."""

__version__ = "0.1.0"
