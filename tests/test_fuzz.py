"""Fuzzed receivers (issue 11, part 4): the batched parser against pymavlink on arbitrary and
damaged bytes, and a co-simulated paper run with `fuzz_fraction` of every receiver's frames
damaged on the way in.

Parser: never raises on arbitrary bytes, and accepts exactly the frames pymavlink's
`parse_buffer` (robust parsing) decodes as one whole MAVLink 2 frame of the codec's message
(signed frames: after our `Verifier`, exactly those pymavlink accepts with the key). Runs:
every injected frame is refused and counted by receiver and reason, the swarm still covers
≥ 95 % of the MSDs at 25 s, and `fuzz_fraction = 0` changes nothing.
"""

from __future__ import annotations

import hashlib
import json
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mav
from pymavlink.generator.mavcrc import x25crc

from cosim import scenarios
from cosim.mavlink import wire
from cosim.mavlink.checks import (
    BAD_CRC,
    BAD_FLAGS,
    BAD_LENGTH,
    BAD_MAGIC,
    FRAMING_REASONS,
    TRUNCATED,
    UNKNOWN_MSGID,
    WRONG_TARGET,
    refusal_reasons,
)
from cosim.mavlink.codec import BatchCodec, FrameBatch, frame_msgids, split_by_msgid
from cosim.mavlink.damage import FUZZ_KINDS, Fuzzer
from cosim.mavlink.px4modes import SETPOINT_TYPE_MASK
from cosim.mavlink.signing import Signer, Verifier, unsigned
from cosim.mavlink.wire import CRC_LEN, HEADER_LEN, MAGIC_V2
from cosim.observe.output import write_summary
from cosim.sim.engine import RECEIVERS, CoSimulation
from cosim.vehicles.endpoint import MAX_REFUSAL_EVENTS

#: the messages the simulator's receivers parse (`cosim.mavlink.messages`)
PROJECT = [
    mav.MAVLink_set_position_target_local_ned_message,
    mav.MAVLink_local_position_ned_message,
    mav.MAVLink_heartbeat_message,
    mav.MAVLink_debug_float_array_message,
]
#: messages of the live edge (`cosim serve`) no batch codec takes: other ids on the wire
OTHERS = [
    mav.MAVLink_command_long_message,
    mav.MAVLink_command_ack_message,
    mav.MAVLink_attitude_message,
    mav.MAVLink_statustext_message,
]
CODECS = [BatchCodec(m) for m in PROJECT]
KEY = hashlib.sha256(b"fuzz key").digest()
T0_10US = 300_000_000_000  # a signing timestamp in 2024
T0_UNIX_S = 1_420_070_400 + T0_10US / 100_000
CODEC_EXAMPLES = settings(max_examples=150)


# ----------------------------------------------------------------------------- oracle


def pymavlink_accepts(frame: bytes, msg_class: type, key: bytes | None = None) -> bool:
    """Whether pymavlink decodes `frame` as exactly one whole MAVLink 2 `msg_class` frame.

    Robust parsing (bad bytes become BAD_DATA, no exception). Without `key` the frame must
    be unsigned (the batch codec takes no signed frames; pymavlink would accept them
    unverified); with `key` pymavlink verifies the signature itself.
    """
    rx = mav.MAVLink(None)
    rx.robust_parsing = True
    if key is not None:
        rx.signing.secret_key = key
        rx.signing.timestamp = T0_10US
    msgs = [m for m in (rx.parse_buffer(frame) or []) if m.get_type() != "BAD_DATA"]
    if len(msgs) != 1 or msgs[0].get_msgbuf() != frame or frame[:1] != bytes([MAGIC_V2]):
        return False
    signed = bool(msgs[0].get_header().incompat_flags & wire.IFLAG_SIGNED)
    return msgs[0].get_type() == msg_class.msgname and signed == (key is not None)


def ours_accepts(frames: list[bytes], codec: BatchCodec) -> list[bool]:
    """The batch parser's verdicts, on the whole batch and on each frame alone (the
    mixed-length and the one-length checks); both must agree."""
    batch = codec.parse(FrameBatch.from_frames(frames)).valid.tolist()
    alone = [bool(codec.parse(FrameBatch.from_frames([f])).valid[0]) for f in frames]
    assert batch == alone
    return batch


# ----------------------------------------------------------------------------- frames


