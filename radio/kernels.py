"""Compiled per-link loop of the radio (numba): the L×L counters of a broadcast round."""

from __future__ import annotations

import numba as nb


@nb.njit(cache=True, nogil=True)
def count_round(sent, delivered, corrupted, dropped, senders, receivers, reach, ok, bad):
    """Add one round's outcomes (rows: senders, columns: receivers) to the link counters.

    Equals `c.x[np.ix_(senders, receivers)] += outcome` for unique senders and receivers.
    """
    for a in range(senders.shape[0]):
        s = senders[a]
        for b in range(receivers.shape[0]):
            r = receivers[b]
            sent[s, r] += reach[a, b]
            delivered[s, r] += ok[a, b]
            corrupted[s, r] += bad[a, b]
            dropped[s, r] += reach[a, b] and not ok[a, b] and not bad[a, b]
