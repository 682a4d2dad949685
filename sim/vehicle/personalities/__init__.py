"""Autopilot personalities of the simulated vehicle (fcbridge, ardupilot, px4) and their registry."""

from sim.vehicle.personalities.ardupilot import ARDUPILOT
from sim.vehicle.personalities.base import Personality
from sim.vehicle.personalities.fcbridge import FCBRIDGE
from sim.vehicle.personalities.px4 import PX4

__all__ = ["get_personality", "personality_names"]

_ALL = {p.name: p for p in (FCBRIDGE, ARDUPILOT, PX4)}


def personality_names() -> tuple[str, ...]:
    """The --autopilot choices, the default (fcbridge) first."""
    return tuple(_ALL)


def get_personality(name: str) -> Personality:
    """The personality called name; raises ValueError naming the choices."""
    try:
        return _ALL[name]
    except KeyError:
        raise ValueError(f"unknown autopilot {name!r}: choose from {', '.join(_ALL)}") from None