def _with_crc(frame: bytearray) -> bytes:
    """`frame` (MAVLink 2, unsigned) with the checksum its len byte and msgid call for."""
    end = HEADER_LEN + frame[1]
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    crc = x25crc(bytes(frame[1:end]))
    crc.accumulate(bytes([mav.mavlink_map[msgid].crc_extra]))
    return bytes(frame[:end]) + struct.pack("<H", crc.crc)


def _float() -> st.SearchStrategy:
    return st.one_of(st.just(0.0), st.floats(-1e6, 1e6, width=32))


@st.composite
def messages(draw: st.DrawFn, classes: list[type]) -> mav.MAVLink_message:
    """A message of one of `classes` with arbitrary numeric fields (zeros likely, so that
    MAVLink 2 truncation cuts into the payload)."""
    cls = draw(st.sampled_from(classes))
    values = []
    for name in cls.fieldnames:
        ftype = cls.fieldtypes[cls.fieldnames.index(name)]
        length = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        if ftype == "char":
            values.append(draw(st.sampled_from([b"BEACON", b"CENTERS", b"", b"x" * length])))
        elif ftype in ("float", "double"):
            one = _float()
            values.append(
                draw(st.lists(one, min_size=length, max_size=length)) if length else draw(one)
            )
        else:
            bits = int(ftype.removeprefix("u").removeprefix("int").removesuffix("_t"))
            one = st.one_of(st.just(0), st.integers(0, 2 ** (bits - 1) - 1))
            values.append(
                draw(st.lists(one, min_size=length, max_size=length)) if length else draw(one)
            )
    return cls(*values)


@st.composite
def frames(draw: st.DrawFn, classes: list[type] = PROJECT + OTHERS) -> bytes:
    """One frame as pymavlink packs it: MAVLink 2 mostly, MAVLink 1 sometimes."""
    msg = draw(messages(classes))
    link = mav.MAVLink(
        None, srcSystem=draw(st.integers(0, 255)), srcComponent=draw(st.integers(0, 255))
    )
    link.seq = draw(st.integers(0, 255))
    v1 = msg.id < 256 and draw(st.integers(0, 4)) == 0  # MAVLink 1 has 8-bit message ids
    return msg.pack(link, force_mavlink1=v1)


@st.composite
def damaged(draw: st.DrawFn, frame: bytes) -> bytes:
    """`frame`, or `frame` with one defect: flipped bits, a byte set, cut short, junk before
    or after, another len byte, or (then re-checksummed, so only the framing is wrong) a
    longer or shorter payload, another message id, incompat or compat flags set."""
    kind = draw(st.sampled_from(
        ["none", "flip", "set", "cut", "append", "prepend", "len", "recrc-len", "recrc-msgid",
         "recrc-flags", "recrc-compat"]
    ))  # fmt: skip
    out = bytearray(frame)
    pos = st.integers(0, len(out) - 1)
    if kind == "flip":
        for p in draw(st.lists(pos, min_size=1, max_size=3)):
            out[p] ^= 1 << draw(st.integers(0, 7))
    elif kind == "set":
        out[draw(pos)] = draw(st.integers(0, 255))
    elif kind == "cut":
        del out[draw(pos) :]
    elif kind == "append":
        out += draw(st.binary(min_size=1, max_size=40))
    elif kind == "prepend":
        out[:0] = draw(st.binary(min_size=1, max_size=12))
    elif kind == "len":
        out[1] = draw(st.integers(0, 255))
    elif kind.startswith("recrc") and out[0] == MAGIC_V2:
        body = out[: HEADER_LEN + out[1]]
        if kind == "recrc-len":  # another payload length: cut, zero-extended or extended
            plen = draw(st.integers(0, 255))
            tail = draw(st.sampled_from([bytes(255), draw(st.binary(min_size=255, max_size=255))]))
            body = (body + tail)[: HEADER_LEN + plen]
            body[1] = plen
        elif kind == "recrc-msgid":
            msgid = draw(st.sampled_from([c.id for c in PROJECT + OTHERS]))
            body[7:10] = msgid.to_bytes(3, "little")
        elif kind == "recrc-flags":
            body[2] = draw(st.integers(1, 255))
        else:
            body[3] = draw(st.integers(1, 255))
        return _with_crc(body)
    return bytes(out)


@st.composite
def streams(draw: st.DrawFn) -> list[bytes]:
    """A few frames of the project's messages and others, some of them damaged."""
    return [draw(damaged(f)) for f in draw(st.lists(frames(), min_size=1, max_size=6))]


