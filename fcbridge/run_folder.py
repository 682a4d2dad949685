"""design.json of a run folder: everything `fcbridge verify` needs to recheck every tick's flags without the code.

The document holds the plant model's constants (the equations are stated, not coded: χ̇ = g tan φ / V,
γ̇ = g (n_z cos φ − cos γ) / V), the period dt, the references, K, τ_min, the region (P, T, G, c, β, the value
rows, the envelope vertices, the ISS data with one and two channels, the sampled-data rate), the envelope the
vertices must cover, the command limits and the configuration that produced them. Floats are written by
`json` with repr, so they read back bit for bit.

``largest_d_bar`` (the largest d̄ for which the ISS level stays ≤ c) takes a region design of its own, about a
second each: a folder computes it for design.json always and for the later designs only while
LARGEST_D_BAR_BUDGET_S lasts (null after, as without a region), so a flight with many ground-station changes
does not hold the daemon's exit for minutes. Nothing rechecked depends on it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fcbridge.config import Config, ConfigError
from fcbridge.control.pid import CommandLimits
from fcbridge.control.region.certificate import SaturationRegion
from fcbridge.control.region.json_form import region_to_json
from fcbridge.controller import Controller
from fcbridge.gains import GainSet, design_region_from_config, envelope_from_config
from fcbridge.verify_design import design_file_name

__all__ = ["DESIGN_FORMAT", "LARGEST_D_BAR_BUDGET_S", "FlownDesign", "design_document", "write_design_files"]

DESIGN_FORMAT = "fcbridge-design-1"
#: seconds a folder spends on the later designs' largest_d_bar (see the module docstring)
LARGEST_D_BAR_BUDGET_S = 10.0


def _jsonable(value: Any) -> Any:
    """Config values as JSON: tuples and arrays as lists, everything else as is."""
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def _envelope(config: Config) -> dict[str, float] | None:
    try:
        env = envelope_from_config(config)
    except (ValueError, ConfigError):
        return None
    return {f.name: float(getattr(env, f.name)) for f in dataclasses.fields(env)}


def _largest_d_bar(config: Config, K: np.ndarray) -> dict[str, Any] | None:
    """The largest per-channel d̄ (scaled from the configured one) for which the ISS level stays ≤ c."""
    try:
        res = design_region_from_config(config, K)
    except (ValueError, ConfigError):
        return None
    if res.region is None:
        return None
    d = res.region.d_bar
    return {
        "one_channel": (res.d_bar_scale_max * d).tolist() if math.isfinite(res.d_bar_scale_max) else None,
        "two_channel": (res.d_bar_scale_max_split * d).tolist() if math.isfinite(res.d_bar_scale_max_split) else None,
        "status": res.status,
        "notes": list(res.notes),
    }


@dataclass(frozen=True, eq=False)
class FlownDesign:
    """What a run's certificate flags are checked against while one design flies: the config, the gain set, the
    region the controller checks with (None where the gains' region does not fit the limits flown), the plant
    model, the command limits, the references and τ_min (taken from a Controller)."""

    config: Config
    gains: GainSet
    region: SaturationRegion | None
    plant: Any
    limits: CommandLimits
    reference: tuple[float, ...]
    tau_min: float

    @classmethod
    def of(cls, config: Config, controller: Controller) -> FlownDesign:
        c = controller
        ref = tuple(float(v) for v in c.reference)
        return cls(config, c.gains, c.region, c.plant, c.limits, ref, c.certificate_tau_min)


def design_document(design: FlownDesign, *, with_largest_d_bar: bool = True) -> dict[str, Any]:
    """design.json for the ticks flown with `design` (the gain set and region their flags are checked against);
    ``largest_d_bar`` left null unless ``with_largest_d_bar``."""
    config, gains, region, plant, lim = design.config, design.gains, design.region, design.plant, design.limits
    doc: dict[str, Any] = {
        "format": DESIGN_FORMAT,
        "plant": {
            "model": type(plant).__name__,
            "equations": "chi_dot = g tan(phi) / V, gamma_dot = g (n_z cos(phi) - cos(gamma)) / V",
            "airspeed_m_s": float(getattr(plant, "airspeed_m_s", math.nan)),
            "gravity_m_s2": float(getattr(plant, "gravity_m_s2", math.nan)),
        },
        "dt_s": float(config.scenario.dt_s),
        "reference": list(design.reference),
        "angle_states": [True, False],
        "K": np.asarray(gains.K, dtype=float).tolist(),
        "tau_min": float(design.tau_min) if region is not None else None,
        "limits": {
            "u_min": lim.u_min.tolist(),
            "u_max": lim.u_max.tolist(),
            "rate_min": lim.rate_min.tolist(),
            "rate_max": lim.rate_max.tolist(),
        },
        "envelope": _envelope(config),
        "region": None,
        "largest_d_bar": None,
        "config": _jsonable(dataclasses.asdict(config)),
    }
    if region is not None and gains.region_vertices is not None:
        doc["region"] = region_to_json(region, gains.region_vertices)
        doc["largest_d_bar"] = _largest_d_bar(config, gains.K) if with_largest_d_bar else None
    return doc


def write_design_files(
    folder: Path,
    designs: Sequence[FlownDesign],
    flown: Iterable[int],
    *,
    budget_s: float = LARGEST_D_BAR_BUDGET_S,
    clock: Callable[[], float] = time.monotonic,
) -> None:
    """design.json (design 0) and design-n.json for each later design n in `flown` (the numbers record.csv holds),
    written with json's repr floats (exact round trip; inf as Infinity, which json reads back); the later ones get
    ``largest_d_bar`` while ``budget_s`` of ``clock`` lasts."""
    t0 = clock()
    for n in sorted({0, *(int(v) for v in flown if v >= 0)}):  # −1: a design not kept (MAX_KEPT_DESIGNS)
        doc = design_document(designs[n], with_largest_d_bar=n == 0 or clock() - t0 < budget_s)
        (Path(folder) / design_file_name(n)).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
