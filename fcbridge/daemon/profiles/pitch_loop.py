"""The outer loop that turns a commanded load factor into a pitch-angle target, for autopilots that take angles only.

ArduPlane (GUIDED) and PX4 (OFFBOARD, fixed wing) track a pitch *angle* from SET_ATTITUDE_TARGET and
ignore a pitch rate, so n_z,cmd must become θ_cmd. The loop is closed on the measured flight path:

    γ̇_cmd = g (n_cmd cos φ − cos γ) / V                         (the plant's γ equation, docs/design.md §1)
    γ_c   ← γ_c + dt γ̇_cmd,   clipped to |γ_c − γ| ≤ Δγ_max      (flight path the command would fly)
    α̂     ← α̂ + (dt / τ_α) (θ − γ − α̂)                          (θ − γ: incidence, low-passed)
    θ_cmd = clip(γ_c + α̂ + k_γ (γ_c − γ) + τ_p γ̇_cmd, θ_min, θ_max)

with φ, θ, γ measured. At engagement γ_c = γ and α̂ = θ − γ, so θ_cmd = θ (bumpless). The clip on
γ_c − γ bounds the windup when the autopilot cannot follow (pitch limit, stall protection).

The pitch response it is designed on (identified on ArduPlane 4.1 SITL, the stock SITL plane at its
trim airspeed of 22 m/s in GUIDED, pitch-target steps of ±5° and +10° with roll 0, ATTITUDE and
GLOBAL_POSITION_INT at 25 Hz): θ follows θ_cmd as

    θ = 0.81 e^{−0.28 s} / (0.09 s + 1) θ_cmd − 0.4°        (rms fit error 0.8°; peak |θ̇| 27 °/s)

the delay including the telemetry's age, and γ follows θ within the same sample (θ − γ moves by
< 1° over a step), so the α̂ path is slow next to it. ArduPlane's pitch controller leaves ≈ 20 % of a
step as a steady error; the controller's integrator takes it out. This is not the first-order
θ̇ = (θ_cmd − θ)/PTCH2SRV_TCONST (0.5 s) a reading of the parameters suggests: faster, with a delay.

Design (linear, about level flight, α̂ settled). With G(s) the θ_cmd → γ response above,

    γ = G(s) (γ_c + k_γ (γ_c − γ) + τ_p γ̇_cmd) + (the α̂ error and the disturbance)

and the loop broken at the measured γ, with the controller's γ-channel C = k_p + k_i/s
(stage-1 gains k_p = 3.77 g/V, k_i = 2.49 g/V) and T_m ≈ 25 ms for 25 Hz position telemetry:

    L(s) = G(s) [k_γ + C(s) ((1 + k_γ)/s + τ_p)] e^{−s T_m}

- k_γ = 0.25, τ_p = 0.1 s (``ARDUPLANE_FLIGHT_PATH_GAIN``, ``ARDUPLANE_LEAD_S``: the ardupilot
  profile's defaults; autopilot.flight_path_gain and autopilot.pitch_time_constant_s override them): crossover 1.1–2.2 rad/s over V = 17–35 m/s, phase margin
  ≥ 47°, gain margin ≥ 7.6 dB (worst at 17 m/s, where k_p is largest); with the delay 0.1 s longer
  still ≥ 34° / 5.3 dB; on a first-order 0.5 s pitch loop without delay (the loopback personalities)
  ≥ 43° / 36 dB.
- A proportional path k_γ alone crosses over where the delay has eaten the phase: k_γ = 1 leaves
  2.7 dB, k_γ = 2 with τ_p = 0.5 (a design on the assumed 0.5 s first-order loop) is unstable on the
  identified response (L crosses −180° at ≈ 13 rad/s with |L| ≈ 1.3). Flown on the SITL, that design
  (``FIRST_ORDER_FLIGHT_PATH_GAIN``, ``FIRST_ORDER_LEAD_S``: the px4 profile's defaults, for PX4's
  first-order FW_P_TC loop) held γ in a ±6° limit cycle of ≈ 2.5 s, θ between −10° and +5°; k_γ = 0.25, τ_p = 0.1 s converge
  to |γ| < 0.2°.
- τ_p γ̇_cmd is the pitch lead a lag τ_p needs to fly γ̇_cmd at once; above 0.2 s it costs gain
  margin on the delay faster than it buys phase, so it is set near the identified lag, not to
  PTCH2SRV_TCONST. The controller sees γ ≈ u/s (its certificate's direct n_z path) below crossover.
- Integral action on γ_c − γ was not added: the controller's own integrator removes a steady γ
  error (including the autopilot's steady pitch error), and α̂ a steady incidence.
- Another autopilot or airframe: identify its step response the same way (tests/support/sitl.py
  flies the steps on a SITL) and recompute L; scale k_γ down if its delay is longer.

What the certificate does not cover: the certificate is for the (χ, γ) loop with n_z realised as
commanded. This loop, the autopilot's pitch attitude controller behind it and the incidence dynamics
(α̂ assumes a slowly varying θ − γ) add dynamics the certificate does not model; the margins above
are the design's, not a proof.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fcbridge.units import GRAVITY_M_S2

__all__ = [
    "ARDUPLANE_FLIGHT_PATH_GAIN",
    "ARDUPLANE_LEAD_S",
    "FIRST_ORDER_FLIGHT_PATH_GAIN",
    "FIRST_ORDER_LEAD_S",
    "PitchLoop",
    "PitchLoopConfig",
]

# the outer loop designed on ArduPlane 4.1 SITL's identified pitch response (module docstring): the
# ardupilot profile's defaults
ARDUPLANE_FLIGHT_PATH_GAIN = 0.25
ARDUPLANE_LEAD_S = 0.1
# the design for a first-order 0.5 s pitch loop without delay (PX4's FW_P_TC, the offline "ardupilot"
# actuation): the px4 profile's defaults
FIRST_ORDER_FLIGHT_PATH_GAIN = 2.0
FIRST_ORDER_LEAD_S = 0.5


@dataclass(frozen=True, slots=True)
class PitchLoopConfig:
    """Gains and limits of the n_z → θ outer loop (see the module docstring)."""

    flight_path_gain: float = FIRST_ORDER_FLIGHT_PATH_GAIN
    incidence_time_constant_s: float = 1.0
    max_lead_rad: float = math.radians(5.0)
    pitch_min_rad: float = math.radians(-15.0)
    pitch_max_rad: float = math.radians(20.0)
    pitch_time_constant_s: float = FIRST_ORDER_LEAD_S

    def __post_init__(self) -> None:
        for name in ("flight_path_gain", "incidence_time_constant_s", "max_lead_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"PitchLoopConfig.{name} must be finite and > 0, got {v}")
        if not (math.isfinite(self.pitch_time_constant_s) and self.pitch_time_constant_s >= 0):
            raise ValueError(
                f"PitchLoopConfig.pitch_time_constant_s must be finite and ≥ 0, got {self.pitch_time_constant_s}"
            )
        if not (-math.pi / 2 < self.pitch_min_rad < self.pitch_max_rad < math.pi / 2):
            raise ValueError(
                f"PitchLoopConfig needs −π/2 < pitch_min < pitch_max < π/2, got "
                f"{self.pitch_min_rad}, {self.pitch_max_rad}"
            )


class PitchLoop:
    """State (γ_c, α̂) of the outer loop; ``step`` gives θ_cmd for one control period."""

    def __init__(self, config: PitchLoopConfig, airspeed_m_s: float, gravity_m_s2: float = GRAVITY_M_S2) -> None:
        if not (math.isfinite(airspeed_m_s) and airspeed_m_s > 0):
            raise ValueError(f"airspeed_m_s must be > 0, got {airspeed_m_s}")
        self.config = config
        self._v, self._g = airspeed_m_s, gravity_m_s2
        self._gamma_c: float | None = None
        self._alpha = 0.0
        self.pitch_min_rad, self.pitch_max_rad = config.pitch_min_rad, config.pitch_max_rad

    def set_pitch_limits(self, pitch_min_rad: float, pitch_max_rad: float) -> None:
        """Narrow the θ_cmd clip to the autopilot's own limits (never wider than the config's)."""
        self.pitch_min_rad = max(self.config.pitch_min_rad, pitch_min_rad)
        self.pitch_max_rad = min(self.config.pitch_max_rad, pitch_max_rad)

    def set_airspeed(self, airspeed_m_s: float) -> None:
        """V in γ̇_cmd: the plant model's airspeed, the one the controller was designed for."""
        if math.isfinite(airspeed_m_s) and airspeed_m_s > 0:
            self._v = airspeed_m_s

    def reset(self, pitch_rad: float, flight_path_rad: float) -> None:
        """Bumpless start: γ_c = γ, α̂ = θ − γ (so θ_cmd = θ)."""
        self._gamma_c = flight_path_rad
        self._alpha = pitch_rad - flight_path_rad

    def step(
        self, load_factor_cmd: float, roll_rad: float, pitch_rad: float, flight_path_rad: float, dt_s: float
    ) -> float:
        """θ_cmd (rad) after one period dt_s with the measured φ, θ, γ (rad) and n_cmd (g)."""
        c = self.config
        if self._gamma_c is None:
            self.reset(pitch_rad, flight_path_rad)
        gamma_c = float(self._gamma_c)  # type: ignore[arg-type]
        # γ̇_cmd = g (n cos φ − cos γ) / V
        gamma_rate = self._g * (load_factor_cmd * math.cos(roll_rad) - math.cos(flight_path_rad)) / self._v
        gamma_c += dt_s * gamma_rate
        gamma_c = min(max(gamma_c, flight_path_rad - c.max_lead_rad), flight_path_rad + c.max_lead_rad)
        self._gamma_c = gamma_c
        # α̂ ← α̂ + dt/τ (θ − γ − α̂)
        beta = min(1.0, dt_s / c.incidence_time_constant_s)
        self._alpha += beta * (pitch_rad - flight_path_rad - self._alpha)
        # the rate feed-forward τ γ̇_cmd: the pitch lead a first-order loop needs to fly γ̇_cmd at once
        theta = (
            gamma_c
            + self._alpha
            + c.flight_path_gain * (gamma_c - flight_path_rad)
            + c.pitch_time_constant_s * gamma_rate
        )
        return min(max(theta, self.pitch_min_rad), self.pitch_max_rad)