# ----------------------------------------------------------------------------- parser


@CODEC_EXAMPLES
@given(stream=streams())
def test_parser_accepts_what_pymavlink_accepts(stream: list[bytes]) -> None:
    """Every codec accepts exactly the frames pymavlink decodes as one whole MAVLink 2
    frame of its message, whatever the damage; the msgid split groups them by message."""
    for codec in CODECS:
        want = [pymavlink_accepts(f, codec.msg_class) for f in stream]
        assert ours_accepts(stream, codec) == want, codec.msg_class.msgname
    _assert_split_by_msgid(FrameBatch.from_frames(stream))


def _assert_split_by_msgid(batch: FrameBatch) -> None:
    """The msgid groups cover every frame once, each frame in its msgid's group; frames
    of one length may all go to the msgid their bytes 7–9 hold without a magic check (the
    one-type shortcut: the parser refuses the non-MAVLink 2 ones)."""
    ids = frame_msgids(batch)
    groups = split_by_msgid(batch)
    covered = [np.arange(len(batch)) if r is None else r for _, r in groups]
    assert sorted(np.concatenate([[], *covered]).tolist()) == list(range(len(batch)))
    for msgid, rows in groups:
        if rows is None:
            assert ((ids == msgid) | (ids == -1)).all()
        else:
            assert (ids[rows] == msgid).all()


@st.composite
def signed_streams(draw: st.DrawFn) -> list[bytes]:
    """Frames of the project's messages signed with KEY (some unsigned or under another
    key), some damaged after signing."""
    out = []
    for frame in draw(st.lists(frames(PROJECT), min_size=1, max_size=4)):
        if frame[0] == MAGIC_V2:
            key = draw(st.sampled_from([KEY, KEY, hashlib.sha256(b"other").digest(), None]))
            if key is not None:
                frame = Signer(key, clock=lambda: T0_UNIX_S).sign(frame)
        out.append(draw(damaged(frame)) if draw(st.booleans()) else frame)
    return out


@CODEC_EXAMPLES
@given(stream=signed_streams())
def test_signed_frames_verified_then_parsed_are_what_pymavlink_accepts(stream) -> None:
    """With a signing key: our `Verifier`, then the batch parser on the unsigned frame,
    accepts exactly what pymavlink accepts with that key."""
    for codec in CODECS:
        for frame in stream:
            ok = Verifier(KEY, clock=None).check(frame) is None
            ours = ok and bool(codec.parse(FrameBatch.from_frames([unsigned(frame)])).valid[0])
            assert ours == pymavlink_accepts(frame, codec.msg_class, KEY), frame.hex()


@st.composite
def arbitrary_batches(draw: st.DrawFn) -> FrameBatch:
    """Arbitrary bytes cut at arbitrary non-decreasing offsets (not necessarily spanning
    the buffer), sometimes starting with the MAVLink 2 magic."""
    buf = bytearray(draw(st.binary(max_size=600)))
    if buf and draw(st.booleans()):
        buf[0] = MAGIC_V2
    cuts = sorted(draw(st.lists(st.integers(0, len(buf)), min_size=1, max_size=12)))
    return FrameBatch(np.frombuffer(bytes(buf), dtype=np.uint8), np.array(cuts))


@CODEC_EXAMPLES
@given(batch=arbitrary_batches())
def test_parse_and_split_never_raise_on_arbitrary_bytes(batch: FrameBatch) -> None:
    """Arbitrary bytes: every codec parses them (nothing valid but what pymavlink takes),
    the msgid split covers every frame once, and the frame ids read the header."""
    frames_ = batch.frames()
    for codec in CODECS:
        parsed = codec.parse(batch)
        assert parsed.valid.shape == (len(batch),)
        assert parsed.valid.tolist() == [pymavlink_accepts(f, codec.msg_class) for f in frames_]
    _assert_split_by_msgid(batch)
    want = [
        int.from_bytes(f[7:10], "little") if len(f) >= HEADER_LEN and f[0] == MAGIC_V2 else -1
        for f in frames_
    ]
    assert frame_msgids(batch).tolist() == want


