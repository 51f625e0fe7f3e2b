"""Statistics over seeds: Student-t bands, recovery ratios and how both are written.

The claims table and the figures share these, so a band in a figure and a CI in the
table are the same numbers.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np


def mean_ci(
    values: Any, axis: int = 0, level: float = 0.95
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean, low, high) along `axis`: Student-t interval over the (non-NaN) samples;
    the band is the mean itself where fewer than two samples exist."""
    from scipy import stats

    v = np.asarray(values, dtype=float)
    n = np.sum(~np.isnan(v), axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(v, axis=axis)
            sd = np.nanstd(v, axis=axis, ddof=1)
        half = stats.t.ppf(0.5 + level / 2, np.maximum(n - 1, 1)) * sd / np.sqrt(np.maximum(n, 1))
    half = np.where(n >= 2, half, 0.0)
    half = np.where(np.isnan(half), 0.0, half)
    return mean, mean - half, mean + half


def recovery_ratios(t_s: np.ndarray, v: np.ndarray, t_fail_s: float, window_s: float) -> np.ndarray:
    """Per seed (rows of v): mean over the last window / mean over the window before the
    failure (docs/method.md §10.4)."""
    before = (t_s >= t_fail_s - window_s) & (t_s < t_fail_s)
    last = t_s >= t_s[-1] - window_s + 1e-9
    with np.errstate(invalid="ignore", divide="ignore"):
        return v[:, last].mean(axis=1) / v[:, before].mean(axis=1)


def fmt_number(x: float | None, nd: int = 3) -> str:
    """`x` to `nd` significant digits; "—" for a missing (None or NaN) value."""
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}g}"


def ci_text(values: Any) -> str:
    """The "mean [low, high]" of the samples' 95 % Student-t interval, as the tables print it."""
    m, lo, hi = (float(a) for a in mean_ci(values))
    return f"{fmt_number(m)} [{fmt_number(lo)}, {fmt_number(hi)}]"
