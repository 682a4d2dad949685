"""MAVSDK calls the ground-station tests share."""

from __future__ import annotations

from mavsdk.plugins.param.param import Param, ParamError, ParamResult, ProtocolVersion


def select_component(param: Param, component_id: int) -> None:
    """Point the Param plugin at one component of the system (its parameter protocol v1)."""
    try:
        param.select_component(component_id, ProtocolVersion.V1)
    except ParamError as exc:
        # mavsdk 4.1's binding reports UNKNOWN although the selection takes effect (the tests check the names)
        if exc.result != ParamResult.UNKNOWN:
            raise
