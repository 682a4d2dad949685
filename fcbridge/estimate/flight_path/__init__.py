"""The flight-path EKF, x = (χ, γ), its rate ẋ and the disturbance d: config, measurement, pure steps, estimator.

`ekf` holds the pure `predict`/`update` (numpy only); `estimator` the thin stateful class around
them; `config` and `measurement` the tuning and the telemetry sample. This face names
them all, ``fcbridge.estimate.flight_path.predict`` included.
"""

from fcbridge.estimate.flight_path.config import EstimatorConfig
from fcbridge.estimate.flight_path.ekf import (
    FlightPathModel,
    InnovationResult,
    adapt_process_noise_scale,
    initial_covariance,
    measurement_noise,
    predict,
    process_noise,
    transition,
    update,
)
from fcbridge.estimate.flight_path.estimator import FlightPathEstimate, FlightPathEstimator, UpdateStatus
from fcbridge.estimate.flight_path.measurement import (
    FlightPathMeasurement,
    measurement_from_velocity,
    measurement_problem,
)
from fcbridge.units import wrap_angle

__all__ = [
    "EstimatorConfig",
    "FlightPathEstimate",
    "FlightPathEstimator",
    "FlightPathMeasurement",
    "FlightPathModel",
    "InnovationResult",
    "UpdateStatus",
    "adapt_process_noise_scale",
    "initial_covariance",
    "measurement_from_velocity",
    "measurement_noise",
    "measurement_problem",
    "predict",
    "process_noise",
    "transition",
    "update",
    "wrap_angle",
]
