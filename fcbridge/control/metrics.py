"""Response metrics of the paper's Fig. 4: ITAE, peak time and maximum overshoot."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

__all__ = ["itae", "overshoot_and_peak_time", "final_abs_error", "response_metrics"]


def itae(t_s: np.ndarray, e: np.ndarray) -> float:
    """ITAE = ∫₀ᵀ t |e(t)| dt, trapezoidal rule on the samples. t_s, e : (N,)."""
    t_s = np.asarray(t_s, dtype=float)
    y = t_s * np.abs(np.asarray(e, dtype=float))
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t_s)))


def overshoot_and_peak_time(t_s: np.ndarray, y: np.ndarray, final: float = 0.0) -> tuple[float, float]:
    """Maximum overshoot (%) and peak time (s) of a response settling to `final`.

    Step-like response (y₀ ≠ final): overshoot = max over t of the excursion beyond `final` on the
    side opposite to y₀, as a percentage of |y₀ − final|; peak time = time of that maximum
    (the largest excursion past the final value). If the response never crosses `final`, the
    overshoot is 0 and the peak time is the first time it came closest... here defined as 0.0.

    Pulse-like response (y₀ = final, e.g. ė starting from 0): the peak is the largest |y − final|;
    peak time is when it occurs, and the overshoot is the largest excursion on the opposite side of
    that peak, as a percentage of the peak magnitude.
    """
    t_s = np.asarray(t_s, dtype=float)
    d = np.asarray(y, dtype=float) - final
    scale0 = abs(d[0])
    peak_mag = float(np.max(np.abs(d)))
    if peak_mag == 0.0:
        return 0.0, 0.0
    if scale0 > 1e-9 * peak_mag:
        beyond = -np.sign(d[0]) * d
        i = int(np.argmax(beyond))
        if beyond[i] <= 0.0:
            return 0.0, 0.0
        return float(100.0 * beyond[i] / scale0), float(t_s[i] - t_s[0])
    i = int(np.argmax(np.abs(d)))
    opposite = -np.sign(d[i]) * d
    return float(100.0 * max(0.0, float(np.max(opposite))) / peak_mag), float(t_s[i] - t_s[0])


def final_abs_error(t_s: np.ndarray, e: np.ndarray, window_s: float = 2.0) -> float:
    """Mean |e| over the last window_s seconds of the record."""
    t_s = np.asarray(t_s, dtype=float)
    mask = t_s >= t_s[-1] - window_s
    return float(np.mean(np.abs(np.asarray(e, dtype=float)[mask])))


def response_metrics(
    t_s: np.ndarray, signals: Mapping[str, np.ndarray], final_window_s: float = 2.0
) -> dict[str, dict[str, float]]:
    """ITAE, max overshoot (%), peak time (s) and final |e| (mean over the last final_window_s) of each
    signal, with time measured from the record's first sample. t_s : (N,), each signal : (N,), N ≥ 2."""
    t = t_s - t_s[0]
    out: dict[str, dict[str, float]] = {}
    for name, sig in signals.items():
        os_pct, tp = overshoot_and_peak_time(t, sig)
        out[name] = {
            "itae": itae(t, sig),
            "overshoot_pct": os_pct,
            "peak_time_s": tp,
            "final_abs": final_abs_error(t, sig, final_window_s),
        }
    return out