@CODEC_EXAMPLES
@given(data=st.data())
def test_wire_checks_never_raise_and_agree_with_pymavlink(data: st.DataObject) -> None:
    """The compiled checks on arbitrary rows (as the codec lays them out: one length, or
    zero-padded copies with their lengths), valid frames among them, give pymavlink's verdicts."""
    codec = data.draw(st.sampled_from(CODECS))
    good = [
        data.draw(damaged(data.draw(frames([codec.msg_class]))))
        for _ in range(data.draw(st.integers(0, 3)))
    ]
    junk = data.draw(st.lists(st.binary(max_size=codec.frame_size + 20), max_size=4))
    stream = good + junk
    # check_uniform: frames of one length w >= 12 (cut or zero-padded to it)
    width = data.draw(st.integers(HEADER_LEN + CRC_LEN, codec.frame_size))
    rows = np.zeros((len(stream), width), dtype=np.uint8)
    for r, f in enumerate(stream):
        rows[r, : min(len(f), width)] = np.frombuffer(f[:width], dtype=np.uint8)
    valid = wire.check_uniform(rows, codec.msg_id, codec.crc_extra, _table())
    want = [pymavlink_accepts(r.tobytes(), codec.msg_class) for r in rows]
    assert valid.tolist() == want
    # check_mixed: each frame's first bytes in a zero row of 12 + P or more, and its real
    # length; frames longer than a row are refused (the codec checks those in wider rows)
    size = data.draw(st.integers(codec.frame_size, HEADER_LEN + 255 + CRC_LEN))
    padded = np.zeros((len(stream), size), dtype=np.uint8)
    for r, f in enumerate(stream):
        head = f[:size]
        padded[r, : len(head)] = np.frombuffer(head, dtype=np.uint8)
    lengths = np.array([len(f) for f in stream], dtype=np.int64)
    valid = wire.check_mixed(padded, lengths, codec.msg_id, codec.crc_extra, _table())
    want = [len(f) <= size and pymavlink_accepts(f, codec.msg_class) for f in stream]
    assert valid.tolist() == want


def _table() -> np.ndarray:
    """The codec's CRC byte table (what the compiled checks take)."""
    from cosim.mavlink.codec import _BYTE_TABLE

    return _BYTE_TABLE


# ----------------------------------------------------------------------------- damage


def _packed(codec: BatchCodec, n: int = 12) -> FrameBatch:
    """n frames of `codec`'s message as the simulator's senders make them."""
    fields = {
        SETPOINT_ID: {"x": np.arange(n) + 1.0, "target_system": np.arange(n) + 1,
                      "target_component": 1, "coordinate_frame": 1,
                      "type_mask": SETPOINT_TYPE_MASK},
        mav.MAVLink_local_position_ned_message.id: {"x": np.arange(n) - 3.0, "vy": 1.5},
        mav.MAVLink_heartbeat_message.id: {"type": 2, "base_mode": 137, "mavlink_version": 3},
        mav.MAVLink_debug_float_array_message.id: {
            "name": b"BEACON", "array_id": np.arange(n), "data": np.ones((n, 58), np.float32)},
    }[codec.msg_id]  # fmt: skip
    return codec.pack(fields, sysid=np.arange(n) % 254 + 1, compid=191)


SETPOINT_ID = mav.MAVLink_set_position_target_local_ned_message.id


@pytest.mark.parametrize("codec", CODECS, ids=lambda c: c.msg_class.msgname)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_each_kind_of_damage_is_refused_for_its_own_reason(codec: BatchCodec, seed: int) -> None:
    """Cut, bad-CRC and bad-length copies fail the parser for exactly that reason; wrong-target
    copies still parse, with one target or sender id changed (never to 0) and nothing
    else; random bytes do not parse. Every copy is counted by kind."""
    batch = _packed(codec)
    n = len(batch)
    fuzzer = Fuzzer(0.5, np.random.default_rng(seed))
    for kind, name in enumerate(FUZZ_KINDS):
        bad = fuzzer.damage_as(batch, np.arange(n), np.full(n, kind))
        parsed = codec.parse(bad)
        reasons = refusal_reasons(bad, parsed.valid, codec)
        assert ((reasons == "") == parsed.valid).all()
        if name == "random":
            assert not parsed.valid.any()
        elif name == WRONG_TARGET:
            assert parsed.valid.all()
            _assert_one_id_changed(batch, bad, codec)
        else:
            assert (reasons == name).all(), name
    assert fuzzer.injected == {name: n for name in FUZZ_KINDS}


