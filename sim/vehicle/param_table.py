"""The vehicle's parameter table: target limits and timeouts, the SRn_* stream rates and the personality's own."""

from __future__ import annotations

from fcbridge.link.params import ParamDef, ParamTable, ParamType
from fcbridge.validation import COMPANION_TIMEOUT_S, TARGET_TIMEOUT_S, bound_of
from sim.vehicle.config import VehicleConfig
from sim.vehicle.links import LINK_PARAM_PREFIX, LINK_RATE_MAX, STREAM_GROUPS, Link, StreamRates
from sim.vehicle.personalities.base import Personality

__all__ = ["vehicle_param_definitions", "vehicle_params"]


def vehicle_param_definitions(config: VehicleConfig, personality: Personality) -> tuple[ParamDef, ...]:
    """The vehicle's parameters, defaults taken from the config and the personality."""
    own = personality.params(config)
    names = {d.name for d in own}  # a personality's own definition (ArduPlane's GUID_TIMEOUT) replaces the shared one
    defs = [*_limit_param_definitions(config), *_stream_param_definitions(config, personality.default_rates())]
    return (*(d for d in defs if d.name not in names), *own)


def vehicle_params(config: VehicleConfig, personality: Personality) -> ParamTable:
    """The parameter table, with the cross-check that keeps NZ_LIM_MIN < NZ_LIM_MAX; a value outside a
    parameter's range is clamped to it; integers travel as the personality's autopilot sends them."""
    return ParamTable(
        vehicle_param_definitions(config, personality),
        validators={
            "NZ_LIM_MIN": lambda v, cur: None if v < cur["NZ_LIM_MAX"] else "must be < NZ_LIM_MAX",
            "NZ_LIM_MAX": lambda v, cur: None if v > cur["NZ_LIM_MIN"] else "must be > NZ_LIM_MIN",
        },
        clamp_to_range=True,
        int32_encoding=personality.int32_encoding,
    )


def _limit_param_definitions(config: VehicleConfig) -> list[ParamDef]:
    """The target limits and timeouts (ROLL_LIMIT_DEG, NZ_LIM_*, GUID_TIMEOUT, CMP_TIMEOUT)."""
    real = ParamType.REAL32
    return [
        # the config's bounds, so a value the loader accepts is one PARAM_SET accepts and the reverse
        ParamDef(
            "ROLL_LIMIT_DEG",
            real,
            config.roll_limit_deg,
            *bound_of("limits.roll_max_deg").closed(),
            "Bank angle limit for GUIDED targets",
            "deg",
        ),
        ParamDef(
            "NZ_LIM_MIN",
            real,
            config.load_factor_min,
            *bound_of("limits.load_factor_min").closed(),
            "Minimum load factor for GUIDED targets",
            "g",
        ),
        ParamDef(
            "NZ_LIM_MAX",
            real,
            config.load_factor_max,
            *bound_of("limits.load_factor_max").closed(),
            "Maximum load factor for GUIDED targets",
            "g",
        ),
        ParamDef(
            "GUID_TIMEOUT",
            real,
            config.target_timeout_s,
            *TARGET_TIMEOUT_S.closed(),
            "Per-axis target timeout, then wings level",
            "s",
        ),
        ParamDef(
            "CMP_TIMEOUT",
            real,
            config.companion_timeout_s,
            *COMPANION_TIMEOUT_S.closed(),
            "Companion link-loss timeout",
            "s",
        ),
    ]


def _stream_param_definitions(config: VehicleConfig, defaults: StreamRates | None) -> list[ParamDef]:
    """The per-link stream rates, ArduPilot's SRn_* (GCS link first, then the companion's)."""
    defs = []
    for link in (Link.GCS, Link.COMPANION):
        rates = config.rates_for(link, defaults)
        for group in STREAM_GROUPS:
            defs.append(
                ParamDef(
                    LINK_PARAM_PREFIX[link] + group.suffix,
                    ParamType.INT32,
                    getattr(rates, group.attr),
                    0,
                    LINK_RATE_MAX[link],
                    f"{link.value} link stream rate ({group.suffix})",
                    "Hz",
                )
            )
    return defs
