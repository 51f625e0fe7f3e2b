"""Statistics over seeds: bootstrap bands, recovery ratios, last-window means, settling
times, and how they are written.

The claims table and the figures share these, so a band in a figure and a CI in the
table are the same numbers.
"""

from __future__ import annotations

import functools
import math
import warnings
from typing import Any

import numpy as np

#: Resamples of the bootstrap interval and the seed of their draw (fixed: the same
#: samples always give the same interval, in a figure, a table and a verdict alike).
BOOTSTRAP_RESAMPLES = 4000
BOOTSTRAP_SEED = 20260522
#: How every interval is described, in the figures' titles and REPRODUCTION.md.
CI_METHOD = "95 % bootstrap percentile interval over seeds"
CI_SHORT = "95 % bootstrap CI"


@functools.lru_cache(maxsize=64)
def _resample_weights(n: int) -> np.ndarray:
    """(BOOTSTRAP_RESAMPLES, n): how often each of n samples is drawn in each resample
    (with replacement), divided by n, from the fixed seed: a resample's mean is the
    weights' row times the samples."""
    rng = np.random.default_rng([BOOTSTRAP_SEED, n])
    idx = rng.integers(0, n, size=(BOOTSTRAP_RESAMPLES, n))
    counts = np.zeros((BOOTSTRAP_RESAMPLES, n))
    np.add.at(counts, (np.arange(BOOTSTRAP_RESAMPLES)[:, None], idx), 1.0)
    weights = counts / n
    weights.flags.writeable = False
    return weights


def mean_ci(
    values: Any, axis: int = 0, level: float = 0.95
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean, low, high) along `axis`: the mean of the (non-NaN) samples and the
    percentile bootstrap interval of it (`BOOTSTRAP_RESAMPLES` resamples of the samples
    with replacement, drawn from `BOOTSTRAP_SEED`; low and high are the (1 − level)/2
    and (1 + level)/2 quantiles of the resamples' means). The samples are sorted before
    they are drawn from, so their order (which seed is which) does not change the interval.

    A resample's mean lies between the smallest and the largest sample, so the interval
    never leaves the metric's range (coverage and penetration in [0, 1], λ₂ and the
    centre error ≥ 0; exact 0s and 1s need no care). With two samples it is their range.
    The band is the mean itself where fewer than two samples exist (all NaN: NaN)."""
    v = np.moveaxis(np.asarray(values, dtype=float), axis, 0)
    shape = v.shape[1:]
    flat = np.sort(v.reshape(v.shape[0], -1), axis=0)  # NaN last in every column
    n = np.sum(~np.isnan(flat), axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a column of NaN only: NaN
        mean = np.nanmean(flat, axis=0)
    lo, hi = mean.copy(), mean.copy()
    q = [50 * (1 - level), 50 * (1 + level)]
    for k in np.unique(n[n >= 2]):
        cols = np.flatnonzero(n == k)
        means = _resample_weights(int(k)) @ flat[:k, cols]  # (resamples, columns)
        lo[cols], hi[cols] = np.percentile(means, q, axis=0)
    # rounding in the resampled means must not put the band a hair outside the samples
    ok = np.flatnonzero(n >= 2)
    lo[ok] = np.clip(lo[ok], flat[0, ok], mean[ok])
    hi[ok] = np.clip(hi[ok], mean[ok], flat[n[ok] - 1, ok])
    return mean.reshape(shape)[()], lo.reshape(shape)[()], hi.reshape(shape)[()]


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
    """The "mean [low, high]" of the samples' 95 % interval (`mean_ci`), as the tables
    print it."""
    m, lo, hi = (float(a) for a in mean_ci(values))
    return f"{fmt_number(m)} [{fmt_number(lo)}, {fmt_number(hi)}]"
