"""How the MAP controllers count the frames they refuse: per link and machine reason.

Each link's refusals (`LINKS`: "controller" for their vehicle links, "radio" for
beacons, "ground" for cluster centres) go into one counter of `ControllerBank.rejected`:
bad frames by the framing check that failed (`refusal_reasons`), frames from a system
or component other than the expected sender as `wrong_target`, well-framed frames that
are no beacon or centres as `bad_content`. Bad beacon frames the radio medium refused
never reach the controllers (it counts them).
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from cosim.mavlink.codec import BatchCodec, FrameBatch, ParsedBatch
from cosim.vehicles.transport import WRONG_TARGET, count_reasons, refusal_reasons

BAD_CONTENT = "bad_content"  # a well-formed frame that is no beacon / no centres
#: links whose frames the controllers receive (keys of `ControllerBank.rejected`)
LINKS = ("controller", "radio", "ground")


def count_not_accepted(
    counter: Counter[str],
    batch: FrameBatch,
    parsed: ParsedBatch,
    accepted: np.ndarray,
    codec: BatchCodec,
) -> None:
    """Count the frames not accepted: bad frames by framing reason, valid ones (from
    another system or component) as `wrong_target`."""
    if accepted.all():
        return
    reasons = refusal_reasons(batch, parsed.valid, codec)
    reasons = np.where(parsed.valid & ~accepted, WRONG_TARGET, reasons)
    count_reasons(counter, reasons)


def count_unexpected(counter: Counter[str], batch: FrameBatch) -> None:
    """Count frames of a message the link does not carry, each by its refusal reason."""
    no = np.zeros(len(batch), dtype=bool)
    count_reasons(counter, refusal_reasons(batch, no, None))
