"""Benchmark: µs per 80-frame batch, BatchCodec versus pymavlink frame by frame.

Run as ``.venv/bin/python benchmarks/bench_codec.py``. Prints one line per message and
operation; the simulator's budget is ~2500 ticks x 4 batch operations <= ~0.3 s.
"""

from __future__ import annotations

import argparse
import timeit
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink.codec import BatchCodec, FrameBatch

N_FRAMES = 80
TICKS = 2500  # 25 s at 100 Hz


def _setpoint_fields(rng: np.random.Generator, n: int) -> dict[str, np.ndarray | int]:
    """Typical position setpoints: random floats, MAVSDK position type_mask, LOCAL_NED frame."""
    fields: dict[str, np.ndarray | int] = {
        k: rng.normal(0.0, 50.0, n) for k in ("x", "y", "z", "vx", "vy", "vz")
    }
    fields.update(
        time_boot_ms=np.arange(n, dtype=np.int64) * 10,
        afx=0, afy=0, afz=0, yaw=rng.normal(0.0, 1.0, n), yaw_rate=0,
        type_mask=0x9F8, target_system=np.arange(1, n + 1), target_component=1,
        coordinate_frame=mav.MAV_FRAME_LOCAL_NED,
    )  # fmt: skip
    return fields


def _telemetry_fields(rng: np.random.Generator, n: int) -> dict[str, np.ndarray | int]:
    """Typical LOCAL_POSITION_NED telemetry: random position and velocity."""
    fields: dict[str, np.ndarray | int] = {
        k: rng.normal(0.0, 50.0, n) for k in ("x", "y", "z", "vx", "vy", "vz")
    }
    fields["time_boot_ms"] = np.arange(n, dtype=np.int64) * 10
    return fields


def _messages(
    msg_class: type[mav.MAVLink_message], fields: dict[str, np.ndarray | int], n: int
) -> list[mav.MAVLink_message]:
    """The same n messages as pymavlink objects."""
    cols = {k: np.broadcast_to(np.asarray(v), (n,)).tolist() for k, v in fields.items()}
    return [
        msg_class(**{k: cols.get(k, [0] * n)[i] for k in msg_class.fieldnames}) for i in range(n)
    ]


def _per_batch_us(fn: Callable[[], object], number: int) -> float:
    """Best-of-5 wall time of one call, in µs."""
    return min(timeit.repeat(fn, number=number, repeat=5)) / number * 1e6


def _bench(msg_class: type[mav.MAVLink_message], fields: dict[str, np.ndarray | int]) -> float:
    """Print pack/parse µs per batch for BatchCodec and pymavlink (checked equal); ours summed."""
    n = N_FRAMES
    codec = BatchCodec(msg_class)
    sysid, seq = np.arange(1, n + 1), np.arange(n) * 3
    links = [mav.MAVLink(None, srcSystem=int(s), srcComponent=1) for s in sysid]
    for link, q in zip(links, seq, strict=True):
        link.seq = int(q)
    msgs = _messages(msg_class, fields, n)

    def ours_pack() -> FrameBatch:
        return codec.pack(fields, sysid=sysid, compid=1, seq=seq)

    def ref_pack() -> list[bytes]:
        return [m.pack(link) for m, link in zip(msgs, links, strict=True)]

    batch = ours_pack()
    frames = ref_pack()
    assert batch.frames() == frames, "BatchCodec and pymavlink disagree"
    parser = mav.MAVLink(None)

    def ref_parse() -> list[mav.MAVLink_message]:
        return [parser.parse_buffer(f)[0] for f in frames]

    assert codec.parse(batch).valid.all()
    rows = [
        ("pack", _per_batch_us(ours_pack, 2000), _per_batch_us(ref_pack, 50)),
        ("parse", _per_batch_us(lambda: codec.parse(batch), 2000), _per_batch_us(ref_parse, 50)),
    ]
    for op, ours, ref in rows:
        print(
            f"{msg_class.msgname:30s} {op:5s}  BatchCodec {ours:7.1f} µs   "
            f"pymavlink {ref:8.1f} µs   x{ref / ours:5.1f}"
        )
    return sum(ours for _, ours, _ in rows)


def main() -> None:
    """Run the benchmark for the two hot message types."""
    argparse.ArgumentParser(description=__doc__).parse_args()
    rng = np.random.default_rng(0)
    print(f"µs per batch of {N_FRAMES} frames (best of 5)")
    per_tick = _bench(
        mav.MAVLink_set_position_target_local_ned_message, _setpoint_fields(rng, N_FRAMES)
    )
    per_tick += _bench(mav.MAVLink_local_position_ned_message, _telemetry_fields(rng, N_FRAMES))
    print(
        f"4 batch operations per tick: {per_tick:.1f} µs -> {TICKS} ticks: "
        f"{per_tick * TICKS * 1e-6:.2f} s (budget ~0.3 s)"
    )


if __name__ == "__main__":
    main()
