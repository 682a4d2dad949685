"""Plant models for control: ẋ = f(x, u) with analytic Jacobians A = ∂f/∂x, B = ∂f/∂u."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fcbridge.units import GRAVITY_M_S2

__all__ = ["PlantModel", "FixedWingKinematic"]


class PlantModel(Protocol):
    """What the control design needs from a plant: dynamics, Jacobians, trim.

    Shapes: x : (n,), u : (m,), f : (n,), A : (n, n), B : (n, m).
    """

    @property
    def n_states(self) -> int: ...

    @property
    def n_inputs(self) -> int: ...

    @property
    def state_names(self) -> tuple[str, ...]: ...

    @property
    def input_names(self) -> tuple[str, ...]: ...

    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray: ...

    def A(self, x: np.ndarray, u: np.ndarray) -> np.ndarray: ...

    def B(self, x: np.ndarray, u: np.ndarray) -> np.ndarray: ...

    def trim(self) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True, slots=True)
class FixedWingKinematic:
    """The paper's fixed-wing point-mass kinematics (Sec. 4, eq. for χ̇, γ̇).

    x = (χ course rad, γ flight-path rad), u = (φ roll rad, n_z load factor g)::

        χ̇ = g tan φ / V
        γ̇ = g (n_z cos φ − cos γ) / V

    The disturbance d of ẋ = f + d is not part of the model; the simulator adds it.
    """

    airspeed_m_s: float = 25.0
    gravity_m_s2: float = GRAVITY_M_S2

    def __post_init__(self) -> None:
        if not (np.isfinite(self.airspeed_m_s) and self.airspeed_m_s > 0.0):
            raise ValueError(f"airspeed_m_s must be finite and > 0, got {self.airspeed_m_s}")
        if not (np.isfinite(self.gravity_m_s2) and self.gravity_m_s2 > 0.0):
            raise ValueError(f"gravity_m_s2 must be finite and > 0, got {self.gravity_m_s2}")

    @property
    def n_states(self) -> int:
        return 2

    @property
    def n_inputs(self) -> int:
        return 2

    @property
    def state_names(self) -> tuple[str, ...]:
        return ("course_rad", "flight_path_rad")

    @property
    def input_names(self) -> tuple[str, ...]:
        return ("roll_rad", "load_factor")

    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """f(x, u) = [g tan φ / V, g (n_z cos φ − cos γ) / V] : (2,)."""
        k = self.gravity_m_s2 / self.airspeed_m_s
        gamma = x[1]
        phi, nz = u[0], u[1]
        return np.array([k * np.tan(phi), k * (nz * np.cos(phi) - np.cos(gamma))])

    def A(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """A = ∂f/∂x = [[0, 0], [0, g sin γ / V]] : (2, 2)."""
        k = self.gravity_m_s2 / self.airspeed_m_s
        return np.array([[0.0, 0.0], [0.0, k * np.sin(x[1])]])

    def B(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """B = ∂f/∂u = [[g sec²φ / V, 0], [−g n_z sin φ / V, g cos φ / V]] : (2, 2)."""
        k = self.gravity_m_s2 / self.airspeed_m_s
        phi, nz = u[0], u[1]
        c = np.cos(phi)
        return np.array([[k / (c * c), 0.0], [-k * nz * np.sin(phi), k * c]])

    def trim(self) -> tuple[np.ndarray, np.ndarray]:
        """Level straight flight: x = (0, 0), u = (0, 1)."""
        return np.zeros(2), np.array([0.0, 1.0])