def _assert_one_id_changed(batch: FrameBatch, bad: FrameBatch, codec: BatchCodec) -> None:
    """Frame by frame: exactly one of target system/component (or, without them, sender
    system/component) differs, and is not 0; every other field and id is the same."""
    before, after = codec.parse(batch), codec.parse(bad)
    ids = ["target_system", "target_component"] if "target_system" in codec.field_names else []
    old = np.stack([before.fields[k] for k in ids] or [before.sysid, before.compid], axis=1)
    new = np.stack([after.fields[k] for k in ids] or [after.sysid, after.compid], axis=1)
    assert ((old != new).sum(axis=1) == 1).all() and (new != 0).all()
    for name in codec.field_names:
        if name not in ids:
            assert np.array_equal(before.fields[name], after.fields[name], equal_nan=False), name
    if ids:
        assert np.array_equal(before.sysid, after.sysid)


@CODEC_EXAMPLES
@given(batch=arbitrary_batches())
def test_refusal_reasons_name_exactly_the_refused_frames(batch: FrameBatch) -> None:
    """On arbitrary bytes: a reason for every frame the parser refuses, none for the rest;
    a frame of a message the receiver does not take is never called a bad checksum."""
    for codec in CODECS:
        valid = codec.parse(batch).valid
        reasons = refusal_reasons(batch, valid, codec)
        assert ((reasons == "") == valid).all()
        assert set(reasons.tolist()) <= {"", *FRAMING_REASONS}
    unknown = refusal_reasons(batch, np.zeros(len(batch), dtype=bool), None)
    assert "" not in unknown.tolist() and BAD_CRC not in unknown.tolist()


# ----------------------------------------------------------------------------- fuzzed runs

FRACTION = 0.1
DETERMINISTIC = (TRUNCATED, BAD_CRC, BAD_LENGTH, WRONG_TARGET)  # injected kind = reason


def _run(*overrides: str, seed: int = 0, taps: list | None = None):
    params = scenarios.load("paper", list(overrides)).params
    return CoSimulation(params, seed, taps=taps).run()


@pytest.fixture(scope="module")
def fuzzed():
    """The paper run (seed 0, 25 s) with 10 % of every receiver's frames damaged."""
    return _run(f"fuzz_fraction={FRACTION}")


def test_fuzzed_paper_run_still_converges(fuzzed) -> None:
    last = fuzzed.samples[-1]
    assert last.t_s == 25.0
    assert last.coverage >= 0.95
    assert last.components == 1 and last.alive_maps == 80


def test_every_receiver_refuses_and_counts_every_damaged_frame(fuzzed) -> None:
    """Per receiver: every kind injected, every reason counted, all injected frames and
    nothing else refused (nothing is refused in a clean paper run), each deterministic
    kind exactly as often as injected (random bytes may also be cut or long: ≥)."""
    rejected, injected = fuzzed.stats["rejected"], fuzzed.stats["fuzz_injected"]
    assert set(rejected) == set(injected) == set(RECEIVERS)
    for r in RECEIVERS:
        assert set(injected[r]) == set(FUZZ_KINDS) and min(injected[r].values()) > 0, r
        # random bytes mostly lack the magic; the rare one that starts with 0xFD fails on
        # its flags or message id (or is cut or long: counted with those)
        required, rare = {BAD_MAGIC, *DETERMINISTIC}, {BAD_FLAGS, UNKNOWN_MSGID}
        assert required <= set(rejected[r]) <= required | rare, (r, rejected[r])
        from_random = rejected[r][BAD_MAGIC] + sum(rejected[r].get(x, 0) for x in rare)
        assert from_random <= injected[r]["random"], r
        assert min(rejected[r].values()) > 0, r
        assert sum(rejected[r].values()) == sum(injected[r].values()), r
        for reason in (BAD_CRC, WRONG_TARGET):
            assert rejected[r][reason] == injected[r][reason], (r, reason)
        for reason in (TRUNCATED, BAD_LENGTH):
            assert rejected[r][reason] >= injected[r][reason], (r, reason)
        assert 0 < rejected[r][BAD_MAGIC] <= injected[r]["random"], r


def _sent_into(stats: dict) -> dict[str, int]:
    """Frames sent towards the vehicles (setpoints, companion heartbeats) and towards the
    controllers (telemetry, vehicle heartbeats): the vehicle links carry both."""
    c = stats["vehicle"]
    to_controllers = c["telemetry_frames"] + c["heartbeat_frames"]
    return {"vehicle": stats["mavlink_frames"]["vehicle"] - to_controllers,
            "controller": to_controllers}  # fmt: skip


