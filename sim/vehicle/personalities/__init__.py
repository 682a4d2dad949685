"""Autopilot personalities of the simulated vehicle (fcbridge, ardupilot, px4) and their registry."""

from fcbridge.validation import ConfigError, need
from sim.vehicle.config import VehicleConfig
from sim.vehicle.personalities.ardupilot import ArduPlanePersonality
from sim.vehicle.personalities.base import Personality
from sim.vehicle.personalities.fcbridge import FcbridgePersonality
from sim.vehicle.personalities.px4 import Px4Personality

__all__ = ["get_personality", "personality_for", "personality_names"]

_ALL: dict[str, Personality] = {p.name: p for p in (FcbridgePersonality(), ArduPlanePersonality(), Px4Personality())}


def personality_names() -> tuple[str, ...]:
    """The --autopilot choices, the default (fcbridge) first."""
    return tuple(_ALL)


def get_personality(name: str) -> Personality:
    """The personality called name; raises ValueError naming the choices."""
    try:
        return _ALL[name]
    except KeyError:
        raise ValueError(f"unknown autopilot {name!r}: choose from {', '.join(_ALL)}") from None


def personality_for(config: VehicleConfig) -> Personality:
    """The configured personality, checked against the config; raises ConfigError (unknown name, lockstep)."""
    try:
        personality = get_personality(config.autopilot)
    except ValueError as exc:
        raise ConfigError(f"vehicle.autopilot: {exc}") from None
    need(
        not config.lockstep or personality.lockstep_capable,
        "vehicle.lockstep",
        f"False for autopilot {config.autopilot!r} (it flies in real time only)",
        config.lockstep,
    )
    return personality
