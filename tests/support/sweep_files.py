"""Sweep test files: a sweep TOML written into a test's folder, a results table read back, a run's seed."""

from __future__ import annotations

import csv
from pathlib import Path

__all__ = ["read_table", "run_seed", "write_sweep"]


def write_sweep(folder: Path, text: str, name: str = "sweep.toml") -> Path:
    """``text`` written to ``folder/name``; returns the path."""
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


def read_table(path: Path) -> list[dict[str, str]]:
    """The rows of a CSV table (results.csv, calibration.csv) as dicts."""
    with path.open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def run_seed(overrides: tuple[str, ...]) -> int:
    """The scenario.seed among a planned run's overrides (exactly one)."""
    (value,) = [o.split("=", 1)[1] for o in overrides if o.startswith("scenario.seed=")]
    return int(value)
