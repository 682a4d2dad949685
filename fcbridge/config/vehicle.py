"""How the vehicle is flown: [autopilot] (the daemon on a real autopilot) and [actuation] (the offline loop's plant input)."""

from __future__ import annotations

from dataclasses import dataclass

from fcbridge.config.checks import check_bounds
from fcbridge.validation import need_choice

__all__ = ["AutopilotConfig", "ACTUATION_MODES", "ActuationConfig", "ENGAGE_POLICIES", "SAFE_MODES"]

#: who may put the vehicle in the engaged mode for the daemon to fly: only the daemon itself, or anyone
ENGAGE_POLICIES = ("daemon", "any")
#: the autopilot mode the daemon commands after a stale-telemetry hold (ArduPlane LOITER / RTL, PX4 Hold / RTL)
SAFE_MODES = ("loiter", "rtl")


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
    (fcbridge.daemon.profiles.pitch_loop); pitch_time_constant_s: the pitch lag its rate feed-forward
    assumes, 0 = none; flight_path_gain and pitch_time_constant_s unset (None) = the profile's own design
    (ardupilot: 0.25 and 0.1 s, on ArduPlane's identified pitch response; px4: 2.0 and 0.5 s, a
    first-order FW_P_TC loop), a value set always wins; exit_mode: custom mode set on exit, −1 = the mode the
    vehicle had before engaging (never a manual mode: the safe mode instead); engage_on: "daemon" = only a
    mode the daemon set itself is flown, and once the vehicle leaves it (a failsafe, the pilot, a ground
    station) the daemon holds for the rest of the session, "any" = whoever selects the mode hands over;
    hold_s: on stale telemetry, wings level at trim pitch for this long (kept under the autopilot's guided
    timeout), then safe_mode ("loiter" or "rtl") is commanded. PX4's thrust: trim ``thrust`` plus a PI loop on
    the VFR_HUD airspeed toward the trim airspeed (airspeed_gain, airspeed_integral_gain; 0 and 0 = constant
    thrust), the trim and the output clipped to thrust_min..thrust_max; airspeed_trim_m_s 0 = FW_AIRSPD_TRIM if PX4 reports it, else
    scenario.airspeed_m_s (fcbridge.daemon.profiles.airspeed_loop). link_capacity_bytes_s: the capacity of a
    UDP/TCP link (a radio behind it), 0 = unlimited; a serial link's is its baud / 10 (fcbridge.daemon.link_budget).; stall_guard: below the autopilot's minimum
    airspeed (its parameter, else min_airspeed_m_s) + stall_margin_m_s the daemon levels the wings and
    stops commanding nose-up until it is stall_hysteresis_m_s above that again (fcbridge.daemon.stall_guard). The bounds (fcbridge.validation) keep every combination valid: the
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
    flight_path_gain: float | None = None
    incidence_time_constant_s: float = 1.0
    max_lead_deg: float = 5.0
    pitch_time_constant_s: float | None = None
    exit_mode: int = -1
    engage_on: str = "daemon"
    hold_s: float = 2.0
    safe_mode: str = "loiter"
    airspeed_gain: float = 0.1
    airspeed_integral_gain: float = 0.03
    thrust_min: float = 0.05
    thrust_max: float = 1.0
    airspeed_trim_m_s: float = 0.0
    link_capacity_bytes_s: float = 0.0
    stall_guard: bool = True
    min_airspeed_m_s: float = 10.0
    stall_margin_m_s: float = 5.0
    stall_hysteresis_m_s: float = 2.0

    def __post_init__(self) -> None:
        check_bounds(self, "autopilot")
        need_choice("autopilot.engage_on", self.engage_on, ENGAGE_POLICIES)
        need_choice("autopilot.safe_mode", self.safe_mode, SAFE_MODES)


#: how the offline closed loop's plant takes the controller's (φ_cmd, n_cmd)
ACTUATION_MODES = ("direct", "ardupilot")


@dataclass(frozen=True, slots=True)
class ActuationConfig:
    """How the offline closed loop (and so the sweeps) actuates its plant, on either plant.

    mode: "direct" flies (φ_cmd, n_cmd) as commanded (the paper's u); "ardupilot" flies them as the
    loopback's ardupilot personality does: the daemon's n_z → θ outer loop ([autopilot]), then ArduPlane's
    first-order pitch attitude loop. pitch_time_constant_s: that loop's τ (PTCH2SRV_TCONST, 0.5 s; also the
    simulated vehicle's, in the parameter's range 0.2–1 s). pitch_delay_s: a transport delay of the pitch
    target before that loop acts on it (0: none); pitch_rate_max_deg_s: the loop's pitch-rate limit, |θ̇| ≤ it
    (PTCH_RATE_MAX; 0: none). The daemon's own assumed τ is autopilot.pitch_time_constant_s, set apart.
    """

    mode: str = "direct"
    pitch_time_constant_s: float = 0.5
    pitch_delay_s: float = 0.0
    pitch_rate_max_deg_s: float = 0.0

    def __post_init__(self) -> None:
        need_choice("actuation.mode", self.mode, ACTUATION_MODES)
        check_bounds(self, "actuation")
