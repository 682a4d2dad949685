"""Physical constants and the angle convention every layer shares: gravity and the one angle wrap."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["GRAVITY_M_S2", "STANDARD_GRAVITY_M_S2", "wrap_angle"]

#: g of the model every controller is designed and flown on: the paper's g = 9.81 m/s² (Sec. 4).
#: The numbers (gains, certificates, summary.json) depend on this exact value.
GRAVITY_M_S2 = 9.81

#: Standard gravity g₀ = 9.80665 m/s² (ISO 80000-3), the unit JSBSim reports accelerations in ("g").
#: It is not a second model constant: a plant adapter converts JSBSim's output with it (n_z = −a_z / g₀)
#: because that is how JSBSim defines its g, while the model above keeps the paper's 9.81. Using 9.81
#: there would misreport JSBSim's load factor by 0.03 %; using 9.80665 in the model would change the paper's
#: design. Both live here so there is one place to look up which g a formula means.
STANDARD_GRAVITY_M_S2 = 9.80665
_TWO_PI = 2.0 * math.pi


def wrap_angle(angle: np.ndarray | float) -> np.ndarray | float:
    """Wrap an angle (rad) to (−π, π]: w = π − ((π − a) mod 2π), elementwise on arrays.

    The interval is half-open on purpose: −π and π are the same direction and both map to +π
    (atan2(sin a, cos a) would return −π for a = −π, so it is not used). A float in gives a float out.
    """
    if isinstance(angle, float):
        # a scalar (np.float64 too) without the array round trip: Python's float % is np.mod's
        # floored remainder bit for bit (fmod, then the divisor's sign), at a tenth of the cost
        return float(math.pi - ((math.pi - angle) % _TWO_PI))
    w = math.pi - np.mod(math.pi - np.asarray(angle, dtype=float), _TWO_PI)
    return float(w) if np.ndim(w) == 0 else w
