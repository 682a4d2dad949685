"""The daemon's per-tick record row (summary.RECORD_COLUMNS), built in this one place."""

from __future__ import annotations

import numpy as np

from fcbridge import summary
from fcbridge.controller import ControlTick
from fcbridge.units import wrap_angle

__all__ = ["certificate_state", "certificate_statustext", "course_error_rad", "is_fallback", "record_row"]

# sources that are the controller's normal operation, not a fallback
_NORMAL_SOURCES = ("solver", "off", "fixed")


def is_fallback(source: str) -> bool:
    """A tick whose ΔK came from a fallback (not the solver, nor a controller without stage 2)."""
    return source not in _NORMAL_SOURCES


def course_error_rad(reference_rad: float, course_rad: float) -> float:
    """e_χ = wrap(χ_ref − χ) in (−π, π]."""
    return float(wrap_angle(reference_rad - course_rad))


def record_row(
    t_s: float,
    state: np.ndarray,
    tick: ControlTick,
    reference: np.ndarray,
    course_rad: float,
    flight_path_rad: float,
    design: int,
) -> tuple:
    """One row of RECORD_COLUMNS (summary.record_row); design: the number of the design flown (FlownController).

    t_s: time since engagement; state x̂_k = (χ̂, γ̂) : (2,) (course_rad, flight_path_rad and xhat_*);
    reference (χ_ref, γ_ref) : (2,); the errors are taken against the measured course and flight path (what
    the vehicle actually flew); the tick's u_k and K + ΔK come from the ControlTick.
    """
    return summary.record_row(
        t_s,
        float(state[0]),
        float(state[1]),
        tick.u,
        course_error_rad(reference[0], course_rad),
        float(reference[1] - flight_path_rad),
        tick,
        is_fallback(tick.source),
        design,
    )


def certificate_state(tick: ControlTick, has_region: bool) -> str:
    """What the ground station is told of a tick's certificate: certified (with the disturbance bound),
    certified with d = 0 only, or why not."""
    if tick.certified:
        return "certified"
    if tick.flags is None or not has_region:
        return "no region"
    if tick.flags.certified_nominal:
        return "nominal"
    if not tick.flags.in_region:
        return "outside E"
    return "LMI fails" if not tick.flags.lmi_ok else "sampled LMI fails"


def certificate_statustext(state: str) -> tuple[int, str]:
    """(severity, STATUSTEXT ≤ 50 chars) for a certificate_state: which flag holds, said plainly."""
    if state == "certified":
        return 6, "FCB: certified with |d|<=dbar (xi in E, ISS)"
    if state == "nominal":
        return 5, "FCB: certified for d=0 only, flying K+dK"
    if state == "guard":
        return 5, "FCB: UNCERTIFIED, the stall guard flies"
    return 5, f"FCB: UNCERTIFIED ({state}), flying K+dK"
