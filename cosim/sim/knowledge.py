"""What each MAP heard over the radio, kept per MAP as a short list of the MAPs it heard.

Row i of a `Knowledge` lists, ascending, the MAPs whose beacons reached MAP i and, in
the same slots, what it last heard of each. The control law
(`cosim.swarm.law.control_heard`), the beacon store and the memory then cost the
entries heard, not L per MAP: 10 000 MAPs need no 10 000² tables. L×L tables
(`KnowledgeTables`) are only a view for small swarms and tests.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cosim.core.jit import jit

#: "never heard": far below any simulated time, with room to subtract a timeout
NEVER_US = np.iinfo(np.int64).min // 2
#: a new `Knowledge`'s floor: every entry ever heard is listed
LISTED_FROM_US = NEVER_US + 1
#: slots per MAP of a new `Knowledge` (doubled whenever a MAP's row is full)
HEARD_SLOTS = 16


class Knowledge(NamedTuple):
    """What the MAPs received over the radio. Row i lists the MAPs it heard and has not
    yet found expired, `cols[i, :count[i]]` ascending, and in the same slots what it last
    heard of each: position, velocity (complex x + iy), user count N_u and when. Every
    MAP heard at or after floor_us[i] (the last expiry threshold) is listed; the rows
    grow (doubling) when one is full (`widened`)."""

    cols: np.ndarray  # L×capacity int64: the MAP ids heard
    count: np.ndarray  # L int64
    floor_us: np.ndarray  # L int64
    q: np.ndarray  # L×capacity complex: positions heard
    p: np.ndarray  # L×capacity complex: velocities heard
    nu: np.ndarray  # L×capacity: user counts N_u heard
    heard_us: np.ndarray  # L×capacity int64: when the slot was last heard


class KnowledgeTables(NamedTuple):
    """Knowledge as L×L tables, row i what MAP i heard of column j (small swarms, tests)."""

    kq: np.ndarray  # complex positions
    kp: np.ndarray  # complex velocities
    knu: np.ndarray  # user counts
    heard_us: np.ndarray  # int64, NEVER_US where not heard (or no longer listed)


def empty_knowledge(n: int, slots: int = HEARD_SLOTS) -> Knowledge:
    """Knowledge of n MAPs that heard nobody yet."""
    return Knowledge(
        np.zeros((n, slots), np.int64), np.zeros(n, np.int64), np.full(n, LISTED_FROM_US),
        np.zeros((n, slots), np.complex128), np.zeros((n, slots), np.complex128),
        np.zeros((n, slots)), np.full((n, slots), NEVER_US, np.int64),
    )  # fmt: skip


@jit
def heard_slot(known, i, j, lo=0):
    """The slot of MAP j in MAP i's list, inserted (ascending; later slots shifted) if
    it is not listed; row i must have a free slot (`heard_room`). `lo`: a slot known to
    hold a column below j (a search hint), or 0."""
    cols, c = known.cols, known.count[i]
    hi = c
    while lo < hi:  # first slot whose column is ≥ j
        mid = (lo + hi) // 2
        if cols[i, mid] < j:
            lo = mid + 1
        else:
            hi = mid
    if lo < c and cols[i, lo] == j:
        return lo
    for s in range(c, lo, -1):
        cols[i, s] = cols[i, s - 1]
        known.q[i, s] = known.q[i, s - 1]
        known.p[i, s] = known.p[i, s - 1]
        known.nu[i, s] = known.nu[i, s - 1]
        known.heard_us[i, s] = known.heard_us[i, s - 1]
    cols[i, lo] = j
    known.count[i] = c + 1
    return lo


@jit
def heard_room(count, receiver):
    """Slots a row may need after storing copies to `receiver`: its entries plus the
    copies it receives."""
    copies = np.zeros(count.shape[0], dtype=np.int64)
    need = 0
    for r in receiver:
        copies[r] += 1
        need = max(need, count[r] + copies[r])
    return need


def widened(known: Knowledge, slots: int) -> Knowledge:
    """`known` with rows of at least `slots` slots (the width doubled as often as needed);
    the same object if they are wide enough already."""
    width = old = known.cols.shape[1]
    while width < slots:
        width *= 2
    if width == old:
        return known
    grown = empty_knowledge(known.count.shape[0], width)
    for field, a in zip(Knowledge._fields, known, strict=True):
        b = getattr(grown, field)
        if a.ndim == 2:
            b[:, :old] = a
        else:
            b[:] = a
    return grown


def _row_ranks(count: np.ndarray) -> np.ndarray:
    """0, 1, …, count[0] − 1, 0, 1, …, count[1] − 1, …: each entry's slot in its row."""
    return np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)


def knowledge_from_tables(n: int, tables: KnowledgeTables) -> Knowledge:
    """Knowledge of n MAPs listing every entry of L×L tables heard after NEVER_US (row i:
    what MAP i heard of column j), as tests write it by hand."""
    rows, cols = np.nonzero(np.asarray(tables.heard_us) > NEVER_US)
    count = np.bincount(rows, minlength=n).astype(np.int64)
    known = empty_knowledge(n, max(HEARD_SLOTS, int(count.max(initial=0))))
    rank = _row_ranks(count)
    known.cols[rows, rank] = cols
    known.count[:] = count
    for field, table in zip(("q", "p", "nu", "heard_us"), tables, strict=True):
        getattr(known, field)[rows, rank] = np.asarray(table)[rows, cols]
    return known


def knowledge_tables(known: Knowledge) -> KnowledgeTables:
    """The listed knowledge as L×L tables (kq, kp, knu, heard_us; NEVER_US and zeros
    where not listed): for small swarms and tests."""
    k, n = known, known.count.shape[0]
    rows = np.repeat(np.arange(n), k.count)
    slots = _row_ranks(k.count)
    cols = k.cols[rows, slots]
    kq, kp = np.zeros((n, n), np.complex128), np.zeros((n, n), np.complex128)
    knu, heard_us = np.zeros((n, n)), np.full((n, n), NEVER_US, np.int64)
    for table, values in ((kq, k.q), (kp, k.p), (knu, k.nu), (heard_us, k.heard_us)):
        table[rows, cols] = values[rows, slots]
    return KnowledgeTables(kq, kp, knu, heard_us)