def test_the_damaged_fraction_is_fuzz_fraction(fuzzed) -> None:
    """Each frame into the vehicles and the controllers' vehicle links is damaged with
    probability 0.1: the counts are within 5 σ of Binomial(frames, 0.1)."""
    for r, n in _sent_into(fuzzed.stats).items():
        got = sum(fuzzed.stats["fuzz_injected"][r].values())
        assert abs(got - FRACTION * n) < 5 * np.sqrt(n * FRACTION * (1 - FRACTION)), (r, got, n)


def test_vehicle_refusals_reach_the_setpoint_counters_and_events(fuzzed) -> None:
    """Every frame sent to a vehicle is applied (setpoint), counted (heartbeat) or
    refused; refused setpoints and frames are counted, and logged as a bounded number of
    events."""
    c = fuzzed.stats["vehicle"]
    assert c["setpoints_refused"] > 0 and c["companion_heartbeats_refused"] > 0
    accepted = c["setpoints_accepted"] + c["companion_heartbeats"]
    refused = sum(fuzzed.stats["rejected"]["vehicle"].values())
    assert accepted + refused == _sent_into(fuzzed.stats)["vehicle"]
    assert refused == c["setpoints_refused"] + c["companion_heartbeats_refused"]
    refusals = [e for e in fuzzed.events if e["kind"] == "refused"]
    per_reason = {e["reason"]: 0 for e in refusals}
    for e in refusals:
        per_reason[e["reason"]] += 1
    assert 0 < max(per_reason.values()) <= MAX_REFUSAL_EVENTS


def test_rejected_counts_land_in_summary_json(fuzzed, tmp_path) -> None:
    from cosim.app.runner import make_summary  # the app floor: only this test needs it

    scenario = scenarios.load("paper", [f"fuzz_fraction={FRACTION}"])
    summary = make_summary(scenario, 0, "cosim", fuzzed, fuzzed.wall_s)
    write_summary(tmp_path / "summary.json", summary)
    stats = json.loads((tmp_path / "summary.json").read_text())["stats"]
    assert stats["rejected"] == fuzzed.stats["rejected"]
    assert stats["fuzz_injected"] == fuzzed.stats["fuzz_injected"]


def test_fuzz_fraction_zero_is_the_run_without_the_key() -> None:
    """fuzz_fraction = 0 draws nothing and changes nothing: the same samples, frames,
    counters and events; nothing refused, nothing injected."""
    seen: dict[str, list] = {"without": [], "zero": []}
    runs = {}
    for name, extra in (("without", ()), ("zero", ("fuzz_fraction=0",))):
        log = seen[name]
        tap = lambda t, link, batch, _owner, log=log: log.append((t, link, batch.frames()))  # noqa: E731
        runs[name] = _run("duration_s=3", *extra, taps=[tap])
    a, b = runs["without"], runs["zero"]
    assert a.samples == b.samples and len(a.samples) == 31
    assert seen["without"] == seen["zero"]
    assert a.stats == b.stats and a.events == b.events
    assert a.stats["rejected"] == {r: {} for r in RECEIVERS}
    assert "fuzz_injected" not in a.stats


def test_same_seed_same_damage() -> None:
    """Damage comes from the run's seed: two fuzzed runs of one seed are the same run,
    another seed damages other frames."""
    a, b = (_run("duration_s=2", "fuzz_fraction=0.2") for _ in range(2))
    c = _run("duration_s=2", "fuzz_fraction=0.2", seed=1)
    assert a.samples == b.samples and a.stats == b.stats
    assert a.stats["fuzz_injected"] != c.stats["fuzz_injected"]


def test_the_tlog_records_frames_as_sent() -> None:
    """Damage happens on the way into the receivers: what the taps (the tlog) see on the
    vehicle links are the intact frames that were sent."""
    seen: list[bytes] = []
    _run("duration_s=1", "fuzz_fraction=0.5", taps=[lambda _t, _l, b, _o: seen.extend(b.frames())])
    batch = FrameBatch.from_frames(seen)
    valid = np.zeros(len(batch), dtype=bool)
    for msgid, rows in split_by_msgid(batch):
        codec = {c.msg_id: c for c in CODECS}.get(msgid)
        assert codec is not None, f"a frame of message {msgid} on a vehicle link"
        valid[rows if rows is not None else slice(None)] = codec.parse(
            batch if rows is None else batch.select(rows)
        ).valid
    assert len(seen) > 10_000 and valid.all()
