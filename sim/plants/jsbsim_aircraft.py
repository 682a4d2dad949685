"""The JSBSim aircraft behind SimAircraft: the executive and its property binding, the inner loops before each
JSBSim step (the only module importing jsbsim; the trim is sim.plants.jsbsim_trim's)."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
from collections.abc import Iterator
from typing import Any

import jsbsim

from fcbridge.units import wrap_angle
from sim.plants.aircraft import AircraftState, AttitudeCommand
from sim.plants.jsbsim_config import JsbsimAircraftConfig, TrimReport
from sim.plants.jsbsim_inner_loops import LoopIntegrators, LoopMeasurement, Surfaces, all_finite, inner_loops
from sim.plants.jsbsim_properties import Property, Props
from sim.plants.jsbsim_trim import JsbsimTrimmer

__all__ = ["JsbsimAircraft"]

_log = logging.getLogger(__name__)

if not hasattr(jsbsim, "FGLogger"):  # the logger API (1.3) is how JSBSim's messages are kept off stdout
    raise ImportError(f"sim.plants.jsbsim_aircraft needs jsbsim >= 1.3, found {getattr(jsbsim, '__version__', '?')}")


_LEVELS = {  # JSBSim LogLevel → logging level; JSBSim's routine chatter (trim iterations, notes) is DEBUG
    int(jsbsim.LogLevel.BULK): logging.DEBUG,
    int(jsbsim.LogLevel.DEBUG): logging.DEBUG,
    int(jsbsim.LogLevel.INFO): logging.DEBUG,
    int(jsbsim.LogLevel.STDOUT): logging.DEBUG,
    int(jsbsim.LogLevel.WARN): logging.INFO,
    int(jsbsim.LogLevel.ERROR): logging.WARNING,
    int(jsbsim.LogLevel.FATAL): logging.ERROR,
}
# what the inner loops read each JSBSim step (LoopMeasurement's fields in order), and what _read_state reads
_LOOP_PROPS = (Props.ROLL, Props.PITCH, Props.GAMMA, Props.P, Props.Q, Props.R, Props.BETA, Props.NZ, Props.VT)
_STATE_PROPS = (Props.V_NORTH, Props.V_EAST, Props.V_DOWN, Props.ROLL, Props.PITCH, Props.YAW, Props.P, Props.Q,
                Props.R, Props.NORTH, Props.EAST, Props.UP, Props.VT, Props.NZ)  # fmt: skip


class _NamedRead:
    """A property read by name, for a property without a node in the tree (a node's stand-in)."""

    __slots__ = ("fdm", "name")

    def __init__(self, fdm: Any, name: str) -> None:
        self.fdm, self.name = fdm, name

    def get_double_value(self) -> float:
        return float(self.fdm[self.name])


@contextlib.contextmanager
def _quiet_jsbsim_environment() -> Iterator[None]:
    """JSBSIM_DEBUG=0 while an executive is created (else it prints a banner), restored afterwards: the
    process environment belongs to the process, not to the plant."""
    before = os.environ.get("JSBSIM_DEBUG")
    os.environ["JSBSIM_DEBUG"] = "0"
    try:
        yield
    finally:
        if before is None:
            del os.environ["JSBSIM_DEBUG"]
        else:
            os.environ["JSBSIM_DEBUG"] = before


class _LogBridge(jsbsim.FGLogger):
    """Routes JSBSim's log records (which its default logger prints to stdout) into `logging`.

    JSBSim keeps one logger per thread for all its executives, so the aircraft installs this bridge in
    whichever thread calls it. While `expected_failures` is set (a trim attempt that may fail and has a
    fallback) errors are demoted to DEBUG: "Sorry, udot doesn't appear to be trimmable" is not a fault.
    """

    def __init__(self) -> None:
        super().__init__()
        self.expected_failures = False
        self._level = logging.DEBUG
        self._parts: list[str] = []

    def set_level(self, level: Any) -> None:
        self._level = _LEVELS.get(int(level), logging.INFO)
        self._parts = []

    def file_location(self, filename: str, line: int) -> None:
        self._parts.append(f"{filename}:{line}: ")

    def message(self, message: str) -> None:
        self._parts.append(message)

    def format(self, format: Any) -> None:  # noqa: A002 - the name JSBSim's interface uses
        pass  # colours and emphasis mean nothing in a log file

    def flush(self) -> None:
        text = "".join(self._parts).strip()
        self._parts = []
        if text:
            level = logging.DEBUG if self.expected_failures else self._level
            _log.log(level, "JSBSim: %s", " | ".join(x.strip() for x in text.splitlines() if x.strip()))


class _TrimBinding:
    """The trim's view of one executive (a JsbsimTrimmer's TrimExecutive): properties in SI, IC runs, JSBSim's trim.

    A trim attempt that does not converge raises TrimFailureError in JSBSim; here it is a logged False, with
    the log bridge demoting JSBSim's own complaint meanwhile (the fallbacks follow).
    """

    def __init__(self, fdm: Any, log_bridge: _LogBridge) -> None:
        self._fdm = fdm
        self._log_bridge = log_bridge

    def get(self, prop: Property) -> float:
        return float(self._fdm[prop.name]) * prop.to_si

    def set(self, prop: Property, si_value: float) -> None:
        self._fdm[prop.name] = si_value / prop.to_si

    def reset_to_initial_conditions(self) -> None:
        self._fdm.reset_to_initial_conditions(0)

    def run_ic(self) -> None:
        self._fdm.run_ic()

    def simple_trim(self, mode: int, flight_path_rad: float, roll_rad: float) -> bool:
        self._log_bridge.expected_failures = True
        try:
            self.set(Props.DO_SIMPLE_TRIM, mode)
        except jsbsim.TrimFailureError as exc:
            _log.debug(
                "JSBSim trim mode %d failed at γ=%.2f° φ=%.2f°: %s",
                mode,
                math.degrees(flight_path_rad),
                math.degrees(roll_rad),
                exc,
            )
            return False
        finally:
            self._log_bridge.expected_failures = False
        return True


class JsbsimAircraft:
    """A JSBSim aircraft flown by four inner loops that track an AttitudeCommand (φ, n_z, V).

    Each control period `step` runs JSBSim `steps_per_control` times at rate_hz with the command held;
    before every JSBSim step the inner loops read the state and set the surfaces:

    - roll:   aileron  = PID(φ_c − φ, ẏ = p)
    - n_z:    elevator = −PID(n_c − n_z, ẏ = q)          (positive elevator is nose down in JSBSim)
    - yaw:    rudder   = −PID(β, ẏ = r − g sin φ cos θ / V)   (coordination: β → 0; damping about the turn rate)
    - speed:  throttle = PID(V_c − V)

    Integrators start at the trimmed surfaces (bumpless). Commands are clipped to the configured envelope.
    State is reported in SI/NED: χ = atan2(v_E, v_N), γ = atan2(−v_D, ‖v_NE‖), n_z = −a_z,body/g
    (JSBSim's accelerations/Nz, 1 in level flight), position from the start point (down_m = −altitude).
    The velocities are over the ground: in wind χ and γ are ground-track angles (what GPS gives an
    autopilot), while the airspeed (held by the throttle loop) is JSBSim's true airspeed.

    One JSBSim executive per instance. The vehicle process builds one; tests build a few in sequence
    (never two flying at once in different threads: JSBSim's logger is per thread, shared by executives).
    Construction raises ValueError for an unknown aircraft and RuntimeError if even level flight cannot
    be trimmed; `step` raises only for a non-finite command or a period that is not whole JSBSim steps.
    """

    def __init__(self, config: JsbsimAircraftConfig | None = None) -> None:
        self._config = config or JsbsimAircraftConfig()
        root = jsbsim.get_default_root_dir()
        if not os.path.isdir(os.path.join(root, "aircraft", self._config.aircraft)):
            raise ValueError(f"aircraft {self._config.aircraft!r} is not in the jsbsim wheel ({root}/aircraft)")
        self._log_bridge = _LogBridge()
        self._install_log_bridge()
        self._fdm = self._new_executive(root)
        self._surface_nodes = self._command_nodes(self._fdm)
        self._loop_nodes, self._state_nodes = self._read_nodes(self._fdm)
        self._flown = False  # stepped since the executive was built (a reset with turbulence then rebuilds it)
        self._warned_non_finite = False
        self.reset()

    def _new_executive(self, root: str) -> Any:
        """A JSBSim executive with the aircraft loaded, no output files, at rate_hz."""
        with _quiet_jsbsim_environment():
            fdm = jsbsim.FGFDMExec(root)
        fdm.set_debug_level(0)
        if not fdm.load_model(self._config.aircraft):
            raise ValueError(f"JSBSim could not load aircraft {self._config.aircraft!r}")
        # No output files: some aircraft declare CSV/socket outputs that would land in the working directory.
        fdm.disable_output()
        fdm.set_dt(1.0 / self._config.rate_hz)
        return fdm

    @staticmethod
    def _command_nodes(fdm: Any) -> tuple[Any, ...]:
        """The property nodes of the four surface commands the inner loops write twice per JSBSim step.

        Setting a node is what ``fdm[name] = value`` does after looking the name up in the property tree,
        which costs ten times the write itself.
        """
        pm = fdm.get_property_manager()
        props = (Props.AILERON_CMD, Props.ELEVATOR_CMD, Props.RUDDER_CMD, Props.THROTTLE_CMD)
        return tuple(pm.get_node(p.name) for p in props)

    @staticmethod
    def _read_nodes(fdm: Any) -> tuple[tuple[tuple[Any, float], ...], tuple[tuple[Any, float], ...]]:
        """(node, to_si) of the nine readings the inner loops take each JSBSim step (LoopMeasurement's order) and of
        the fourteen _read_state takes (_STATE_PROPS' order): a node's get_double_value() is the double
        ``fdm[name]`` returns, without the lookup by name."""
        pm = fdm.get_property_manager()

        def nodes(props: tuple[Property, ...]) -> tuple[tuple[Any, float], ...]:
            return tuple((pm.get_node(p.name) or _NamedRead(fdm, p.name), p.to_si) for p in props)

        return nodes(_LOOP_PROPS), nodes(_STATE_PROPS)

    def _install_log_bridge(self) -> None:
        # JSBSim's logger is per thread (its default prints to stdout, where the vehicle says READY)
        if jsbsim.get_logger() is not self._log_bridge:
            jsbsim.set_logger(self._log_bridge)

    # ---- properties ---------------------------------------------------------------------------------------------

    @property
    def config(self) -> JsbsimAircraftConfig:
        return self._config

    @property
    def trim(self) -> TrimReport:
        """How the last reset trimmed the aircraft."""
        return self._trim

    def get(self, prop: Property) -> float:
        """A property's value in SI."""
        return float(self._fdm[prop.name]) * prop.to_si

    def surfaces(self) -> Surfaces:
        """The normalised commands currently applied."""
        return Surfaces(
            self.get(Props.AILERON_CMD),
            self.get(Props.ELEVATOR_CMD),
            self.get(Props.RUDDER_CMD),
            self.get(Props.THROTTLE_CMD),
        )

    # ---- SimAircraft ---------------------------------------------------------------------------------------------

    def reset(self) -> AircraftState:
        """Re-initialise and re-trim at the configured state (the same state every time, to ~1e-15).

        With turbulence, a flown executive is replaced by a fresh one (≈ 30 ms): JSBSim 1.3.3 keeps its
        rotational-turbulence filter states through a reset (measured), so only a new executive replays the
        seed's gusts, to the byte.
        """
        self._install_log_bridge()
        if self._flown and self._config.turbulence != "none":
            self._fdm = self._new_executive(jsbsim.get_default_root_dir())
            self._surface_nodes = self._command_nodes(self._fdm)
            self._loop_nodes, self._state_nodes = self._read_nodes(self._fdm)
            self._flown = False
        self._trim = JsbsimTrimmer(self._config, _TrimBinding(self._fdm, self._log_bridge)).trim()
        t = self._trim
        # integrators hold the trimmed surfaces; the yaw and pitch loops act on −rudder and −elevator
        # (the yaw integral also absorbs the aileron-rudder interconnect's share of the trimmed rudder)
        ari = self._config.gains.aileron_to_rudder
        self._integrators = LoopIntegrators(
            roll=t.aileron, load_factor=-t.elevator, yaw=-t.rudder - ari * t.aileron, airspeed=t.throttle
        )
        self._steps = 0
        self._hold = AttitudeCommand(self._config.roll0_rad, t.load_factor, self._config.airspeed_m_s)
        self._state = self._read_state()
        _log.info(
            "JSBSim %s trimmed (%s, mode %d): α=%.2f°, throttle %.2f, n_z %.3f",
            self._config.aircraft,
            t.note,
            t.mode,
            math.degrees(t.alpha_rad),
            t.throttle,
            t.load_factor,
        )
        return self._state

    def state(self) -> AircraftState:
        return self._state

    def steps_for(self, dt_s: float) -> int:
        """JSBSim steps in dt_s; ValueError unless dt_s is a whole number of JSBSim steps."""
        if not (all_finite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s}")
        ratio = dt_s * self._config.rate_hz
        n = int(round(ratio))
        if n < 1 or abs(ratio - n) > 1e-6:
            raise ValueError(
                f"dt_s = {dt_s} s is not a whole number of JSBSim steps at {self._config.rate_hz} Hz "
                f"(ratio {ratio:.6g})"
            )
        return n

    def step(self, command: AttitudeCommand, dt_s: float) -> AircraftState:
        """Advance by dt_s (a whole number of JSBSim steps) holding the command; returns the new state."""
        if not all_finite(command.roll_rad, command.load_factor, command.airspeed_m_s):
            raise ValueError(f"non-finite attitude command {command}")
        n = self.steps_for(dt_s)
        self._install_log_bridge()
        self._flown = True
        c = self._config
        roll_c = min(max(command.roll_rad, -c.roll_limit_rad), c.roll_limit_rad)
        nz_c = min(max(command.load_factor, c.load_factor_min), c.load_factor_max)
        v_c = min(max(command.airspeed_m_s, c.airspeed_min_m_s), c.airspeed_max_m_s)
        self._hold = AttitudeCommand(roll_c, nz_c, v_c)
        h = 1.0 / c.rate_hz
        gains = c.gains
        fdm, nodes = self._fdm, self._surface_nodes
        (r0, k0), (r1, k1), (r2, k2), (r3, k3), (r4, k4), (r5, k5), (r6, k6), (r7, k7), (r8, k8) = self._loop_nodes
        for _ in range(n):
            # the nine readings as one flat tuple: checked once, then the measurement (no astuple deep copy)
            values = (
                r0.get_double_value() * k0,
                r1.get_double_value() * k1,
                r2.get_double_value() * k2,
                r3.get_double_value() * k3,
                r4.get_double_value() * k4,
                r5.get_double_value() * k5,
                r6.get_double_value() * k6,
                r7.get_double_value() * k7,
                r8.get_double_value() * k8,
            )
            if all_finite(*values):
                m = LoopMeasurement(*values)
                surfaces, self._integrators = inner_loops(gains, self._integrators, self._hold, m, h)
                aileron, elevator, rudder, throttle = nodes
                aileron.set_double_value(surfaces.aileron)
                elevator.set_double_value(surfaces.elevator)
                rudder.set_double_value(surfaces.rudder)
                throttle.set_double_value(surfaces.throttle)
            elif not self._warned_non_finite:
                # JSBSim diverged (never seen in the envelope); hold the surfaces rather than feed NaN back
                self._warned_non_finite = True
                _log.warning(
                    "JSBSim state is not finite at t=%.3f s; inner loops hold their surfaces", self._steps / c.rate_hz
                )
            fdm.run()
        self._steps += n
        self._state = self._read_state()
        return self._state

    @property
    def command(self) -> AttitudeCommand:
        """The (clipped) command the inner loops are tracking."""
        return self._hold

    def extras(self) -> dict[str, float]:
        """Diagnostics beyond AircraftState (SI): α, β, altitude above ground, engine rpm, surfaces."""
        out = {
            "alpha_rad": self.get(Props.ALPHA),
            "beta_rad": self.get(Props.BETA),
            "height_agl_m": self.get(Props.H_AGL),
            "engine_rpm": self.get(Props.ENGINE_RPM),
        }
        out.update(dataclasses.asdict(self.surfaces()))
        return out

    def _read_state(self) -> AircraftState:
        # self.get of each of _STATE_PROPS, through its node
        vn, ve, vd, roll, pitch, yaw, p, q, r, north, east, up, vt, nz = (
            node.get_double_value() * k for node, k in self._state_nodes
        )
        return AircraftState(
            time_s=self._steps / self._config.rate_hz,
            roll_rad=roll,
            pitch_rad=pitch,
            yaw_rad=wrap_angle(yaw),
            roll_rate_rad_s=p,
            pitch_rate_rad_s=q,
            yaw_rate_rad_s=r,
            north_m=north,
            east_m=east,
            down_m=self._config.ground_elevation_m - up,
            v_north_m_s=vn,
            v_east_m_s=ve,
            v_down_m_s=vd,
            airspeed_m_s=vt,
            load_factor=nz,
            course_rad=math.atan2(ve, vn),
            flight_path_rad=math.atan2(-vd, math.hypot(vn, ve)),
        )
