"""One set of value checks raising ConfigError with the dotted key, and the bounds the config and parameter tables share."""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

__all__ = [
    "COMPANION_TIMEOUT_S",
    "CONFIG_BOUNDS",
    "GAIN_ENTRY",
    "MODE_INDEX",
    "RATE_HZ",
    "TARGET_TIMEOUT_S",
    "Bound",
    "ConfigError",
    "bound_of",
    "is_number",
    "need",
    "need_choice",
    "need_finite",
    "need_in_range",
    "need_int",
    "need_number",
    "need_subset",
]


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong type, or out of range."""


def _num(x: float) -> str:
    if x == 2**63:
        return "2^63"
    return f"{x:g}"


@dataclass(frozen=True, slots=True)
class Bound:
    """The interval lo..hi a value must lie in; lo_open / hi_open make an end exclusive.

    unit is appended to messages (and is the parameter's unit); doc says what the bound protects.
    An infinite end is allowed (hi = inf: "≥ lo" / "> lo"); the value itself must always be finite.
    """

    lo: float
    hi: float
    lo_open: bool = False
    hi_open: bool = False
    unit: str = ""
    doc: str = ""

    def __post_init__(self) -> None:
        if math.isnan(self.lo) or math.isnan(self.hi) or not self.lo <= self.hi:
            raise ValueError(f"a Bound needs lo <= hi, got {self.lo}, {self.hi}")

    def contains(self, value: float) -> bool:
        """True when value is a finite number inside the interval."""
        if not is_number(value) or not math.isfinite(value):
            return False
        above = value > self.lo if self.lo_open else value >= self.lo
        below = value < self.hi if self.hi_open else value <= self.hi
        return above and below

    def describe(self) -> str:
        """'in [lo, hi] unit', or '> lo' / '≥ lo' when hi is infinite."""
        unit = f" {self.unit}" if self.unit else ""
        if math.isinf(self.hi) and math.isinf(self.lo):
            return "finite"
        if math.isinf(self.hi):
            return f"{'>' if self.lo_open else '≥'} {_num(self.lo)}{unit}"
        if math.isinf(self.lo):
            return f"{'<' if self.hi_open else '≤'} {_num(self.hi)}{unit}"
        left, right = "(" if self.lo_open else "[", ")" if self.hi_open else "]"
        return f"in {left}{_num(self.lo)}, {_num(self.hi)}{right}{unit}"

    def closed(self) -> tuple[float, float]:
        """(min, max) for a parameter definition, whose range is inclusive (PARAM_SET clamps to it).

        Only a closed, finite bound can be shared with a parameter table: an open end would let the
        table store a value the config rejects.
        """
        if self.lo_open or self.hi_open or not (math.isfinite(self.lo) and math.isfinite(self.hi)):
            raise ValueError(f"a parameter range needs a closed finite bound, got {self.describe()}")
        return float(self.lo), float(self.hi)

    def extremes(self) -> tuple[float, float]:
        """The lowest and highest accepted values (next float inside an open end)."""
        lo = math.nextafter(self.lo, math.inf) if self.lo_open else self.lo
        hi = math.nextafter(self.hi, -math.inf) if self.hi_open else self.hi
        return lo, hi

    def outside(self) -> tuple[float, float]:
        """A value just below and one just above the interval (an open end is itself outside).

        The step is relative (1e-6), not one ulp, so the value stays outside after a round trip
        through text (a TOML file, a --set override).
        """
        lo = self.lo if self.lo_open else self.lo - 1e-6 * max(1.0, abs(self.lo))
        hi = self.hi if self.hi_open else self.hi + 1e-6 * max(1.0, abs(self.hi))
        return lo, hi

    def reciprocal(self, unit: str = "", doc: str = "") -> Bound:
        """The bound of 1/x for x in this bound (lo > 0): a period's bound as a rate's, and back.

        Division is correctly rounded and so monotone: x in [lo, hi] implies 1/x in [1/hi, 1/lo]
        exactly, with no rounding slack needed.
        """
        if not self.lo > 0:
            raise ValueError(f"reciprocal needs lo > 0, got {self.lo}")
        return Bound(1.0 / self.hi, 1.0 / self.lo, lo_open=self.hi_open, hi_open=self.lo_open, unit=unit, doc=doc)


def is_number(value: Any) -> bool:
    """A real number that is not a bool (numpy scalars count)."""
    if isinstance(value, bool):
        return False
    try:
        float(value)
    except (TypeError, ValueError):
        return False
    return not isinstance(value, (str, bytes))


def need(ok: bool, key: str, what: str, value: Any) -> None:
    """Raise ConfigError('<key> must be <what>, got <value>') unless ok."""
    if not ok:
        raise ConfigError(f"{key} must be {what}, got {value!r}")


def need_number(key: str, value: Any) -> float:
    """A real number (not a bool, not a string); NaN and inf pass: see need_finite."""
    need(is_number(value), key, "a number", value)
    return float(value)


def need_finite(key: str, value: Any) -> float:
    """A finite real number; returns it as a float."""
    v = need_number(key, value)
    need(math.isfinite(v), key, "finite", value)
    return v


def need_in_range(key: str, value: Any, bound: Bound) -> float:
    """A finite number inside bound; returns it as a float."""
    v = need_finite(key, value)
    need(bound.contains(v), key, bound.describe(), value)
    return v


def need_int(key: str, value: Any, bound: Bound | None = None) -> int:
    """An int (not a bool, not a float with an integral value), optionally inside bound.

    Compared as Python ints against the bound (exact: 2^63 − 1 is inside [0, 2^63), which a float
    comparison would round away).
    """
    ok = isinstance(value, int) and not isinstance(value, bool)
    if bound is None:
        need(ok, key, "an integer", value)
        return int(value)
    if ok:
        ok = (value > bound.lo if bound.lo_open else value >= bound.lo) and (
            value < bound.hi if bound.hi_open else value <= bound.hi
        )
    need(ok, key, f"an integer {bound.describe()}", value)
    return int(value)


def need_choice(key: str, value: Any, choices: Collection[Any]) -> Any:
    """One of choices."""
    need(value in choices, key, f"one of {', '.join(str(c) for c in choices)}", value)
    return value


def need_subset(key: str, values: Iterable[Any], choices: Collection[Any]) -> tuple[Any, ...]:
    """A non-empty sequence whose items are all in choices."""
    items = tuple(values)
    need(
        len(items) > 0 and all(v in choices for v in items),
        key,
        f"a non-empty list of {', '.join(str(c) for c in choices)}",
        values,
    )
    return items


# The config's numeric ranges, by dotted key, declared once: the loader checks each key against its bound
# (message: "scenario.dt_s must be in [0.002, 0.5] s, got -5.0"), and where a parameter table describes the
# same quantity (FCB_*, the vehicle's ROLL_LIMIT_DEG / NZ_LIM_*) its [min, max] is this bound, so a value the
# config accepts is one the table accepts and the reverse (those ends are closed: PARAM_SET clamps). A
# parameter in other units is derived (FCB_RATE_HZ = 1 / scenario.dt_s, `Bound.reciprocal`).
CONFIG_BOUNDS: Mapping[str, Bound] = MappingProxyType(
    {
        "scenario.duration_s": Bound(0.0, 86400.0, unit="s", doc="0 = run until stopped (real time)"),
        # the vehicle's lockstep stamps every tick with MAVLink's time_boot_ms, so the period is a whole number
        # of ms (checked separately) and at most 500 Hz, the fastest control rate the daemon's table offers
        "scenario.dt_s": Bound(0.002, 0.5, unit="s", doc="control period and plant step"),
        "scenario.seed": Bound(0, 2**63, hi_open=True, doc="numpy SeedSequence entropy"),
        "scenario.airspeed_m_s": Bound(5.0, 200.0, unit="m/s"),
        "scenario.course0_deg": Bound(-360.0, 360.0, unit="deg"),
        "scenario.course_ref_deg": Bound(-360.0, 360.0, unit="deg"),
        "scenario.flight_path0_deg": Bound(-80.0, 80.0, unit="deg"),
        "scenario.flight_path_ref_deg": Bound(-80.0, 80.0, unit="deg"),
        "scenario.roll0_deg": Bound(-85.0, 85.0, unit="deg"),
        "scenario.load_factor0": Bound(-5.0, 10.0, unit="g"),
        "scenario.disturbance_level": Bound(0.0, 10.0, unit="rad/s", doc="the paper's L"),
        # command limits: shared with FCB_ROLL_MAX / FCB_NZ_MIN / FCB_NZ_MAX and the vehicle's limits; the
        # load-factor ranges keep trim (n_z = 1) strictly inside, so min < max needs no cross-check
        "limits.roll_max_deg": Bound(5.0, 80.0, unit="deg", doc="roll target limit"),
        "limits.load_factor_min": Bound(-2.0, 0.99, unit="g", doc="load-factor target minimum"),
        "limits.load_factor_max": Bound(1.01, 8.0, unit="g", doc="load-factor target maximum"),
        "limits.roll_rate_max_deg_s": Bound(1.0, 1000.0, unit="deg/s"),
        "limits.load_factor_rate_max_per_s": Bound(0.1, 100.0, unit="1/s"),
        # stage 1: below k_max = 0.5 (or κ ≈ 1) no stabilising K exists at trim for the default scenario
        "design.k_max": Bound(0.5, 50.0, doc="stage-1 gain bound ‖K‖₂ ≤ k_max"),
        "design.kappa": Bound(1.1, 1e6, doc="cond(P) bound"),
        "design.alpha_max": Bound(1e-3, 1e3, unit="1/s", doc="upper end of the decay-rate bisection"),
        "design.bisection_steps": Bound(1, 100),
        "design.hinf_alpha": Bound(0.0, 1e3, unit="1/s", doc="required decay rate of the H∞ variant"),
        "design.eps_p": Bound(1e-6, 1e6, doc="paper modes: P = ε_P I"),
        "design.eps_q": Bound(1e-6, 1e6, doc="paper EVP2: Q = ε_Q I"),
        # stage 2: shared with FCB_DELTA / FCB_RHO
        "compensation.delta": Bound(0.01, 20.0, doc="stage-2 box |ΔK_ij| ≤ δ"),
        "compensation.rho": Bound(0.0, 10.0, doc="stage-2 regulariser ρ‖ΔK‖²_F"),
        "compensation.tau_min": Bound(0.0, 10.0, lo_open=True, unit="1/s", doc="smallest certified rate accepted"),
        "compensation.solve_budget_ms": Bound(0.05, 1000.0, unit="ms"),
        "compensation.fault_rate": Bound(0.0, 1.0),
        "compensation.fault_seed": Bound(0, 2**63, hi_open=True),
        # the decoupled baseline: poles at s² + 2ζω s + ω², so ζω > 0 with a margin the Lyapunov check can see;
        # at the default airspeed its K stays inside the FCB_K* range
        "baseline.zeta": Bound(0.05, 5.0),
        "baseline.omega_n": Bound(0.01, 4.0, unit="rad/s"),
        # the LQR baseline's Bryson maxima (fcbridge.control.lqr); course errors wrap at 180°
        "lqr.error_max_deg": Bound(0.5, 180.0, unit="deg", doc="Bryson e_max: Q_e = 1/e_max²"),
        "lqr.error_rate_max_deg_s": Bound(0.0, 1000.0, unit="deg/s", doc="Bryson ė_max, 0 = from the value limits"),
        # the daemon on a real autopilot (fcbridge.daemon): ≥ 20 Hz asked for gives two samples within the
        # shortest stale_after_s, and the warning threshold never exceeds the rate asked for
        "autopilot.telemetry_rate_hz": Bound(20.0, 200.0, unit="Hz", doc="rate asked for per telemetry message"),
        "autopilot.min_telemetry_rate_hz": Bound(1.0, 20.0, unit="Hz", doc="slower is warned about"),
        "autopilot.stale_after_s": Bound(0.1, 5.0, unit="s", doc="older attitude or velocity: hold"),
        "autopilot.reboot_jump_s": Bound(0.1, 60.0, unit="s", doc="time_boot_ms step back taken for a reboot"),
        "autopilot.thrust": Bound(0.0, 1.0, doc="PX4's normalised thrust"),
        "autopilot.offboard_lead_s": Bound(0.5, 10.0, unit="s", doc="setpoints streamed before OFFBOARD"),
        "autopilot.pitch_min_deg": Bound(-60.0, -1.0, unit="deg"),
        "autopilot.pitch_max_deg": Bound(1.0, 60.0, unit="deg"),
        "autopilot.flight_path_gain": Bound(0.01, 10.0),
        "autopilot.incidence_time_constant_s": Bound(0.05, 30.0, unit="s"),
        "autopilot.max_lead_deg": Bound(0.1, 30.0, unit="deg"),
        "autopilot.pitch_time_constant_s": Bound(0.0, 2.0, unit="s", doc="τ the rate feed-forward assumes; 0 = off"),
        "autopilot.exit_mode": Bound(-1, 2**32 - 1, doc="-1: the mode before engaging"),
        "autopilot.hold_s": Bound(0.1, 30.0, unit="s", doc="wings level on stale telemetry before the safe mode"),
        # the offline plant's autopilot: PTCH2SRV_TCONST's own range (sim/vehicle/personalities/ardupilot.py)
        "actuation.pitch_time_constant_s": Bound(0.2, 1.0, unit="s", doc="pitch attitude loop time constant"),
        "actuation.pitch_delay_s": Bound(0.0, 0.5, unit="s", doc="pitch target transport delay; 0 = none"),
        "actuation.pitch_rate_max_deg_s": Bound(0.0, 720.0, unit="deg/s", doc="pitch rate limit; 0 = none"),
    }
)


def bound_of(key: str) -> Bound:
    """The bound of a dotted config key (KeyError for a key without one)."""
    return CONFIG_BOUNDS[key]


#: FCB_RATE_HZ: the control rate 1 / scenario.dt_s.
RATE_HZ = CONFIG_BOUNDS["scenario.dt_s"].reciprocal(unit="Hz", doc="nominal control rate")

#: FCB_KP*/FCB_KI*: |K_ij| ≤ ‖K‖₂ ≤ k_max, so no designed gain entry exceeds the largest k_max.
GAIN_ENTRY = Bound(-CONFIG_BOUNDS["design.k_max"].hi, CONFIG_BOUNDS["design.k_max"].hi, doc="one gain entry")

#: FCB_MODE: 0 sound K + online ΔK, 1 fixed K, 2 the paper's printed K, 3 K + the paper's fixed ΔK.
MODE_INDEX = Bound(0, 3, doc="controller mode")

#: The vehicle's per-axis target timeout (GUID_TIMEOUT) and companion link-loss timeout (CMP_TIMEOUT).
TARGET_TIMEOUT_S = Bound(0.05, 10.0, unit="s", doc="per-axis target timeout, then wings level")
COMPANION_TIMEOUT_S = Bound(0.1, 60.0, unit="s", doc="companion link-loss timeout")
