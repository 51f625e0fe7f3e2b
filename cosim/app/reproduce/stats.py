"""Statistics over seeds: Student-t bands, recovery ratios, last-window means, settling
times, and how they are written.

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


def _last_window(t_s: np.ndarray, window_s: float) -> np.ndarray:
    """The samples of the run's last `window_s` (its final instant minus window_s excluded)."""
    return t_s >= t_s[-1] - window_s + 1e-9


def recovery_ratios(t_s: np.ndarray, v: np.ndarray, t_fail_s: float, window_s: float) -> np.ndarray:
    """Per seed (rows of v): mean over the last window / mean over the window before the
    failure (docs/method.md §10.4)."""
    before = (t_s >= t_fail_s - window_s) & (t_s < t_fail_s)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v[:, _last_window(t_s, window_s)].mean(axis=1) / v[:, before].mean(axis=1)


def last_window_means(t_s: np.ndarray, v: np.ndarray, window_s: float) -> np.ndarray:
    """Per seed (rows of v): the mean over the run's last `window_s`, the same window as
    the recovery ratios' numerator (NaN samples skipped)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a seed with only NaN: NaN
        return np.nanmean(v[:, _last_window(t_s, window_s)], axis=1)


def settle_times_s(t_s: np.ndarray, v: np.ndarray, tol: float) -> np.ndarray:
    """Per seed (rows of v): the first sample time from which v stays ≤ tol up to the end
    of the run; NaN for a seed whose last sample is above tol (or NaN). A series that dips
    below tol and leaves again has not settled, so an early agreement by construction
    (every MAP holding the same start) does not count."""
    bad = ~(v <= tol)  # NaN counts as not settled
    n = v.shape[1]
    last_bad = np.where(bad.any(axis=1), n - 1 - np.argmax(bad[:, ::-1], axis=1), -1)
    first_ok = last_bad + 1
    out = np.full(v.shape[0], np.nan)
    settled = first_ok < n
    out[settled] = t_s[first_ok[settled]]
    return out


def fmt_number(x: float | None, nd: int = 3) -> str:
    """`x` to `nd` significant digits; "—" for a missing (None or NaN) value."""
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}g}"


def ci_text(values: Any) -> str:
    """The "mean [low, high]" of the samples' 95 % Student-t interval, as the tables print it."""
    m, lo, hi = (float(a) for a in mean_ci(values))
    return f"{fmt_number(m)} [{fmt_number(lo)}, {fmt_number(hi)}]"
