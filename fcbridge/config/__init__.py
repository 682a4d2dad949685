"""Scenario and controller configuration: TOML in, validated frozen dataclasses out.

The dataclass defaults are the paper scenario (the embedded default); `config/paper.toml`
spells the same values out with their reasons. Every key is validated at load with an error
naming its dotted path, and `--set section.key=value` overrides go through the same checks.

The sections live by what they configure (`scenario`, `control`, `vehicle`), the whole `Config`
in `model`, reading and writing TOML in `toml_io`; every name is importable from here.
"""

from fcbridge.config.control import (
    BaselineConfig,
    CertificateConfig,
    CompensationConfig,
    ControllerConfig,
    DesignConfig,
    LimitsConfig,
    LqrConfig,
    PaperGainsConfig,
)
from fcbridge.config.model import Config
from fcbridge.config.scenario import AtmosphereConfig, ScenarioConfig
from fcbridge.config.toml_io import apply_overrides, config_from_dict, config_to_toml, load_config, read_toml
from fcbridge.config.vehicle import ACTUATION_MODES, ActuationConfig, AutopilotConfig
from fcbridge.validation import ConfigError

__all__ = [
    "ACTUATION_MODES",
    "ActuationConfig",
    "AtmosphereConfig",
    "AutopilotConfig",
    "BaselineConfig",
    "CompensationConfig",
    "CertificateConfig",
    "Config",
    "ConfigError",
    "ControllerConfig",
    "DesignConfig",
    "LimitsConfig",
    "LqrConfig",
    "PaperGainsConfig",
    "ScenarioConfig",
    "apply_overrides",
    "config_from_dict",
    "config_to_toml",
    "load_config",
    "read_toml",
]
