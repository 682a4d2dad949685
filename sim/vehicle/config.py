"""The simulated vehicle's configuration: links, stream rates, telemetry noise, limits, and its parameter table."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from fcbridge.link.constants import AUTOPILOT_COMPONENT_ID, COMPANION_COMPONENT_ID, PlaneMode, mavlink
from fcbridge.link.signing import SigningConfig
from fcbridge.link.transports.registry import parse_url
from fcbridge.validation import (
    COMPANION_TIMEOUT_S,
    RATE_HZ,
    TARGET_TIMEOUT_S,
    Bound,
    ConfigError,
    bound_of,
    need,
    need_finite,
    need_in_range,
    need_int,
)
from sim.vehicle.links import (
    LINK_RATE_MAX,
    STREAM_GROUPS,
    Link,
    StreamRates,
)

__all__ = ["NoiseConfig", "VehicleConfig"]

_MSG = mavlink
_POS = Bound(0.0, math.inf, lo_open=True)
_NONNEG = Bound(0.0, math.inf)
# the lockstep wait for the daemon's target: past a minute a stalled daemon is not worth waiting for
_LOCKSTEP_TIMEOUT_S = Bound(0.0, 60.0, lo_open=True, unit="s")


@dataclass(frozen=True, slots=True)
class NoiseConfig:
    """Seeded Gaussian noise on the reported telemetry (standard deviations; all 0 = off)."""

    seed: int = 0
    attitude_std_rad: float = 0.0
    rate_std_rad_s: float = 0.0
    velocity_std_m_s: float = 0.0
    position_std_m: float = 0.0
    load_factor_std: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "seed":
                continue
            need_in_range(f"vehicle.noise.{f.name}", getattr(self, f.name), _NONNEG)

    @property
    def enabled(self) -> bool:
        return any(getattr(self, name) > 0.0 for name in _NOISE_STD_FIELDS)


# the standard deviations of NoiseConfig (every field but the seed): measure() asks `enabled` every step
_NOISE_STD_FIELDS = tuple(f.name for f in fields(NoiseConfig) if f.name != "seed")


@dataclass(frozen=True, slots=True)
class VehicleConfig:
    """Configuration of the simulated vehicle; defaults are the loopback setup of docs/design.md §6.

    companion_url: link to the daemon, "udpin:127.0.0.1:14560" (port 0 = ephemeral).
    gcs_url: link to the ground station, "udpout:127.0.0.1:14550"; None for no GCS link.
    lockstep: step the aircraft only when the daemon's target for the current time arrives.
    control_rate_hz: 100; the lockstep period 1000/rate must be a whole number of ms.
    physics_rate_hz: 100; an integer multiple of control_rate_hz (physics substeps per period).
    duration_s: stop after this much simulated flight (aircraft time_s); 0 = run until stopped.
    lockstep_timeout_s: 1.0 s of wall time without the awaited target = link loss.
    idle_telemetry_hz: 10; cap on companion telemetry while lockstep is not stepping.
    target_timeout_s: 0.5 s per-axis target timeout, then wings level (param GUID_TIMEOUT).
    companion_timeout_s: 0.8 s of silence from the companion = link lost (param CMP_TIMEOUT); under 1 s.
    roll_limit_deg: 60, |φ| clip for targets (param ROLL_LIMIT_DEG).
    load_factor_min / load_factor_max: 0 / 3 g clip for targets (params NZ_LIM_MIN / NZ_LIM_MAX).
    cruise_airspeed_m_s: airspeed held with throttle; None = the aircraft's initial airspeed.
    home_*: the home position (ArduPilot SITL's CMAC field); NED (0, 0, 0) is home.
    gcs_rates: StreamRates for the GCS link (params SR0_*); None = the personality's defaults
        (fcbridge: StreamRates()).
    companion_rates: StreamRates for the companion (params SR1_*); None = the personality's defaults
        (fcbridge: ATTITUDE, GLOBAL_POSITION_INT and SCALED_IMU at the control rate, the rest as the GCS defaults).
    autopilot: the personality, "fcbridge" (default, lockstep-capable), "ardupilot" or "px4" (real time only).
    pitch_time_constant_s: 0.5, the angle personalities' first-order pitch attitude loop (PTCH2SRV_TCONST / FW_P_TC).
    pitch_limit_max_deg / pitch_limit_min_deg: 20 / −25, their pitch target clip (ArduPlane's defaults).
    initial_mode: the ArduPlane mode at boot (MANUAL).
    statustext_interval_s: 1.0, minimum spacing of repeated warnings of one kind.
    gcs_named_value_max_hz: 10, per-name cap on the daemon's NAMED_VALUE_FLOAT forwarded to the
        GCS (0 = no cap); HEARTBEAT, PARAM_VALUE, STATUSTEXT, COMMAND_ACK are never capped.
    tlog_path: write a tlog of everything sent and received; None = no log.
    noise: NoiseConfig, seeded telemetry noise (off by default).
    signing: optional MAVLink 2 signing on both links.
    max_datagram_bytes: 4096, larger datagrams are dropped.
    """

    companion_url: str = "udpin:127.0.0.1:14560"
    gcs_url: str | None = "udpout:127.0.0.1:14550"
    lockstep: bool = False
    control_rate_hz: float = 100.0
    physics_rate_hz: float = 100.0
    duration_s: float = 0.0
    lockstep_timeout_s: float = 1.0
    idle_telemetry_hz: float = 10.0
    target_timeout_s: float = 0.5
    companion_timeout_s: float = 0.8
    roll_limit_deg: float = 60.0
    load_factor_min: float = 0.0
    load_factor_max: float = 3.0
    cruise_airspeed_m_s: float | None = None
    home_latitude_deg: float = -35.363261
    home_longitude_deg: float = 149.165230
    home_altitude_m: float = 584.0
    gcs_rates: StreamRates | None = None
    companion_rates: StreamRates | None = None
    initial_mode: PlaneMode = PlaneMode.MANUAL
    statustext_interval_s: float = 1.0
    gcs_named_value_max_hz: float = 10.0
    tlog_path: str | None = None
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    signing: SigningConfig | None = None
    max_datagram_bytes: int = 4096
    system_id: int = 1
    component_id: int = AUTOPILOT_COMPONENT_ID
    companion_component_id: int = COMPANION_COMPONENT_ID
    autopilot: str = "fcbridge"
    pitch_time_constant_s: float = 0.5
    pitch_limit_max_deg: float = 20.0
    pitch_limit_min_deg: float = -25.0

    def __post_init__(self) -> None:
        self._check_autopilot()
        for name, url in (("companion_url", self.companion_url), ("gcs_url", self.gcs_url)):
            if url is None and name == "gcs_url":
                continue
            try:
                parse_url(url)  # type: ignore[arg-type]
            except ValueError as exc:
                raise ConfigError(f"vehicle.{name}: {exc}") from None
        for name in ("control_rate_hz", "physics_rate_hz", "idle_telemetry_hz", "statustext_interval_s"):
            need_in_range(f"vehicle.{name}", getattr(self, name), _POS)
        self._check_rates()
        # the vehicle flies the scenario's duration plus two periods, so the scenario's own bound is not it
        need_in_range("vehicle.duration_s", self.duration_s, _NONNEG)
        need_in_range("vehicle.gcs_named_value_max_hz", self.gcs_named_value_max_hz, _NONNEG)
        need_in_range("vehicle.target_timeout_s", self.target_timeout_s, TARGET_TIMEOUT_S)
        need_in_range("vehicle.companion_timeout_s", self.companion_timeout_s, COMPANION_TIMEOUT_S)
        need_in_range("vehicle.lockstep_timeout_s", self.lockstep_timeout_s, _LOCKSTEP_TIMEOUT_S)
        # the same ranges as the daemon's FCB_ROLL_MAX / FCB_NZ_MIN / FCB_NZ_MAX and the config's limits
        need_in_range("vehicle.roll_limit_deg", self.roll_limit_deg, bound_of("limits.roll_max_deg"))
        need_in_range("vehicle.load_factor_min", self.load_factor_min, bound_of("limits.load_factor_min"))
        need_in_range("vehicle.load_factor_max", self.load_factor_max, bound_of("limits.load_factor_max"))
        # cannot fail while the two ranges keep trim between them; kept in case a range moves
        need(
            self.load_factor_min < self.load_factor_max,
            "vehicle.load_factor_min",
            "< load_factor_max",
            self.load_factor_min,
        )
        if self.cruise_airspeed_m_s is not None:
            need_in_range("vehicle.cruise_airspeed_m_s", self.cruise_airspeed_m_s, _POS)
        need_in_range(
            "vehicle.home_latitude_deg",
            self.home_latitude_deg,
            Bound(-89.0, 89.0, lo_open=True, hi_open=True, unit="deg"),
        )
        need_in_range("vehicle.home_longitude_deg", self.home_longitude_deg, Bound(-180.0, 180.0, unit="deg"))
        need_finite("vehicle.home_altitude_m", self.home_altitude_m)
        need(isinstance(self.initial_mode, PlaneMode), "vehicle.initial_mode", "a PlaneMode", self.initial_mode)
        need_int("vehicle.max_datagram_bytes", self.max_datagram_bytes, Bound(280, 65507))
        for name in ("system_id", "component_id", "companion_component_id"):
            need_int(f"vehicle.{name}", getattr(self, name), Bound(1, 255))
        for link in Link:
            rates = self.rates_for(link)
            for group in STREAM_GROUPS:
                v = getattr(rates, group.attr)
                need(
                    v <= LINK_RATE_MAX[link], f"vehicle.{link.value}_rates.{group.attr}", f"<= {LINK_RATE_MAX[link]}", v
                )

    def _check_rates(self) -> None:
        """The control rate is the daemon's FCB_RATE_HZ range with a whole-ms period; physics a multiple of it."""
        need_in_range("vehicle.control_rate_hz", self.control_rate_hz, RATE_HZ)
        period_ms = 1000.0 / self.control_rate_hz
        need(
            abs(period_ms - round(period_ms)) < 1e-9,
            "vehicle.control_rate_hz",
            "a rate whose period is a whole number of ms",
            self.control_rate_hz,
        )
        ratio = self.physics_rate_hz / self.control_rate_hz
        need(
            abs(ratio - round(ratio)) < 1e-9 and round(ratio) >= 1,
            "vehicle.physics_rate_hz",
            "an integer multiple of control_rate_hz",
            self.physics_rate_hz,
        )

    def _check_autopilot(self) -> None:
        # the name itself is checked where the personality is looked up (personalities.personality_for)
        need(isinstance(self.autopilot, str) and bool(self.autopilot), "vehicle.autopilot", "a name", self.autopilot)
        need_in_range("vehicle.pitch_time_constant_s", self.pitch_time_constant_s, Bound(0.2, 1.0, unit="s"))
        need_in_range(
            "vehicle.pitch_limit_max_deg", self.pitch_limit_max_deg, Bound(0.0, 90.0, lo_open=True, unit="deg")
        )
        need_in_range(
            "vehicle.pitch_limit_min_deg", self.pitch_limit_min_deg, Bound(-90.0, 0.0, hi_open=True, unit="deg")
        )

    @property
    def control_period_ms(self) -> int:
        return int(round(1000.0 / self.control_rate_hz))

    @property
    def physics_substeps(self) -> int:
        return int(round(self.physics_rate_hz / self.control_rate_hz))

    def rates_for(self, link: Link, defaults: StreamRates | None = None) -> StreamRates:
        """The link's stream rates: the configured ones, else the personality's ``defaults``, else fcbridge's."""
        own = self.gcs_rates if link is Link.GCS else self.companion_rates
        if own is not None:
            return own
        if defaults is not None:
            return defaults
        if link is Link.GCS:
            return StreamRates()
        r = int(round(self.control_rate_hz))
        return StreamRates(
            raw_sensors_hz=r, extended_status_hz=1, position_hz=r, extra1_hz=r, extra2_hz=4, extra3_hz=10
        )
