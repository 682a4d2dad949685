"""The catalogue of every JSBSim property the JSBSim plant reads or writes, each declared once with its unit."""

from __future__ import annotations

from dataclasses import dataclass

from fcbridge.units import STANDARD_GRAVITY_M_S2

__all__ = [
    "GRAVITY_M_S2",
    "FT_TO_M",
    "Property",
    "Props",
    "TRIM_FULL",
    "TRIM_TURN",
    "TURB_NONE",
    "TURB_MILSPEC",
    "TURB_TUSTIN",
]

GRAVITY_M_S2 = STANDARD_GRAVITY_M_S2  # JSBSim's g, the one its accelerations/N* properties divide by
FT_TO_M = 0.3048


@dataclass(frozen=True, slots=True)
class Property:
    """One JSBSim property: its name, JSBSim's unit, and the factor to SI (si = jsbsim_value × to_si)."""

    name: str
    unit: str
    to_si: float = 1.0
    description: str = ""


class Props:
    """The catalogue (constants only; never mutated)."""

    # simulation
    DO_SIMPLE_TRIM = Property(
        "simulation/do_simple_trim", "enum", 1.0, "1 full (wings level), 5 turn; raises TrimFailureError"
    )
    # initial conditions
    IC_VT = Property("ic/vt-fps", "ft/s", FT_TO_M, "true airspeed")
    IC_H_SL = Property("ic/h-sl-ft", "ft", FT_TO_M, "altitude above sea level")
    IC_TERRAIN = Property("ic/terrain-elevation-ft", "ft", FT_TO_M, "terrain elevation")
    IC_LAT = Property("ic/lat-geod-deg", "deg", 1.0, "geodetic latitude (degrees, as the vehicle's home)")
    IC_LON = Property("ic/long-gc-deg", "deg", 1.0, "longitude (degrees, as the vehicle's home)")
    IC_GAMMA = Property("ic/gamma-rad", "rad", 1.0, "flight-path angle")
    IC_PHI = Property("ic/phi-rad", "rad", 1.0, "roll angle")
    IC_PSI = Property("ic/psi-true-rad", "rad", 1.0, "true heading")
    IC_ALPHA = Property("ic/alpha-rad", "rad", 1.0, "angle of attack")
    IC_BETA = Property("ic/beta-rad", "rad", 1.0, "sideslip")
    IC_P = Property("ic/p-rad_sec", "rad/s", 1.0, "body roll rate")
    IC_Q = Property("ic/q-rad_sec", "rad/s", 1.0, "body pitch rate")
    IC_R = Property("ic/r-rad_sec", "rad/s", 1.0, "body yaw rate")
    IC_V_NORTH = Property("ic/vn-fps", "ft/s", FT_TO_M, "ground velocity north (keeps the IC's wind)")
    IC_V_EAST = Property("ic/ve-fps", "ft/s", FT_TO_M, "ground velocity east (keeps the IC's wind)")
    IC_WIND_MAG = Property("ic/vw-mag-fps", "ft/s", FT_TO_M, "IC wind speed (keeps the ground velocity)")
    IC_WIND_DIR = Property("ic/vw-dir-deg", "deg", 1.0, "IC wind direction, where the air moves to, from north")
    # state
    ROLL = Property("attitude/phi-rad", "rad", 1.0, "Euler roll φ, right wing down +")
    PITCH = Property("attitude/theta-rad", "rad", 1.0, "Euler pitch θ, nose up +")
    YAW = Property("attitude/psi-rad", "rad", 1.0, "Euler yaw ψ (true heading) in [0, 2π)")
    P = Property("velocities/p-rad_sec", "rad/s", 1.0, "body roll rate")
    Q = Property("velocities/q-rad_sec", "rad/s", 1.0, "body pitch rate")
    R = Property("velocities/r-rad_sec", "rad/s", 1.0, "body yaw rate")
    V_NORTH = Property("velocities/v-north-fps", "ft/s", FT_TO_M, "ground velocity north (local NED)")
    V_EAST = Property("velocities/v-east-fps", "ft/s", FT_TO_M, "ground velocity east")
    V_DOWN = Property("velocities/v-down-fps", "ft/s", FT_TO_M, "ground velocity down")
    VT = Property("velocities/vt-fps", "ft/s", FT_TO_M, "true airspeed")
    ALPHA = Property("aero/alpha-rad", "rad", 1.0, "angle of attack")
    BETA = Property("aero/beta-rad", "rad", 1.0, "sideslip, wind from the right +")
    GAMMA = Property("flight-path/gamma-rad", "rad", 1.0, "flight-path angle atan2(−v_D, ‖v_NE‖)")
    NZ = Property("accelerations/Nz", "g", 1.0, "specific force along body −z at the CG over standard g")
    NORTH = Property("position/from-start-neu-n-ft", "ft", FT_TO_M, "north of the start point")
    EAST = Property("position/from-start-neu-e-ft", "ft", FT_TO_M, "east of the start point")
    UP = Property("position/from-start-neu-u-ft", "ft", FT_TO_M, "height above the ellipsoid at the start point")
    H_AGL = Property("position/h-agl-ft", "ft", FT_TO_M, "height above ground")
    ENGINE_RPM = Property("propulsion/engine/engine-rpm", "rpm", 1.0, "engine speed")
    # controls (normalised; the aircraft's FCS sums command + trim and clips to [−1, 1])
    AILERON_CMD = Property("fcs/aileron-cmd-norm", "norm", 1.0, "+ rolls right")
    ELEVATOR_CMD = Property("fcs/elevator-cmd-norm", "norm", 1.0, "+ pitches nose down")
    RUDDER_CMD = Property("fcs/rudder-cmd-norm", "norm", 1.0, "+ yaws nose left")
    THROTTLE_CMD = Property("fcs/throttle-cmd-norm", "norm", 1.0, "0 idle … 1 full")
    MIXTURE_CMD = Property("fcs/mixture-cmd-norm", "norm", 1.0, "piston mixture")
    PITCH_TRIM = Property("fcs/pitch-trim-cmd-norm", "norm", 1.0, "where JSBSim's trim puts the elevator")
    ROLL_TRIM = Property("fcs/roll-trim-cmd-norm", "norm", 1.0, "roll trim")
    YAW_TRIM = Property("fcs/yaw-trim-cmd-norm", "norm", 1.0, "yaw trim")
    SET_RUNNING = Property("propulsion/set-running", "int", 1.0, "−1: start all engines")
    MAGNETO = Property("propulsion/magneto_cmd", "int", 1.0, "3: both magnetos")
    # atmosphere
    TURB_TYPE = Property("atmosphere/turb-type", "enum", 1.0, "0 none, 3 milspec, 4 tustin (both Dryden)")
    TURB_SEVERITY = Property(
        "atmosphere/turbulence/milspec/severity", "int", 1.0, "probability-of-exceedance curve 0 (off) … 7"
    )
    TURB_WIND_20FT = Property(
        "atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps", "ft/s", FT_TO_M, "W20: intensity below 1000 ft"
    )
    # simulation/randomseed set before each reset did not repeat the turbulence in one executive (measured,
    # JSBSim 1.3.3); atmosphere/randomseed gives FGWinds a fresh generator of its own, which does
    TURB_SEED = Property("atmosphere/randomseed", "int", 1.0, "seed of a fresh turbulence generator")
    WIND_NORTH = Property("atmosphere/wind-north-fps", "ft/s", FT_TO_M, "steady wind north (air moving to)")
    WIND_EAST = Property("atmosphere/wind-east-fps", "ft/s", FT_TO_M, "steady wind east")
    TURB_NORTH = Property("atmosphere/turb-north-fps", "ft/s", FT_TO_M, "turbulence velocity north")
    TURB_EAST = Property("atmosphere/turb-east-fps", "ft/s", FT_TO_M, "turbulence velocity east")
    TURB_DOWN = Property("atmosphere/turb-down-fps", "ft/s", FT_TO_M, "turbulence velocity down")


TRIM_FULL = 1  # JSBSim simple-trim modes (FGTrim::TrimMode)
TRIM_TURN = 5
TURB_NONE = 0  # JSBSim's FGWinds::tType
TURB_MILSPEC = 3
TURB_TUSTIN = 4
