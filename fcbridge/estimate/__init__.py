"""State estimation for the controller: the flight-path EKF (x = (χ, γ), ẋ, disturbance d).

The pure filter steps are reached as ``fcbridge.estimate.flight_path.predict`` / ``.update`` (defined in
``fcbridge.estimate.flight_path.ekf``); they are not re-exported here because those generic names would
clash with future estimators.
"""

from fcbridge.estimate.flight_path.config import EstimatorConfig
from fcbridge.estimate.flight_path.ekf import FlightPathModel, InnovationResult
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
    "measurement_from_velocity",
    "measurement_problem",
    "wrap_angle",
]
