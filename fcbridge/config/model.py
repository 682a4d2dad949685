"""The whole configuration: one frozen section dataclass per TOML table, in the order `config show` prints them."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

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
from fcbridge.config.scenario import AtmosphereConfig, ScenarioConfig
from fcbridge.config.vehicle import ActuationConfig, AutopilotConfig

__all__ = ["Config"]


@dataclass(frozen=True, slots=True)
class Config:
    """The whole effective configuration."""

    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    atmosphere: AtmosphereConfig = field(default_factory=AtmosphereConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    design: DesignConfig = field(default_factory=DesignConfig)
    compensation: CompensationConfig = field(default_factory=CompensationConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    paper: PaperGainsConfig = field(default_factory=PaperGainsConfig)
    baseline: BaselineConfig = field(default_factory=BaselineConfig)
    lqr: LqrConfig = field(default_factory=LqrConfig)
    certificate: CertificateConfig = field(default_factory=CertificateConfig)
    autopilot: AutopilotConfig = field(default_factory=AutopilotConfig)
    actuation: ActuationConfig = field(default_factory=ActuationConfig)

    def replace(self, **sections: Any) -> Config:
        return dataclasses.replace(self, **sections)
