"""Built-in scenarios besides the paper default, as config overrides (config/*.toml spell them out)."""

from __future__ import annotations

__all__ = ["JSBSIM_SCENARIO"]

# config/jsbsim.toml as overrides of the paper default: a steady climbing right turn J3Cub can trim at
# 25 m/s, turning away from the reference; limits are what the airframe can hold (see that file)
JSBSIM_SCENARIO: tuple[str, ...] = (
    "scenario.flight_path0_deg=4.0",
    "scenario.roll0_deg=30.0",
    "scenario.load_factor0=1.152",
    "scenario.disturbance_level=0.0",
    "limits.roll_max_deg=45.0",
    "limits.load_factor_max=1.5",
)
