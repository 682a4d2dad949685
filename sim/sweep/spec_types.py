"""What a validated sweep file is: SweepSpec, its studies (SweepPart) and its [calibration] (CalibrationSpec),
and the error a malformed one raises. sim.sweep.spec reads a file into these."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fcbridge.validation import ConfigError
from sim.closed_loop import Variant
from sim.sweep.seeds import part_stream

__all__ = ["SINGLE_PART", "CalibrationSpec", "SweepConfigError", "SweepPart", "SweepSpec"]


class SweepConfigError(ConfigError):
    """The sweep file (or the --out folder it would resume) is malformed."""


SINGLE_PART = "main"  # the part name of a file without [[part]] (no part column, no part in the run ids)


@dataclass(frozen=True, slots=True)
class CalibrationSpec:
    """[calibration]: the seed and the cases per grid point of every part's calibration stream, and the
    (ω_n, ζ) grid tuned_decoupled_PID searches and the lqr.error_max_deg values tuned_lqr_PI searches."""

    seed: int
    samples: int
    pid_omega_n: tuple[float, ...]
    pid_zeta: tuple[float, ...]
    lqr_error_max_deg: tuple[float, ...] = (15.0, 30.0, 45.0, 60.0)


@dataclass(frozen=True, slots=True)
class SweepPart:
    """One study of a sweep file (a [[part]], or the whole file without them): its base scenario, plant,
    samples and case tables. fixed : [(key, value)], grid : [(key, values)], random : [(key, low, high)].
    cases_of : the part whose cases this one flies (its own name unless the file says `same_cases_as`: then
    its draws of that part's keys, and its disturbance seeds, are that part's, and the two are never pooled)."""

    name: str
    base_path: Path | None
    base_data: dict[str, Any]
    base_digest: str
    samples: int
    plant: str
    fixed: tuple[tuple[str, Any], ...]
    grid: tuple[tuple[str, tuple[Any, ...]], ...]
    random: tuple[tuple[str, float, float], ...]
    cases_of: str = ""

    @property
    def swept_keys(self) -> tuple[str, ...]:
        return tuple(k for k, _ in self.grid) + tuple(k for k, _, _ in self.random)

    @property
    def stream(self) -> int | None:
        """The seed stream the part's cases come from: None for a file without parts (its one stream), else
        the stream of the part whose cases it flies."""
        if self.name == SINGLE_PART and not self.cases_of:
            return None
        return part_stream(self.cases_of or self.name)

    @property
    def owns_cases(self) -> bool:
        """Whether the part draws its own cases (False: it flies another part's, `same_cases_as`)."""
        return self.cases_of in ("", self.name)

    @property
    def n_grid(self) -> int:
        return math.prod(len(v) for _, v in self.grid)

    @property
    def n_cases(self) -> int:
        return self.n_grid * self.samples


@dataclass(frozen=True, slots=True)
class SweepSpec:
    """A validated sweep file. Keys are dotted config paths ("scenario.roll0_deg");
    fixed : [(key, value)], grid : [(key, values)], random : [(key, low, high)], all in file order.

    parts: the studies the file holds, each flown by every variant (one part named "main" without [[part]];
    with [[part]] the top-level base, plant, samples and tables are the file's shared defaults);
    calibration: the [calibration] table (None without one)."""

    path: Path
    base_path: Path | None
    base_data: dict[str, Any]
    base_digest: str
    seed: int
    samples: int
    plant: str
    variants: tuple[Variant, ...]
    converged_deg: float
    fixed: tuple[tuple[str, Any], ...]
    grid: tuple[tuple[str, tuple[Any, ...]], ...]
    random: tuple[tuple[str, float, float], ...]
    parts: tuple[SweepPart, ...]
    multipart: bool = False
    calibration: CalibrationSpec | None = None

    @property
    def swept_keys(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(k for part in self.parts for k in part.swept_keys))

    @property
    def n_cases(self) -> int:
        return sum(part.n_cases for part in self.parts)

    @property
    def n_runs(self) -> int:
        return self.n_cases * len(self.variants)

    @property
    def distinct_parts(self) -> tuple[str, ...]:
        """The parts that draw their own cases: a pooled row over these holds every case once."""
        return tuple(p.name for p in self.parts if p.owns_cases)

    @property
    def calibrated_variants(self) -> tuple[Variant, ...]:
        return tuple(v for v in self.variants if v.calibration is not None)
