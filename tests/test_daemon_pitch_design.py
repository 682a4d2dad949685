"""The ardupilot profile's pitch design against the ardupilot personality, whose pitch follows the response
identified on ArduPlane 4.1 SITL: the design for a first-order 0.5 s loop (k_γ 2, τ_p 0.5 s) holds γ in
the limit cycle the SITL showed, the profile's own defaults (k_γ 0.25, τ_p 0.1 s) settle. In process, on
one clock (support.core_pair), from the acceptance start (χ0 60°, γ0 8°, φ0 20°) at the paper's
disturbance level."""

from __future__ import annotations

import numpy as np
import pytest

from fcbridge.daemon.phase import ExitReason
from support.core_pair import CoreFlight, fly_cores

pytestmark = [pytest.mark.loopback, pytest.mark.timeout(300)]

FIRST_ORDER_DESIGN = ("autopilot.flight_path_gain=2.0", "autopilot.pitch_time_constant_s=0.5")


def gamma_tail_deg(flight: CoreFlight, last_s: float) -> np.ndarray:
    """γ (deg) over the last ``last_s`` of the flight."""
    return np.degrees(flight.flight_path_rad[flight.t_s >= flight.t_s[-1] - last_s])


def amplitude_deg(gamma_deg: np.ndarray) -> float:
    return float(gamma_deg.max() - gamma_deg.min()) / 2.0


@pytest.fixture(scope="module")
def flights() -> dict[str, CoreFlight]:
    return {
        "defaults": fly_cores("ardupilot", duration_s=30.0),
        "first_order": fly_cores("ardupilot", FIRST_ORDER_DESIGN, duration_s=30.0),
    }


def test_the_first_order_design_oscillates_in_the_flight_path_on_the_identified_pitch_response(flights):
    flight = flights["first_order"]
    assert flight.engaged and flight.exit_reason is ExitReason.COMPLETED
    # 10 s after engagement plus 10 s: well past where the defaults have converged, it still cycles
    assert amplitude_deg(gamma_tail_deg(flight, 10.0)) > 1.0


def test_the_profiles_own_design_holds_the_flight_path_without_oscillating(flights):
    flight = flights["defaults"]
    assert flight.engaged and flight.exit_reason is ExitReason.COMPLETED
    assert np.degrees(np.abs(flight.flight_path_rad)).max() > 5.0  # it did fly down from γ0 = 8°
    tail = gamma_tail_deg(flight, 5.0)
    assert amplitude_deg(tail) < 1.0
    assert np.abs(tail).max() < 1.0  # the reference γ is 0
    assert amplitude_deg(gamma_tail_deg(flight, 10.0)) < 0.5 * amplitude_deg(
        gamma_tail_deg(flights["first_order"], 10.0)
    )
