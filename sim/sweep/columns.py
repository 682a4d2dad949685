"""results.csv's metric columns as the sweep report reads them: a column's values over the runs without errors,
the paired metrics' labels and display scales, and how a number is printed in summary.md and on the plots."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["PAIRED_LABELS", "column_floats", "printed"]

_DEG = 180.0 / math.pi
# metric column → (label, display scale, unit of a difference); the order is that of the tables and the plot
PAIRED_LABELS = {
    "e_chi_itae": ("ITAE e_χ", 1.0, ""),
    "e_gamma_itae": ("ITAE e_γ", 1.0, ""),
    "e_chi_overshoot_pct": ("overshoot e_χ", 1.0, " pp"),
    "e_gamma_overshoot_pct": ("overshoot e_γ", 1.0, " pp"),
    "e_chi_final_abs_rad": ("final \\|e_χ\\|", _DEG, "°"),
    "e_gamma_final_abs_rad": ("final \\|e_γ\\|", _DEG, "°"),
    "e_itae_sum": ("ITAE sum", 1.0, ""),
}


def column_floats(rows: list[dict[str, str]], col: str, scale: float = 1.0) -> np.ndarray:
    """scale × the column's values over the rows without an error and with a value (empty cells left out)."""
    return np.array([float(r[col]) * scale for r in rows if not r["error"] and r[col] != ""], dtype=float)


def printed(x: float, fmt: str = ".3g") -> str:
    """x as a report prints it: "–" for a missing (non-finite) value."""
    return "–" if not math.isfinite(x) else format(x, fmt)
