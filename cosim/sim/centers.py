"""Cluster centres as the ground station broadcasts them and the MAP controllers take them.

A `DEBUG_FLOAT_ARRAY` named `CENTERS` from the ground station (system 255): array_id =
K, data = x0, y0, x1, y1, … A controller accepts only valid frames of at most its K
centres from that sender.
"""

from __future__ import annotations

import numpy as np

from cosim.mavlink.codec import FrameBatch, ParsedBatch
from cosim.mavlink.messages import (
    CENTERS_NAME,
    DEBUG_ARRAY,
    DEBUG_FLOATS,
    GCS_COMPID,
    GCS_SYSID,
)
from cosim.sim.refusals import BAD_CONTENT
from cosim.vehicles.transport import WRONG_TARGET, refusal_reasons


def centers_fields(centers: np.ndarray, t_us: int) -> dict:
    """DEBUG_FLOAT_ARRAY fields of a CENTERS frame: array_id = K, data = x0, y0, x1, y1…"""
    data = np.zeros((1, DEBUG_FLOATS), dtype=np.float32)
    flat = np.asarray(centers, dtype=np.float64).reshape(-1)
    data[0, : len(flat)] = flat
    return {"time_usec": t_us, "name": CENTERS_NAME, "array_id": len(centers), "data": data}


def center_reasons(batch: FrameBatch, parsed: ParsedBatch, k_max: int) -> np.ndarray:
    """Why each frame is not acceptable centres ("" if it is): a bad frame, not from
    the ground station, or not a CENTERS frame of at most k_max centres."""
    f = parsed.fields
    reasons = refusal_reasons(batch, parsed.valid, DEBUG_ARRAY)
    ours = (parsed.sysid == GCS_SYSID) & (parsed.compid == GCS_COMPID)
    content = (f["name"] == CENTERS_NAME) & (f["array_id"] <= k_max)
    reasons = np.where(parsed.valid & ~content, BAD_CONTENT, reasons)
    return np.where(parsed.valid & ~ours, WRONG_TARGET, reasons)


def centers_carried(parsed: ParsedBatch) -> np.ndarray | None:
    """The K centres (complex x + iy) the first frame carries, or None if it is no valid
    CENTERS frame."""
    f = parsed.fields
    if not (parsed.valid[0] and f["name"][0] == CENTERS_NAME):
        return None
    k = int(f["array_id"][0])
    data = f["data"][0, : 2 * k].astype(np.float64)
    return data[0::2] + 1j * data[1::2]
