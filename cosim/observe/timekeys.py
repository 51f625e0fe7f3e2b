"""Sorted (group, µs) keys: the lookups a tlog's timeline is built from, for all MAPs at once.

A record of group g (a MAP row, a receiver's report, …) at t µs has the key
g · KEY_SHIFT + t, so one sorted array answers "the latest record of each group at or
before each time" with one `searchsorted`.
"""

from __future__ import annotations

import numpy as np

KEY_SHIFT = np.int64(1) << np.int64(42)  # (group, µs) sort keys: times below ~50 days


def group_keys(group: np.ndarray, t_us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sort order, sorted keys) of records by (group, time)."""
    keys = group.astype(np.int64) * KEY_SHIFT + t_us
    order = np.argsort(keys, kind="stable")
    return order, keys[order]


def latest_index(keys: np.ndarray, groups: np.ndarray, t_us: np.ndarray) -> np.ndarray:
    """For sorted (group, time) keys: index of the last record ≤ t per (group, t), or −1."""
    q = groups[:, None].astype(np.int64) * KEY_SHIFT + t_us[None, :]
    idx = np.searchsorted(keys, q, side="right") - 1
    owner = keys[np.maximum(idx, 0)] // KEY_SHIFT
    return np.where((idx >= 0) & (owner == groups[:, None]), idx, -1)


def rows_of(maps: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(row in the sorted `maps`, whether it is there) of each MAP id."""
    ids = np.asarray(ids).astype(np.int64)
    rows = np.searchsorted(maps, ids).clip(0, max(len(maps) - 1, 0))
    known = maps[rows] == ids if len(maps) else np.zeros(len(ids), dtype=bool)
    return rows, known
