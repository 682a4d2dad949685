"""Scenario and controller configuration: TOML in, validated frozen dataclasses out.

The dataclass defaults are the paper scenario (the embedded default); `config/paper.toml`
spells the same values out with their reasons. Every key is validated at load with an error
naming its dotted path, and `--set section.key=value` overrides go through the same checks.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fcbridge.control.faults import FAULT_KINDS
from fcbridge.validation import (
    CONFIG_BOUNDS,
    ConfigError,
    is_number,
    need,
    need_choice,
    need_finite,
    need_in_range,
    need_int,
    need_subset,
)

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
]


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_bounds(section: Any, path: str) -> None:
    """Check every field of a section that has a declared bound (validation.CONFIG_BOUNDS)."""
    for f in dataclasses.fields(section):
        key = f"{path}.{f.name}"
        bound = CONFIG_BOUNDS.get(key)
        if bound is None:
            continue
        value = getattr(section, f.name)
        if f.type in ("int", int):
            need_int(key, value, bound)
        else:
            need_in_range(key, value, bound)


@dataclass(frozen=True, slots=True)
class ScenarioConfig:
    """The experiment: T, dt, seed, airspeed, initial state and input, references, disturbance.

    disturbance_level is the paper's L: d ~ U(−L/2, L/2) rad/s per channel, drawn every dt_s.
    """

    duration_s: float = 20.0
    dt_s: float = 0.01
    seed: int = 12345
    airspeed_m_s: float = 25.0
    course0_deg: float = 60.0
    flight_path0_deg: float = 45.0
    roll0_deg: float = 60.0
    load_factor0: float = 1.0
    course_ref_deg: float = 0.0
    flight_path_ref_deg: float = 0.0
    disturbance_level: float = 0.5

    def __post_init__(self) -> None:
        _check_bounds(self, "scenario")
        ms = 1000.0 * self.dt_s
        # the vehicle's lockstep stamps each tick with MAVLink's time_boot_ms (whole milliseconds)
        need(abs(ms - round(ms)) < 1e-9, "scenario.dt_s", "a whole number of milliseconds", self.dt_s)

    @property
    def ticks(self) -> int:
        return int(round(self.duration_s / self.dt_s))

    @property
    def x0(self) -> np.ndarray:
        return np.radians([self.course0_deg, self.flight_path0_deg])

    @property
    def u0(self) -> np.ndarray:
        return np.array([math.radians(self.roll0_deg), self.load_factor0])

    @property
    def reference(self) -> np.ndarray:
        return np.radians([self.course_ref_deg, self.flight_path_ref_deg])


@dataclass(frozen=True, slots=True)
class AtmosphereConfig:
    """JSBSim's atmosphere: its own turbulence and a steady wind (the kinematic plant ignores this section).

    turbulence: none | milspec | tustin, JSBSim's two Dryden (MIL-F-8785C) models, seeded from scenario.seed;
    severity: light | moderate | severe (MIL-F-8785C's levels; the JSBSim plant maps them to its severity
    index and to W20, the wind at 20 ft that sets the intensity below 1000 ft); windspeed_20ft_m_s > 0
    overrides that W20 (0: the level's). wind_north_m_s, wind_east_m_s: where the air moves to (NED),
    at most 10 m/s together. With wind the controller's χ and γ are ground-track angles (from the NED
    velocity, as an autopilot's GPS gives them); the plant still holds airspeed.
    """

    turbulence: str = "none"
    severity: str = "moderate"
    windspeed_20ft_m_s: float = 0.0
    wind_north_m_s: float = 0.0
    wind_east_m_s: float = 0.0

    def __post_init__(self) -> None:
        need_choice("atmosphere.turbulence", self.turbulence, ("none", "milspec", "tustin"))
        need_choice("atmosphere.severity", self.severity, ("light", "moderate", "severe"))
        need(
            _finite(self.windspeed_20ft_m_s) and 0 <= self.windspeed_20ft_m_s <= 40,
            "atmosphere.windspeed_20ft_m_s",
            "in [0, 40] m/s (0: the severity's)",
            self.windspeed_20ft_m_s,
        )
        for name in ("wind_north_m_s", "wind_east_m_s"):
            need_finite(f"atmosphere.{name}", getattr(self, name))
        speed = math.hypot(self.wind_north_m_s, self.wind_east_m_s)
        need(speed <= 10.0, "atmosphere.wind_north_m_s/wind_east_m_s", "a wind speed ≤ 10 m/s", round(speed, 6))


@dataclass(frozen=True, slots=True)
class LimitsConfig:
    """Command limits |φ| ≤ roll_max, n_z ∈ [nz_min, nz_max], |φ̇| ≤ roll_rate_max, |ṅ_z| ≤ nz_rate_max."""

    roll_max_deg: float = 60.0
    load_factor_min: float = 0.0
    load_factor_max: float = 3.0
    roll_rate_max_deg_s: float = 60.0
    load_factor_rate_max_per_s: float = 2.0

    def __post_init__(self) -> None:
        _check_bounds(self, "limits")


@dataclass(frozen=True, slots=True)
class DesignConfig:
    """Stage 1: method (sound GEVP, sound H∞, paper EVP1) and its bounds."""

    method: str = "sound"
    k_max: float = 5.0
    kappa: float = 100.0
    alpha_max: float = 20.0
    bisection_steps: int = 25
    hinf_alpha: float = 0.5
    eps_p: float = 1.0
    eps_q: float = 1.0

    def __post_init__(self) -> None:
        need_choice("design.method", self.method, ("sound", "hinf", "paper"))
        _check_bounds(self, "design")


@dataclass(frozen=True, slots=True)
class CompensationConfig:
    """Stage 2: δ box, ρ regulariser, τ_min accepted, backend (fast = compiled interior point, falling
    back to Clarabel if not built; clarabel direct; cvxpy DPP; rebuild),
    the real-time solve budget, and fault injection for testing (fault_rate = 0: off)."""

    delta: float = 2.0
    rho: float = 1e-4
    tau_min: float = 1e-3
    backend: str = "fast"
    solve_budget_ms: float = 5.0
    fault_rate: float = 0.0
    fault_kinds: tuple[str, ...] = FAULT_KINDS
    fault_seed: int = 0

    def __post_init__(self) -> None:
        _check_bounds(self, "compensation")
        need_choice("compensation.backend", self.backend, ("clarabel", "fast", "cvxpy", "rebuild"))
        need_subset("compensation.fault_kinds", self.fault_kinds, FAULT_KINDS)


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """Which K the controller flies and which ΔK: gains ∈ {design, paper, decoupled, lqr, file},
    compensation ∈ {online, off, paper_fixed, fixed}; gains_file for gains = "file"; delta_k_fixed : (m, 2n)
    = (ΔKp | ΔKi), the constant ΔK of compensation = "fixed" (e.g. a sweep's calibrated time-mean of online ΔK;
    its ‖·‖₂ ≤ design.k_max is checked where the controller is built, the one place both sections meet)."""

    gains: str = "design"
    compensation: str = "online"
    gains_file: str = ""
    delta_k_fixed: tuple[tuple[float, ...], ...] = ()

    def __post_init__(self) -> None:
        need_choice("controller.gains", self.gains, ("design", "paper", "decoupled", "lqr", "file"))
        need_choice("controller.compensation", self.compensation, ("online", "off", "paper_fixed", "fixed"))
        need(
            self.gains != "file" or bool(self.gains_file),
            "controller.gains_file",
            'set when gains = "file"',
            self.gains_file,
        )
        dk = self.delta_k_fixed
        # m × 2n = 2 × 4 for the (χ, γ) plant with inputs (φ, n_z)
        ok = len(dk) == 0 or (len(dk) == 2 and all(len(r) == 4 and all(_finite(c) for c in r) for r in dk))
        need(ok, "controller.delta_k_fixed", "empty or a finite 2×4 array (ΔKp | ΔKi)", dk)
        need(
            self.compensation != "fixed" or len(dk) > 0,
            "controller.delta_k_fixed",
            'set when compensation = "fixed"',
            dk,
        )


@dataclass(frozen=True, slots=True)
class PaperGainsConfig:
    """The gains printed in the paper (Sec. 4): Kp = kp I, Ki = ki I and the reported ΔKp, ΔKi."""

    kp: float = 1.0159
    ki: float = 2.0406
    delta_kp: tuple[tuple[float, ...], ...] = ((-0.3809, -0.7744), (7.2946, 4.1368))
    delta_ki: tuple[tuple[float, ...], ...] = ((-1.4029, 0.0), (1.1045, 3.0609))

    def __post_init__(self) -> None:
        need_finite("paper.kp", self.kp)
        need_finite("paper.ki", self.ki)
        for name in ("delta_kp", "delta_ki"):
            v = getattr(self, name)
            ok = len(v) == 2 and all(len(r) == 2 and all(_finite(c) for c in r) for r in v)
            need(ok, f"paper.{name}", "a finite 2×2 array", v)


@dataclass(frozen=True, slots=True)
class BaselineConfig:
    """Decoupled SISO PID baseline: each channel ë = −b (Ki e + Kp ė) placed at s² + 2ζω s + ω²."""

    zeta: float = 0.9
    omega_n: float = 0.6

    def __post_init__(self) -> None:
        _check_bounds(self, "baseline")


@dataclass(frozen=True, slots=True)
class LqrConfig:
    """The LQR-designed PI baseline (gains = "lqr", fcbridge.control.lqr), weighted by Bryson's rule.

    Q = diag(1/ė_max², 1/e_max²) on ẽ = (ė, e) (both channels, rad), R = diag(1/u̇_max²) on the command rate with
    u̇_max the [limits] rate limits; R is then scaled up just enough for ‖K‖₂ ≤ design.k_max.
    error_max_deg: e_max, the error the loop should answer with the full command rate (at the paper's limits
    30° makes the k_max budget bind, so lqr and the sound design spend the same ‖K‖₂);
    error_rate_max_deg_s: ė_max, 0 = per channel the largest |χ̇|, |γ̇| the command value limits reach from trim.
    """

    error_max_deg: float = 30.0
    error_rate_max_deg_s: float = 0.0

    def __post_init__(self) -> None:
        _check_bounds(self, "lqr")
        # a rate a hair above 0 would weigh ė by ~1e12 and make the Riccati solve ill-conditioned
        need(
            self.error_rate_max_deg_s == 0 or self.error_rate_max_deg_s >= 0.1,
            "lqr.error_rate_max_deg_s",
            "0 (from the value limits) or ≥ 0.1 deg/s",
            self.error_rate_max_deg_s,
        )


def _is_finite(value: object) -> bool:
    """A finite real number (not a bool or a string)."""
    return is_number(value) and math.isfinite(float(value))  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class CertificateConfig:
    """The saturation-aware certificate (stage-1 region design and the per-tick flags).

    The envelope the region must cover: |φ| ≤ roll_max_deg, |γ| ≤ flight_path_max_deg, n_z ∈
    [load_factor_min, load_factor_max], V ∈ [airspeed_min_m_s, airspeed_max_m_s]. A value of 0 means
    "derive it": roll and n_z from [limits], V from scenario.airspeed_m_s, γ_max = max(|γ₀|, |γ_ref|) + 15°
    (at most 80°). d_bar_rad_s: the per-channel disturbance bound |d_i| ≤ d̄_i; empty = the scenario's L/2.
    The region is designed at beta_fraction × β* (β* the largest rate for which any region exists);
    a tick's sector rate must reach tau_min_fraction × β (the stated requirement behind lmi_ok).
    """

    roll_max_deg: float = 0.0
    flight_path_max_deg: float = 0.0
    load_factor_min: float = 0.0
    load_factor_max: float = 0.0
    airspeed_min_m_s: float = 0.0
    airspeed_max_m_s: float = 0.0
    d_bar_rad_s: tuple[float, ...] = ()
    beta_fraction: float = 0.5
    tau_min_fraction: float = 0.5
    bisection_steps: int = 10

    def __post_init__(self) -> None:
        p = "certificate"
        need(
            _is_finite(self.roll_max_deg) and 0 <= self.roll_max_deg < 85,
            f"{p}.roll_max_deg",
            "in [0, 85) deg (0: the roll limit)",
            self.roll_max_deg,
        )
        need(
            _is_finite(self.flight_path_max_deg) and 0 <= self.flight_path_max_deg <= 80,
            f"{p}.flight_path_max_deg",
            "in [0, 80] deg (0: derived from the scenario)",
            self.flight_path_max_deg,
        )
        need(
            _is_finite(self.load_factor_min) and -5 <= self.load_factor_min < 1,
            f"{p}.load_factor_min",
            "in [-5, 1)",
            self.load_factor_min,
        )
        need(
            _is_finite(self.load_factor_max) and (self.load_factor_max == 0 or 1 < self.load_factor_max <= 10),
            f"{p}.load_factor_max",
            "0 (the limit) or in (1, 10]",
            self.load_factor_max,
        )
        for name in ("airspeed_min_m_s", "airspeed_max_m_s"):
            v = getattr(self, name)
            need(_is_finite(v) and (v == 0 or 5 <= v <= 200), f"{p}.{name}", "0 (the scenario's) or in [5, 200] m/s", v)
        if self.airspeed_min_m_s and self.airspeed_max_m_s:
            need(
                self.airspeed_min_m_s <= self.airspeed_max_m_s,
                f"{p}.airspeed_max_m_s",
                "≥ airspeed_min_m_s",
                self.airspeed_max_m_s,
            )
        need(
            len(self.d_bar_rad_s) in (0, 2) and all(_is_finite(v) and 0 <= v <= 10 for v in self.d_bar_rad_s),
            f"{p}.d_bar_rad_s",
            "empty (L/2) or two values in [0, 10] rad/s",
            self.d_bar_rad_s,
        )
        need(
            _is_finite(self.beta_fraction) and 0 < self.beta_fraction < 1,
            f"{p}.beta_fraction",
            "in (0, 1)",
            self.beta_fraction,
        )
        need(
            _is_finite(self.tau_min_fraction) and 0 < self.tau_min_fraction <= 1,
            f"{p}.tau_min_fraction",
            "in (0, 1]",
            self.tau_min_fraction,
        )
        need(
            isinstance(self.bisection_steps, int) and 1 <= self.bisection_steps <= 60,
            f"{p}.bisection_steps",
            "an integer in [1, 60]",
            self.bisection_steps,
        )


@dataclass(frozen=True, slots=True)
class AutopilotConfig:
    """How the daemon flies a real autopilot (ArduPlane, PX4): telemetry streams, staleness, the pitch loop.

    telemetry_rate_hz: rate requested for ATTITUDE, GLOBAL_POSITION_INT and the IMU message;
    min_telemetry_rate_hz: a measured rate below this is warned about (STATUSTEXT and log);
    stale_after_s: attitude or velocity older than this on the daemon's clock → the daemon holds;
    reboot_jump_s: a time_boot_ms step back larger than this is an autopilot reboot;
    thrust: PX4's normalised thrust in [0, 1]; offboard_lead_s: targets streamed before OFFBOARD;
    pitch_min_deg / pitch_max_deg: pitch target limits when the autopilot does not report its own;
    flight_path_gain, incidence_time_constant_s, max_lead_deg: the n_z → pitch outer loop
    (fcbridge.daemon.profiles.pitch_loop); pitch_time_constant_s: the autopilot's pitch attitude time
    constant (PTCH2SRV_TCONST / FW_P_TC) its rate feed-forward assumes, 0 = none; exit_mode: custom mode set on exit, −1 = the mode the
    vehicle had before engaging. The bounds (fcbridge.validation) keep every combination valid: the
    slowest rate asked for still gives two samples within the shortest stale_after_s.
    """

    telemetry_rate_hz: float = 25.0
    min_telemetry_rate_hz: float = 10.0
    stale_after_s: float = 0.3
    reboot_jump_s: float = 1.0
    thrust: float = 0.5
    offboard_lead_s: float = 1.0
    pitch_min_deg: float = -15.0
    pitch_max_deg: float = 20.0
    flight_path_gain: float = 2.0
    incidence_time_constant_s: float = 1.0
    max_lead_deg: float = 5.0
    pitch_time_constant_s: float = 0.5
    exit_mode: int = -1

    def __post_init__(self) -> None:
        _check_bounds(self, "autopilot")


#: how the offline closed loop's plant takes the controller's (φ_cmd, n_cmd)
ACTUATION_MODES = ("direct", "ardupilot")


@dataclass(frozen=True, slots=True)
class ActuationConfig:
    """How the offline closed loop (and so the sweeps) actuates its plant, on either plant.

    mode: "direct" flies (φ_cmd, n_cmd) as commanded (the paper's u); "ardupilot" flies them as the
    loopback's ardupilot personality does: the daemon's n_z → θ outer loop ([autopilot]), then ArduPlane's
    first-order pitch attitude loop. pitch_time_constant_s: that loop's τ (PTCH2SRV_TCONST, 0.5 s; also the
    simulated vehicle's, in the parameter's range 0.2–1 s).
    """

    mode: str = "direct"
    pitch_time_constant_s: float = 0.5

    def __post_init__(self) -> None:
        need_choice("actuation.mode", self.mode, ACTUATION_MODES)
        _check_bounds(self, "actuation")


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


def _coerce(tp: Any, value: Any, path: str) -> Any:
    origin = typing.get_origin(tp)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{path} must be finite, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path} must be an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path} must be true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path} must be a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path} must be an array, got {value!r}")
        inner = typing.get_args(tp)[0]
        return tuple(_coerce(inner, v, f"{path}[{i}]") for i, v in enumerate(value))
    raise ConfigError(f"{path}: unsupported type {tp}")  # a bug in the config schema, not in the file


def _suggest(key: str, names: typing.Sequence[str]) -> str:
    close = difflib.get_close_matches(key, names, n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def _section(cls: type, data: Any, path: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"{path} must be a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for key in data:
        if key not in names:
            raise ConfigError(f"{path}.{key} is not a known key{_suggest(key, names)} (known: {', '.join(names)})")
    kwargs = {k: _coerce(hints[k], v, f"{path}.{k}") for k, v in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: {exc}") from exc


def config_from_dict(data: dict[str, Any]) -> Config:
    """Build and validate a Config from a parsed TOML document (missing keys take defaults)."""
    if not isinstance(data, dict):
        raise ConfigError("the configuration must be a TOML table")
    hints = typing.get_type_hints(Config)
    names = [f.name for f in dataclasses.fields(Config)]
    for key in data:
        if key not in names:
            raise ConfigError(f"[{key}] is not a known section{_suggest(key, names)} (known: {', '.join(names)})")
    return Config(**{k: _section(hints[k], v, k) for k, v in data.items()})


def _parse_override(item: str) -> tuple[list[str], Any]:
    if "=" not in item:
        raise ConfigError(f"--set expects KEY=VALUE with a dotted key, got {item!r}")
    key, raw = item.split("=", 1)
    parts = key.strip().split(".")
    if len(parts) != 2 or not all(parts):
        raise ConfigError(f"--set key must be section.key, got {key!r}")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # a bare word is a string, as users type it on a shell
    return parts, value


def apply_overrides(data: dict[str, Any], overrides: typing.Iterable[str]) -> dict[str, Any]:
    """Return a copy of the raw TOML dict with `section.key=value` overrides applied."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for item in overrides:
        (section, key), value = _parse_override(item)
        table = out.setdefault(section, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{section} must be a table")
        table[key] = value
    return out


def load_config(path: str | Path | None = None, overrides: typing.Iterable[str] = ()) -> Config:
    """Load a TOML scenario (None = the embedded paper default) and apply overrides."""
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"cannot read config file {p}: {exc.strerror or exc}") from exc
        except UnicodeDecodeError as exc:
            raise ConfigError(f"config file {p} is not UTF-8 text") from exc
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config file {p} is not valid TOML: {exc}") from exc
    try:
        return config_from_dict(apply_overrides(data, overrides))
    except ConfigError as exc:
        # name where the bad value came from: the file, or the command line
        raise ConfigError(f"{p}: {exc}" if path is not None else str(exc)) from None


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return str(v)


def config_to_toml(config: Config) -> str:
    """The effective configuration as TOML text (round-trips through load_config)."""
    lines: list[str] = []
    for f in dataclasses.fields(config):
        section = getattr(config, f.name)
        lines.append(f"[{f.name}]")
        for sf in dataclasses.fields(section):
            lines.append(f"{sf.name} = {_toml_value(getattr(section, sf.name))}")
        lines.append("")
    return "\n".join(lines)
