"""The consensus on the cluster centres as both loops run it (`centers = "consensus"`).

The kernel and the co-simulation build the same `ConsensusBank` here and feed it alike:
each MAP's fresh statistics from the MSDs it serves (its own matching), and the totals
it heard from MAPs it counts as neighbours (‖q_j − q_i‖ ≤ r, from the positions carried
and its own; float32 on the wire). The ground truth the metrics compare with is the
centralised Lloyd step on all MSDs from the same shared start (labels aligned).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from cosim.core.clock import us
from cosim.core.params import Params
from cosim.swarm.consensus import (
    ConsensusBank,
    center_disagreement_m,
    center_error_m,
    local_statistics,
    shared_start,
)


def consensus_bank(params: Params, seed: int) -> ConsensusBank:
    """Every MAP's consensus state at the start: the shared start, no mass yet. A MAP
    counts as its out-degree the neighbours it heard in the last neighbor_timeout_s plus
    one beacon period (the previous round's, even when entries expire within a tick)."""
    window_us = us(params.neighbor_timeout_s) + us(params.beacon_period_s)
    start = shared_start(params.k, params.init_pos_box_m, seed)
    return ConsensusBank(params.L, params.k, start, us(params.consensus_epoch_s), window_us)


def statistics_of(
    y: np.ndarray, server: Callable[[], np.ndarray]
) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """The bank's `statistics`: MAPs `rows`' sums and counts of the MSDs they serve
    (`server()`: each MSD's serving MAP, all L, or −1; computed only when asked)."""

    def stats(rows: np.ndarray, estimates: np.ndarray) -> np.ndarray:
        return local_statistics(y, server(), estimates)[rows]

    return stats


def within_range(q_receiver: np.ndarray, q_sender: np.ndarray, r_m: float) -> np.ndarray:
    """Which (receiver, sender) position pairs (N×2 each) are neighbours: ‖·‖ ≤ r."""
    dx = q_sender[:, 0] - q_receiver[:, 0]
    dy = q_sender[:, 1] - q_receiver[:, 1]
    return dx * dx + dy * dy <= r_m * r_m


def to_wire(totals: np.ndarray) -> np.ndarray:
    """What a float32 field does to the running totals."""
    return np.asarray(totals, dtype=np.float32).astype(np.float64)


def center_columns(held: np.ndarray, truth: np.ndarray, bytes_sent: int, window_s: float) -> dict:
    """A sample's centre columns: the error of the centres the MAPs hold (held (n, k, 2),
    one row per alive MAP that holds centres) against the truth (k, 2), their spread, and
    the consensus bytes sent in the window."""
    every = np.ones(len(held), dtype=bool)
    mean, worst = center_error_m(held, truth, every)
    return {
        "center_error_m": mean,
        "center_error_max_m": worst,
        "center_disagreement_m": center_disagreement_m(held, every),
        "consensus_bytes_per_s": bytes_sent / window_s,
    }
