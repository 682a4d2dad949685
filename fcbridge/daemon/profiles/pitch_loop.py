"""The outer loop that turns a commanded load factor into a pitch-angle target, for autopilots that take angles only.

ArduPlane (GUIDED) and PX4 (OFFBOARD, fixed wing) track a pitch *angle* from SET_ATTITUDE_TARGET and
ignore a pitch rate, so n_z,cmd must become θ_cmd. The loop is closed on the measured flight path:

    γ̇_cmd = g (n_cmd cos φ − cos γ) / V                         (the plant's γ equation, docs/design.md §1)
    γ_c   ← γ_c + dt γ̇_cmd,   clipped to |γ_c − γ| ≤ Δγ_max      (flight path the command would fly)
    α̂     ← α̂ + (dt / τ_α) (θ − γ − α̂)                          (θ − γ: incidence, low-passed)
    θ_cmd = clip(γ_c + α̂ + k_γ (γ_c − γ) + τ_p γ̇_cmd, θ_min, θ_max)

with φ, θ, γ measured. At engagement γ_c = γ and α̂ = θ − γ, so θ_cmd = θ (bumpless). The clip on
γ_c − γ bounds the windup when the autopilot cannot follow (pitch limit, stall protection).

Design (linear, about level flight, α̂ settled). The autopilot's pitch attitude loop is first order,
θ̇ = (θ_cmd − θ)/τ with τ = PTCH2SRV_TCONST / FW_P_TC (0.5 s by default), and the disturbance enters
γ̇ (docs/design.md §1), so with θ − γ = α̂:  γ̇ = (θ_cmd − α̂ − γ)/τ + d. Substituting θ_cmd:

    γ̇ = (τ_p/τ) γ̇_cmd + ((1 + k_γ)/τ) (γ_c − γ) + d

- The rate feed-forward τ_p γ̇_cmd with τ_p = τ (``pitch_time_constant_s``) is the pitch lead a first-order
  loop needs to fly γ̇_cmd at once: with it, γ = γ_c + e exactly, γ_c = γ̇_cmd / s, and the controller sees
  γ = u/s, the direct n_z path its certificate assumes, instead of the lag (1+k_γ)/(τ s + 1 + k_γ). It
  also keeps γ_c − γ near zero during a manoeuvre, so the Δγ_max clip (which with k_γ = 1 and no
  feed-forward capped what the autopilot flies at n_z ≈ 1 + (1 + k_γ) Δγ_max V/(g τ) ≈ 1.9 g at 25 m/s)
  is left for real saturation.
- e = γ − γ_c obeys ė = −((1 + k_γ)/τ) e + d: a fast loop on the disturbance of its own, in series
  with the controller's. With the controller's γ-channel u = −(k_p + k_i/s) γ the disturbance reaches γ
  through  s / ((s + (1 + k_γ)/τ) (s + k_p + k_i/s)),  so for white d the variance falls as the sum
  (1 + k_γ)/τ + k_p grows (direct n_z path: k_p alone). With the stage-1 gains (k_p = 3.77 g/V,
  k_i = 2.49 g/V) and L = 0.5 the predicted σ_γ at 25 m/s is 0.48° for the direct n_z path, 0.33° for
  k_γ = 1 without feed-forward (before: 1.03° max over 5 s measured on loopback) and 0.24° with k_γ = 2
  and the feed-forward (the defaults).
- Stability: the loop broken at the measured γ is  L(s) = G(s) [k_γ + C(s) ((1 + k_γ)/s + τ_p)] e^{−s T_m},
  C = k_p + k_i/s, G = 1/(τ s + 1), T_m ≈ 25 ms for 25 Hz position telemetry. With the defaults
  (τ = τ_p = 0.5 s) the crossover is 4.7–5.9 rad/s over V = 18–35 m/s, phase margin ≥ 79°, gain margin
  ≥ 20 dB; with a real ArduPlane's extra lag as a first-order 0.1 s lag: PM ≥ 51°, GM ≥ 16 dB; as a
  pure 0.1 s delay: PM ≥ 44°, GM ≥ 6 dB (the worst at 18 m/s, where k_p is largest). k_γ = 3 would cut
  σ_γ by another 10 % but leaves 31° / 3.8 dB with the delay, so k_γ = 2.
- The feed-forward assumes τ: an autopilot with τ = 0.8 s at τ_p = 0.5 s keeps ≥ 47° / 9.9 dB (delay);
  one with τ = 0.3 s raises the crossover to 8–10 rad/s and needs a smaller k_γ if it also has the delay
  (the k_γ loop crosses over near k_γ/τ): set ``pitch_time_constant_s`` to the autopilot's parameter and
  scale k_γ with it. τ_p = 0 turns the feed-forward off (the loop before issue #10's fix).
- Integral action on γ_c − γ was not added: for white d it leaves the variance of e unchanged
  (τ s / (τ s² + (1 + k_γ) s + k_I) has the same H₂ norm as τ / (τ s + 1 + k_γ)) and costs phase; the
  controller's own integrator already removes a steady γ error, and α̂ a steady incidence.

What the certificate does not cover: the certificate is for the (χ, γ) loop with n_z realised as
commanded. This loop, the autopilot's pitch attitude controller behind it and the incidence dynamics
(α̂ assumes a slowly varying θ − γ) add dynamics the certificate does not model; the margins above
are the design's, not a proof.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fcbridge.units import GRAVITY_M_S2

__all__ = ["PitchLoop", "PitchLoopConfig"]


@dataclass(frozen=True, slots=True)
class PitchLoopConfig:
    """Gains and limits of the n_z → θ outer loop (see the module docstring)."""

    flight_path_gain: float = 2.0
    incidence_time_constant_s: float = 1.0
    max_lead_rad: float = math.radians(5.0)
    pitch_min_rad: float = math.radians(-15.0)
    pitch_max_rad: float = math.radians(20.0)
    pitch_time_constant_s: float = 0.5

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
