"""The seed streams of a sweep: a case's draws come from SeedSequence entropy naming its stage, grid point and sample."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["CALIBRATION_TAG", "PART_TAG", "part_stream", "case_entropy", "case_values", "case_seed", "drawn"]

# Evaluation entropy is [seed, grid index, sample] (unchanged since the first sweeps, so their tables keep
# their bytes); calibration entropy is [seed, CALIBRATION_TAG, grid index, sample]. A grid index is below
# the sweep's 10⁶-run cap and the tag is not, so on one seed (calibration.seed's default) the two never
# coincide. On two different seeds they can: SeedSequence splits a seed ≥ 2³² into 32-bit words, so
# sweep.seed = TAG·2³² + s and calibration.seed = s give the same entropy. The spec therefore compares the
# drawn scenario seeds themselves and refuses such a file.
CALIBRATION_TAG = 0x5EEDCA1B
# a study of a [[part]] file draws on a stream of its own: [seed, PART_TAG, part_stream(name), grid index,
# sample] (calibration: [seed, CALIBRATION_TAG, PART_TAG, part_stream(name), grid index, sample])
PART_TAG = 0x9A27


def part_stream(name: str) -> int:
    """A part's stream number: the first 4 bytes of sha256(name), so renaming a part redraws its cases."""
    return int.from_bytes(hashlib.sha256(name.encode()).digest()[:4], "little")


def case_entropy(
    seed: int, grid_index: int, sample: int, *, calibration: bool = False, stream: int | None = None
) -> list[int]:
    """The SeedSequence entropy of one case: its stage (evaluation or calibration), its part's stream (None:
    the single stream of a file without parts), grid point and sample."""
    head = [seed, CALIBRATION_TAG] if calibration else [seed]
    part = [] if stream is None else [PART_TAG, stream]
    return [*head, *part, grid_index, sample]


def case_seed(seed: int, grid_index: int, sample: int, *, calibration: bool = False, stream: int | None = None) -> int:
    """The case's scenario.seed: the first draw of its stream (what case_values puts there)."""
    entropy = case_entropy(seed, grid_index, sample, calibration=calibration, stream=stream)
    return int(np.random.default_rng(np.random.SeedSequence(entropy)).integers(0, 2**62))


def case_values(
    seed: int,
    grid_keys: Sequence[str],
    random: Sequence[tuple[str, float, float]],
    grid_index: int,
    point: Sequence[Any],
    sample: int,
    *,
    calibration: bool = False,
    stream: int | None = None,
) -> dict[str, Any]:
    """The case's swept values and its disturbance seed, drawn from its own seed stream.

    Draw order is fixed (seed first, then the random keys sorted by name), so neither the order of the
    keys in the file nor the number of samples changes an existing case: growing `samples` extends a sweep.
    """
    entropy = case_entropy(seed, grid_index, sample, calibration=calibration, stream=stream)
    rng = np.random.default_rng(np.random.SeedSequence(entropy))
    values: dict[str, Any] = {"scenario.seed": int(rng.integers(0, 2**62))}
    values.update(dict(zip(grid_keys, point)))
    for key, lo, hi in sorted(random):
        values[key] = drawn(float(rng.uniform(lo, hi)))
    return values


def drawn(value: float) -> float:
    """A random draw as a run flies it: 4 decimals keeps the table readable; the run uses exactly this."""
    return round(value, 4)
