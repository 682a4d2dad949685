"""Where a control tick's inputs come from: a lockstep telemetry set, or the latest samples at the daemon's tick time.

Both sources hand the core one `Tick` and answer the same questions the control path asks (how to
start and continue the estimate, how many seconds lie between two stamps, whether the scenario is
flown), so the core has one control path:

- `LockstepSource` (fcbridge's simulator): a tick per ATTITUDE + GLOBAL_POSITION_INT + SCALED_IMU set
  with one ``time_boot_ms``; stamps are that time in ms, the estimator is updated with each set;
- `LatestSource` (real autopilots): each message at its own time mapped onto the daemon's clock,
  GLOBAL_POSITION_INT updates the estimator as it arrives, and a tick at the daemon's time ``now`` (s)
  predicts the estimate to it; stale attitude or velocity holds the controller.

The scenario clock's ``origin`` is the stamp of the first engagement (None before it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from fcbridge.daemon.profiles.base import TargetInputs
from fcbridge.daemon.telemetry_sync import BootClock, LatestSamples, TripletSync
from fcbridge.estimate.flight_path.estimator import FlightPathEstimator
from fcbridge.estimate.flight_path.measurement import measurement_from_velocity
from fcbridge.link.messages.telemetry import AttitudeTelemetry, PositionTelemetry

__all__ = ["LatestSource", "LockstepSource", "Tick", "TickSource"]


@dataclass(frozen=True, slots=True)
class Tick:
    """One tick's inputs. ``stamp``: the source's clock (ms for lockstep, s for latest); ``boot_ms``: the
    autopilot time the target carries; ``fresh``: every sample newer than the vehicle's engagement."""

    stamp: float
    boot_ms: int
    attitude: AttitudeTelemetry
    position: PositionTelemetry
    load_factor: float
    fresh: bool = True
    measurement: Any = None

    @property
    def measured_input(self) -> np.ndarray:
        """u = (φ, n_z) as measured: what the integrator tracks while not engaged."""
        return np.array([self.attitude.roll_rad, self.load_factor])

    def target_inputs(
        self, u: np.ndarray, airspeed_m_s: float, dt_s: float, target_system: int, target_component: int
    ) -> TargetInputs:
        """The command u = (φ_cmd, n_cmd) with this tick's measurements, for the profile's wire mapping."""
        att = self.attitude
        return TargetInputs(
            time_boot_ms=self.boot_ms,
            roll_cmd_rad=float(u[0]),
            load_factor_cmd=float(u[1]),
            roll_rad=float(att.roll_rad),
            pitch_rad=float(att.pitch_rad),
            yaw_rad=float(att.yaw_rad),
            flight_path_rad=float(self.position.flight_path_rad),
            airspeed_m_s=airspeed_m_s,
            dt_s=dt_s,
            target_system=target_system,
            target_component=target_component,
        )


class LockstepSource:
    """Ticks on telemetry sets stamped alike; stamps in ms of the vehicle's boot clock."""

    per_second = 1000.0

    def __init__(self, reboot_jump_s: float = 1.0) -> None:
        self.triplets = TripletSync(reboot_jump_s)
        self.origin: float | None = None

    def offer(self, name: str, decoded: Any) -> tuple[Tick | None, bool]:
        """A decoded message; returns (the tick its set completes, or None; whether the vehicle rebooted)."""
        st = self.triplets.offer(name, decoded)
        if st is None:
            return None, False
        boot_ms, att, pos = st.time_boot_ms, st.attitude, st.position
        rebooted = st.restarted  # its clock starts again, and so does the scenario
        if rebooted:
            self.origin = None
        t0 = self.origin if self.origin is not None else boot_ms
        # time relative to the hand-over: dt = (t_k − t_{k−1}) must round identically in every run
        meas = measurement_from_velocity(
            (boot_ms - t0) / 1000.0, pos.v_north_m_s, pos.v_east_m_s, pos.v_down_m_s, att.roll_rad, st.imu.load_factor
        )
        return Tick(boot_ms, boot_ms, att, pos, st.imu.load_factor, measurement=meas), rebooted

    def estimate(self, estimator: FlightPathEstimator, tick: Tick, *, restart: bool) -> Any:
        """Restart the estimator at the hand-over (its pre-arm history depends on wall-clock timing, and a
        lockstep run must be reproducible from its seed), else update it with the set."""
        return estimator.reset(tick.measurement) if restart else estimator.update(tick.measurement)

    def covered(self, duration_s: float, now: float) -> bool:
        """The vehicle's clock has covered the duration since the first engagement."""
        last = self.triplets.last_set_ms
        return self.origin is not None and last is not None and last - self.origin >= round(1000 * duration_s)


class LatestSource:
    """Ticks on the daemon's clock from the latest sample of each message; stamps in s of that clock."""

    per_second = 1.0

    def __init__(self, reboot_jump_s: float) -> None:
        self.samples = LatestSamples()
        self.boot_clock = BootClock(reboot_jump_s=reboot_jump_s)
        self.origin: float | None = None

    def offer(self, decoded: Any, now: float, estimator: FlightPathEstimator, *, update: bool) -> bool:
        """A decoded message received at ``now``; with ``update``, a position sample updates the
        estimator. Returns True when the vehicle rebooted (its samples are cleared)."""
        cs = self.boot_clock.map(int(decoded.time_boot_ms), now)
        if cs.rebooted:
            self.samples.clear()
        if not self.samples.offer(decoded, cs.time_s):
            return cs.rebooted  # older than the one kept (reordered): the estimator never goes back in time
        if isinstance(decoded, PositionTelemetry) and update and self.samples.attitude is not None:
            estimator.update(self._measurement(cs.time_s))
        return cs.rebooted

    def _measurement(self, time_s: float) -> Any:
        pos, att = self.samples.position, self.samples.attitude
        if pos is None or att is None:
            raise ValueError("no attitude or position sample yet")
        return measurement_from_velocity(
            time_s, pos.v_north_m_s, pos.v_east_m_s, pos.v_down_m_s, att.roll_rad, self.samples.load_factor
        )

    def stale(self, now: float, max_age_s: float) -> str | None:
        return self.samples.stale(now, max_age_s)

    def tick(self, now: float, engaged_since_s: float) -> Tick | None:
        """The tick at ``now``, or None before attitude and position have both arrived."""
        smp = self.samples
        att, pos = smp.attitude, smp.position
        if att is None or pos is None:
            return None
        # an arming can move what the vehicle reports (a simulator starts its scenario there): engaging
        # on a sample from before it would start the controller from a state that is gone
        times = [smp.attitude_s, smp.position_s] + ([smp.imu_s] if smp.imu is not None else [])
        return Tick(now, self.boot_clock.to_boot_ms(now), att, pos, smp.load_factor, min(times) > engaged_since_s)

    def estimate(self, estimator: FlightPathEstimator, tick: Tick, *, restart: bool) -> Any:
        """At the hand-over restart from the latest position sample; predict the estimate to the tick."""
        if restart:
            estimator.reset(self._measurement(self.samples.position_s))
        return estimator.predict_to(tick.stamp, tick.measured_input)

    def covered(self, duration_s: float, now: float) -> bool:
        """The daemon's clock has covered the duration since the first engagement (a tick can be lost to
        a dropped datagram)."""
        return self.origin is not None and now - self.origin >= duration_s


TickSource = LockstepSource | LatestSource
