"""BatchCodec against pymavlink (the oracle): byte-identical packing, equal parsing, robustness.

Its compiled passes are also held to the GF(2) table method (`reference.codec.TableCodec`),
frame for frame: bytes, validity, rows and field values.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np
import pytest
from fastcrc import crc16
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mav

from cosim.mavlink.codec import BatchCodec, FrameBatch, ParsedBatch, frame_msgids, uniform_width
from cosim.mavlink.wire import CRC_LEN, HEADER_LEN
from tests.reference.codec import TableCodec, TableParse, crc16_mcrf4xx

SETPOINT = mav.MAVLink_set_position_target_local_ned_message
LOCAL_POS = mav.MAVLink_local_position_ned_message
HEARTBEAT = mav.MAVLink_heartbeat_message
DEBUG_ARRAY = mav.MAVLink_debug_float_array_message
MESSAGES = [SETPOINT, LOCAL_POS, HEARTBEAT, DEBUG_ARRAY]
CODECS = {m: BatchCodec(m) for m in MESSAGES}
TABLE_CODECS = {m: TableCodec(m) for m in MESSAGES}

INT_RANGES = {
    "uint8_t": (0, 2**8 - 1), "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1), "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1), "int64_t": (-(2**63), 2**63 - 1),
}  # fmt: skip
NUMPY_TYPES = {
    "uint8_t": np.uint8, "int8_t": np.int8, "uint16_t": np.uint16, "int16_t": np.int16,
    "uint32_t": np.uint32, "int32_t": np.int32, "uint64_t": np.uint64, "int64_t": np.int64,
    "float": np.float64, "double": np.float64,
}  # fmt: skip
RELAXED = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])


# ----------------------------------------------------------------------------- strategies


def _type_of(msg_class: type, name: str) -> tuple[str, int]:
    """(MAVLink type, array length or 0) of a field.

    pymavlink quirk: `fieldtypes` follows `fieldnames` (declaration order) but
    `array_lengths` follows `ordered_fieldnames` (wire order).
    """
    ftype = msg_class.fieldtypes[msg_class.fieldnames.index(name)]
    return ftype, msg_class.array_lengths[msg_class.ordered_fieldnames.index(name)]


def _scalar(ftype: str) -> st.SearchStrategy:
    """One value of a MAVLink scalar type, biased towards zero (truncation edge cases)."""
    if ftype in ("float", "double"):
        values = st.floats(width=32 if ftype == "float" else 64)  # NaN, inf and -0.0 included
        return st.one_of(st.just(0.0), values)
    lo, hi = INT_RANGES[ftype]
    return st.one_of(st.just(0), st.just(hi), st.integers(lo, hi))


def _field_value(msg_class: type, name: str) -> st.SearchStrategy:
    """One frame's value of field `name` (lists for arrays, bytes for char arrays)."""
    ftype, length = _type_of(msg_class, name)
    if ftype == "char":
        names = st.sampled_from([b"BEACON", b"", b"0123456789", b"A\x00B"])
        return st.one_of(names, st.binary(max_size=length))
    if length == 0:
        return _scalar(ftype)
    # a non-zero prefix then zeros, so that MAVLink 2 truncation cuts into the array
    return st.integers(0, length).flatmap(
        lambda k: st.lists(_scalar(ftype), min_size=k, max_size=k).map(
            lambda v: v + [0.0 if ftype in ("float", "double") else 0] * (length - k)
        )
    )


@dataclass
class Case:
    """n frames of one message type: per-field values, which are passed as scalars, ids."""

    msg_class: type
    values: dict[str, list]  # field -> n per-frame values
    scalar: dict[str, bool]  # pass values[field][0] as one broadcast Python scalar
    sysid: list[int]
    compid: list[int]
    seq: list[int]  # before wrapping mod 256

    @property
    def n(self) -> int:
        """Number of frames."""
        return len(self.sysid)


@st.composite
def cases(draw: st.DrawFn, msg_class: type, max_frames: int = 12) -> Case:
    """A batch of frames with hypothesis-chosen field values and header ids."""
    n = draw(st.integers(1, max_frames))
    values, scalar = {}, {}
    for name in msg_class.fieldnames:
        as_scalar = draw(st.booleans())
        strategy = _field_value(msg_class, name)
        if as_scalar:
            values[name] = [draw(strategy)] * n
        else:
            values[name] = draw(st.lists(strategy, min_size=n, max_size=n))
        scalar[name] = as_scalar
    ids = st.lists(st.integers(0, 255), min_size=n, max_size=n)
    seq = draw(st.lists(st.integers(0, 2000), min_size=n, max_size=n))
    return Case(msg_class, values, scalar, draw(ids), draw(ids), seq)


# ----------------------------------------------------------------------------- helpers


def _float_bits(values: list[float]) -> np.ndarray:
    """float32 bit patterns of Python floats, converted exactly as pymavlink's struct does."""
    return np.frombuffer(struct.pack(f"<{len(values)}f", *values), dtype="<u4")


def _codec_fields(case: Case) -> dict[str, object]:
    """The case's fields as BatchCodec input: numpy arrays, or Python scalars when broadcast."""
    fields: dict[str, object] = {}
    for name in case.msg_class.fieldnames:
        ftype, length = _type_of(case.msg_class, name)
        vals = case.values[name]
        if case.scalar[name]:
            array = length and ftype != "char"
            fields[name] = np.asarray(vals[0], dtype=NUMPY_TYPES[ftype]) if array else vals[0]
        elif ftype == "char":
            fields[name] = np.array(vals, dtype=f"S{length}")
        else:
            fields[name] = np.array(vals, dtype=NUMPY_TYPES[ftype])
    return fields


def _pymavlink_frames(case: Case) -> list[bytes]:
    """The oracle: each frame packed by pymavlink with a link carrying the frame's ids."""
    frames = []
    for i in range(case.n):
        link = mav.MAVLink(None, srcSystem=case.sysid[i], srcComponent=case.compid[i])
        link.seq = case.seq[i] % 256
        msg = case.msg_class(**{k: v[i] for k, v in case.values.items()})
        frames.append(msg.pack(link))
    return frames


def _pack(case: Case) -> FrameBatch:
    """The case packed by BatchCodec; compid/seq as scalars when all frames share them.

    sysid always goes as an array: it is what says how many frames there are when every
    other value is shared (scalar ids are covered by their own tests).
    """

    def ids(v: list[int]) -> np.ndarray | int:
        return v[0] if len(set(v)) == 1 else np.array(v)

    with np.errstate(invalid="ignore"):  # casting a signalling NaN to float32 warns
        return CODECS[case.msg_class].pack(
            _codec_fields(case),
            sysid=np.array(case.sysid),
            compid=ids(case.compid),
            seq=ids(case.seq),
        )


def _assert_value_equal(ftype: str, got: object, want: object) -> None:
    """Equal as float32 (NaN equals NaN), as integers, or as NUL-stripped bytes."""
    if ftype == "char":
        assert bytes(got) == bytes(want).rstrip(b"\0")
    elif ftype == "float":
        got_l = np.atleast_1d(np.asarray(got, dtype=np.float32)).tolist()
        want_l = np.atleast_1d(np.asarray(want, dtype=np.float64)).astype(np.float32).tolist()
        assert len(got_l) == len(want_l)
        for g, w in zip(got_l, want_l, strict=True):
            assert (math.isnan(g) and math.isnan(w)) or g == w, (got, want)
    else:
        assert np.array_equal(np.asarray(got).astype(object), np.asarray(want).astype(object))


def _assert_parsed_equal(case: Case, parsed_fields: dict[str, np.ndarray], i: int) -> None:
    """Frame i of a ParsedBatch carries the case's values."""
    for j, name in enumerate(case.msg_class.fieldnames):
        _assert_value_equal(
            case.msg_class.fieldtypes[j], parsed_fields[name][i], case.values[name][i]
        )


# ----------------------------------------------------------------------------- packing


@pytest.mark.parametrize("msg_class", MESSAGES, ids=lambda m: m.msgname)
@RELAXED
@given(data=st.data())
def test_pack_is_byte_identical_to_pymavlink(msg_class: type, data: st.DataObject) -> None:
    """Every frame equals pymavlink's, truncation and all (zeros, NaN, inf, -0.0, ids)."""
    case = data.draw(cases(msg_class))
    batch = _pack(case)
    assert batch.frames() == _pymavlink_frames(case)
    assert batch.offsets.dtype == np.int64 and batch.buf.dtype == np.uint8


@pytest.mark.parametrize("msg_class", MESSAGES, ids=lambda m: m.msgname)
def test_all_zero_payload_keeps_one_byte(msg_class: type) -> None:
    """An all-zero payload is cut to a single byte, as pymavlink does."""
    batch = CODECS[msg_class].pack({}, sysid=np.array([1, 2]), compid=0, seq=5)
    link = mav.MAVLink(None, srcSystem=1, srcComponent=0)
    link.seq = 5
    zero = msg_class(**{k: _zero_of(msg_class, k) for k in msg_class.fieldnames}).pack(link)
    assert batch.frame(0) == zero
    assert len(zero) == 10 + 1 + 2
    assert CODECS[msg_class].parse(batch).valid.all()


def _zero_of(msg_class: type, name: str) -> object:
    """pymavlink's zero value for a field."""
    ftype, length = _type_of(msg_class, name)
    if ftype == "char":
        return b""
    return [0] * length if length else 0


def test_debug_float_array_extension_field_is_on_the_wire() -> None:
    """DEBUG_FLOAT_ARRAY.data is a MAVLink 2 extension: packed after the base fields."""
    data = np.zeros((3, 58), dtype=np.float32)
    data[1, :5] = [1, 2, 3, 4, 5]
    data[2, 57] = -1.5
    batch = CODECS[DEBUG_ARRAY].pack(
        {"time_usec": 7, "array_id": np.array([0, 65535, 1]), "name": b"BEACON", "data": data},
        sysid=42,
        seq=np.array([254, 255, 256]),
    )
    expected = []
    for i, array_id in enumerate([0, 65535, 1]):
        link = mav.MAVLink(None, srcSystem=42, srcComponent=1)
        link.seq = (254 + i) % 256
        expected.append(DEBUG_ARRAY(7, b"BEACON", array_id, data[i].tolist()).pack(link))
    assert batch.frames() == expected
    assert [len(f) for f in expected] == [12 + 16, 12 + 40, 12 + 252]  # truncation at work
    parsed = CODECS[DEBUG_ARRAY].parse(batch)
    assert parsed.valid.all()
    assert parsed.fields["data"].shape == (3, 58) and parsed.fields["data"].dtype == np.float32
    assert np.array_equal(parsed.fields["data"], data)
    assert parsed.fields["name"].tolist() == [b"BEACON"] * 3
    assert parsed.seq.tolist() == [254, 255, 0]


def test_pack_broadcasts_and_wraps_ids() -> None:
    """Scalars broadcast over the batch; seq/sysid/compid arrays wrap mod 256."""
    codec = CODECS[LOCAL_POS]
    batch = codec.pack({"x": np.arange(4.0), "vz": 1.0}, sysid=7, compid=np.array([1, 2, 3, 4]))
    parsed = codec.parse(batch)
    assert len(batch) == 4 and parsed.valid.all()
    assert parsed.sysid.tolist() == [7] * 4 and parsed.compid.tolist() == [1, 2, 3, 4]
    wrapped = codec.pack({}, sysid=1, seq=np.array([255, 256, 257, -1]))
    assert codec.parse(wrapped).seq.tolist() == [255, 0, 1, 255]
    assert codec.parse(codec.pack({}, sysid=1, seq=300)).seq.tolist() == [44]
    assert len(codec.pack({"x": 1.0}, sysid=1)) == 1


def test_pack_rejects_unknown_fields() -> None:
    """A misspelt field name is an error, not a silently dropped value."""
    with pytest.raises(KeyError):
        CODECS[LOCAL_POS].pack({"xx": np.zeros(3)}, sysid=1)
    with pytest.raises(KeyError):
        CODECS[LOCAL_POS].pack({"_crc": 1}, sysid=np.ones(3, dtype=int))


def test_parsed_dtypes_follow_mavlink_types() -> None:
    """float -> float32, uint32_t -> uint32, char[10] -> bytes, ids -> uint8."""
    codec = CODECS[SETPOINT]
    parsed = codec.parse(codec.pack({"x": 1.0, "coordinate_frame": 1}, sysid=np.array([1, 2])))
    dtypes = {k: v.dtype for k, v in parsed.fields.items()}
    assert dtypes["x"] == np.float32 and dtypes["time_boot_ms"] == np.uint32
    assert dtypes["type_mask"] == np.uint16 and dtypes["coordinate_frame"] == np.uint8
    assert parsed.valid.dtype == bool and parsed.seq.dtype == np.uint8
    names = CODECS[DEBUG_ARRAY].parse(CODECS[DEBUG_ARRAY].pack({}, sysid=1)).fields["name"]
    assert names.dtype == "S10"
    assert list(parsed.fields) == list(SETPOINT.ordered_fieldnames)


# ----------------------------------------------------------------------------- parsing


@pytest.mark.parametrize("msg_class", MESSAGES, ids=lambda m: m.msgname)
@RELAXED
@given(data=st.data())
def test_parse_pymavlink_frames(msg_class: type, data: st.DataObject) -> None:
    """Frames packed by pymavlink parse to the packed values, ids and valid=True."""
    case = data.draw(cases(msg_class))
    frames = _pymavlink_frames(case)
    parsed = CODECS[msg_class].parse(FrameBatch.from_frames(frames))
    assert parsed.valid.all()
    assert parsed.seq.tolist() == [q % 256 for q in case.seq]
    assert parsed.sysid.tolist() == case.sysid and parsed.compid.tolist() == case.compid
    for i in range(case.n):
        _assert_parsed_equal(case, parsed.fields, i)


@pytest.mark.parametrize("msg_class", MESSAGES, ids=lambda m: m.msgname)
@RELAXED
@given(data=st.data())
def test_codec_frames_parse_with_pymavlink(msg_class: type, data: st.DataObject) -> None:
    """Frames packed by BatchCodec parse with an independent pymavlink parser to the values."""
    case = data.draw(cases(msg_class))
    batch = _pack(case)
    parser = mav.MAVLink(None)
    for i, frame in enumerate(batch.frames()):
        msgs = parser.parse_buffer(frame)
        assert msgs is not None and len(msgs) == 1
        msg = msgs[0]
        assert msg.get_type() == msg_class.msgname
        header = msg.get_header()
        assert (header.seq, header.srcSystem, header.srcComponent) == (
            case.seq[i] % 256,
            case.sysid[i],
            case.compid[i],
        )
        for j, name in enumerate(msg_class.fieldnames):
            got = getattr(msg, f"_{name}_raw", getattr(msg, name))  # char arrays: raw bytes
            _assert_value_equal(msg_class.fieldtypes[j], got, case.values[name][i])


@pytest.mark.parametrize("msg_class", MESSAGES, ids=lambda m: m.msgname)
@RELAXED
@given(data=st.data())
def test_round_trip_is_bit_exact(msg_class: type, data: st.DataObject) -> None:
    """pack -> parse returns the same float32 bit patterns (NaN payloads too) and integers."""
    case = data.draw(cases(msg_class))
    parsed = CODECS[msg_class].parse(_pack(case))
    assert parsed.valid.all()
    for j, name in enumerate(msg_class.fieldnames):
        ftype = msg_class.fieldtypes[j]
        got = np.ascontiguousarray(parsed.fields[name])
        if ftype == "float":
            flat = [v for row in case.values[name] for v in np.atleast_1d(row).tolist()]
            assert np.array_equal(got.view("<u4").reshape(-1), _float_bits(flat))
        else:
            for i in range(case.n):
                _assert_value_equal(ftype, got[i], case.values[name][i])


def test_parse_empty_batch() -> None:
    """No frames: empty arrays, no error."""
    parsed = CODECS[SETPOINT].parse(FrameBatch.from_frames([]))
    assert len(parsed.valid) == 0 and len(parsed.fields["x"]) == 0


# ----------------------------------------------------------------------------- robustness


@st.composite
def packed_batches(draw: st.DrawFn) -> tuple[type, FrameBatch]:
    """A valid batch of one of the test messages (lengths may differ frame to frame)."""
    msg_class = draw(st.sampled_from(MESSAGES))
    return msg_class, _pack(draw(cases(msg_class, max_frames=8)))


@RELAXED
@given(packed=packed_batches(), data=st.data())
def test_single_bit_flip_invalidates_only_that_frame(
    packed: tuple[type, FrameBatch], data: st.DataObject
) -> None:
    """Any one flipped bit (header, payload or CRC) makes exactly that frame invalid."""
    msg_class, batch = packed
    i = data.draw(st.integers(0, len(batch) - 1))
    start, end = int(batch.offsets[i]), int(batch.offsets[i + 1])
    pos = data.draw(st.integers(start, end - 1))
    buf = batch.buf.copy()
    buf[pos] ^= 1 << data.draw(st.integers(0, 7))
    parsed = CODECS[msg_class].parse(FrameBatch(buf, batch.offsets))
    expected = np.ones(len(batch), dtype=bool)
    expected[i] = False
    assert parsed.valid.tolist() == expected.tolist()


def _with_crc(frame: bytearray, crc_extra: int) -> bytes:
    """`frame` with its checksum recomputed (so only the header change can be caught)."""
    crc = crc16_mcrf4xx(bytes(frame[1:-2]) + bytes([crc_extra]))
    frame[-2:] = crc.to_bytes(2, "little")
    return bytes(frame)


def test_wrong_msgid_is_invalid_even_with_a_matching_crc() -> None:
    """A frame of another message id is invalid, however its checksum was computed."""
    codec = CODECS[LOCAL_POS]
    good = codec.pack({"x": np.arange(1.0, 4.0), "vz": 2.0}, sysid=1).frames()
    frame = bytearray(good[1])
    frame[7:10] = (LOCAL_POS.id + 1).to_bytes(3, "little")
    forged = _with_crc(frame, LOCAL_POS.crc_extra)
    parsed = codec.parse(FrameBatch.from_frames([good[0], forged, good[2]]))
    assert parsed.valid.tolist() == [True, False, True]
    other = CODECS[SETPOINT].pack({"coordinate_frame": 1}, sysid=np.array([1, 2]))
    assert not codec.parse(other).valid.any()
    assert not CODECS[SETPOINT].parse(FrameBatch.from_frames(good)).valid.any()


@pytest.mark.parametrize(("column", "value"), [(0, 0xFE), (2, 1), (2, 0x80)])
def test_bad_magic_or_incompat_flags_are_invalid(column: int, value: int) -> None:
    """Wrong magic (MAVLink 1) or incompat flags (signing) are invalid despite a good CRC."""
    codec = CODECS[SETPOINT]
    frames = codec.pack({"x": 1.0, "coordinate_frame": 1}, sysid=np.array([3, 4])).frames()
    frame = bytearray(frames[0])
    frame[column] = value
    parsed = codec.parse(FrameBatch.from_frames([_with_crc(frame, SETPOINT.crc_extra), frames[1]]))
    assert parsed.valid.tolist() == [False, True]


def test_compat_flags_are_ignored() -> None:
    """Unknown compat flags do not invalidate a frame (MAVLink 2 rule); the CRC covers them."""
    codec = CODECS[SETPOINT]
    frame = bytearray(codec.pack({"x": 1.0}, sysid=3).frame(0))
    frame[3] = 0x01
    assert codec.parse(FrameBatch.from_frames([_with_crc(frame, SETPOINT.crc_extra)])).valid.all()


@RELAXED
@given(packed=packed_batches(), data=st.data())
def test_truncated_or_padded_frames_are_invalid(
    packed: tuple[type, FrameBatch], data: st.DataObject
) -> None:
    """Frames cut short (even to nothing) or with trailing junk are invalid, never an error."""
    msg_class, batch = packed
    frames = batch.frames()
    i = data.draw(st.integers(0, len(frames) - 1))
    if data.draw(st.booleans()):
        frames[i] = frames[i][: data.draw(st.integers(0, len(frames[i]) - 1))]
    else:
        frames[i] = frames[i] + data.draw(st.binary(min_size=1, max_size=300))
    parsed = CODECS[msg_class].parse(FrameBatch.from_frames(frames))
    assert parsed.valid.tolist() == [j != i for j in range(len(frames))]


def test_every_short_frame_is_invalid() -> None:
    """Each prefix of a frame, alone and among good frames, is invalid without an exception."""
    codec = CODECS[SETPOINT]
    frame = codec.pack({"x": 1.0, "coordinate_frame": 1}, sysid=1).frame(0)
    for k in range(len(frame)):
        assert not codec.parse(FrameBatch.from_frames([frame[:k]])).valid.any()
        parsed = codec.parse(FrameBatch.from_frames([frame, frame[:k], frame]))
        assert parsed.valid.tolist() == [True, False, True]
        assert frame_msgids(FrameBatch.from_frames([frame[:k]])).tolist() == [
            SETPOINT.id if k >= 10 else -1
        ]


def _garbage(seed: int, count: int = 50) -> list[FrameBatch]:
    """Random bytes cut into random frames (of random, mostly differing, lengths)."""
    rng = np.random.default_rng(seed)
    batches = []
    for _ in range(count):
        buf = rng.integers(0, 256, rng.integers(0, 400), dtype=np.uint8)
        cuts = np.sort(rng.integers(0, len(buf) + 1, rng.integers(0, 6)))
        batches.append(FrameBatch(buf, np.concatenate([[0], cuts, [len(buf)]])))
    return batches


def test_parse_garbage_never_raises() -> None:
    """Random bytes cut into random frames: all invalid, no exception."""
    for batch in _garbage(7):
        for codec in CODECS.values():
            assert not codec.parse(batch).valid.any()


# ----------------------------------------------------------------------------- frame batches


@given(
    frames=st.lists(st.binary(max_size=40), max_size=10),
    data=st.data(),
)
def test_frame_batch_round_trips(frames: list[bytes], data: st.DataObject) -> None:
    """from_frames/frames/frame, select (indices and masks) and concat agree with list ops."""
    batch = FrameBatch.from_frames(frames)
    assert batch.frames() == frames and len(batch) == len(frames)
    assert [batch.frame(i) for i in range(len(batch))] == frames
    idx = data.draw(st.lists(st.integers(0, max(len(frames) - 1, 0)), max_size=12))
    if frames:
        assert batch.select(np.array(idx, dtype=np.int64)).frames() == [frames[i] for i in idx]
    mask = np.array(data.draw(st.lists(st.booleans(), min_size=len(frames), max_size=len(frames))))
    assert batch.select(mask).frames() == [f for f, m in zip(frames, mask, strict=True) if m]
    other = data.draw(st.lists(st.binary(max_size=40), max_size=5))
    joined = FrameBatch.concat([batch, FrameBatch.from_frames(other), batch.select(mask)])
    assert joined.frames() == frames + other + [f for f, m in zip(frames, mask, strict=True) if m]
    assert FrameBatch.concat([]).frames() == []


def test_select_and_concat_of_packed_batches_parse() -> None:
    """Selecting delivered frames and merging batches keeps them parseable (fast and slow paths)."""
    codec = CODECS[LOCAL_POS]
    vz = np.array([0.0, 1.0, 0.0, 2.0, 3.0])  # vz == 0 truncates: mixed frame lengths
    a = codec.pack({"x": np.arange(5.0), "vz": vz}, sysid=np.arange(1, 6), seq=3)
    b = codec.pack({"x": np.arange(5.0), "vz": 1.0}, sysid=np.arange(6, 11), seq=4)
    for batch in (a, b):
        sub = batch.select(np.array([True, False, True, True, False]))
        assert sub.frames() == [batch.frame(i) for i in (0, 2, 3)]
        assert codec.parse(sub).valid.all()
    both = FrameBatch.concat([a.select(np.array([4, 0])), b])
    parsed = codec.parse(both)
    assert parsed.valid.all()
    assert parsed.sysid.tolist() == [5, 1, 6, 7, 8, 9, 10]
    assert parsed.fields["vz"].tolist() == [3.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0]


def test_frame_batch_offsets_may_start_inside_buf() -> None:
    """A batch whose offsets start past 0 (a view of a larger buffer) works everywhere."""
    codec = CODECS[LOCAL_POS]
    frames = codec.pack({"x": np.arange(3.0), "vz": 1.0}, sysid=1).frames()
    buf = np.frombuffer(b"junk" + b"".join(frames) + b"tail", dtype=np.uint8)
    offsets = 4 + np.arange(4) * len(frames[0])
    batch = FrameBatch(buf, offsets)
    assert batch.frames() == frames and codec.parse(batch).valid.all()
    assert batch.select(np.array([2, 0])).frames() == [frames[2], frames[0]]
    assert FrameBatch.concat([batch, batch]).frames() == frames * 2


def test_frame_batch_rejects_offsets_outside_buf() -> None:
    """Offsets beyond the buffer are a construction error."""
    with pytest.raises(ValueError):
        FrameBatch(np.zeros(4, np.uint8), np.array([0, 5]))


def test_frame_msgids_splits_a_mixed_batch() -> None:
    """frame_msgids reads each frame's 24-bit id (-1 for short or non-0xFD frames)."""
    frames = (
        CODECS[SETPOINT].pack({"coordinate_frame": 1}, sysid=np.array([1, 2])).frames()
        + CODECS[DEBUG_ARRAY].pack({"name": b"BEACON"}, sysid=3).frames()
        + CODECS[HEARTBEAT].pack({}, sysid=4).frames()
        + [b"\xfd\x01", b"\xfe" + bytes(20)]
    )
    batch = FrameBatch.from_frames(frames)
    ids = frame_msgids(batch)
    assert ids.tolist() == [SETPOINT.id, SETPOINT.id, DEBUG_ARRAY.id, HEARTBEAT.id, -1, -1]
    setpoints = CODECS[SETPOINT].parse(batch.select(ids == SETPOINT.id))
    assert setpoints.valid.all() and setpoints.sysid.tolist() == [1, 2]
    assert frame_msgids(FrameBatch.from_frames([])).tolist() == []


# ----------------------------------------------------------------------------- CRC


@given(st.binary(max_size=300))
def test_reference_crc_matches_fastcrc(data: bytes) -> None:
    """The scalar CRC-16/MCRF4XX helper agrees with fastcrc (what pymavlink uses)."""
    assert crc16_mcrf4xx(data) == crc16.mcrf4xx(data)


def test_crc_check_value() -> None:
    """CRC-16/MCRF4XX catalogue check value for b'123456789'."""
    assert crc16_mcrf4xx(b"123456789") == 0x6F91


@RELAXED
@given(
    payloads=st.lists(
        st.binary(min_size=1, max_size=DEBUG_ARRAY.unpacker.size), min_size=1, max_size=4
    ),
    ids=st.tuples(st.integers(0, 255), st.integers(0, 255), st.integers(0, 255)),
)
def test_batched_crc_matches_fastcrc_for_every_length(
    payloads: list[bytes], ids: tuple[int, int, int]
) -> None:
    """Frames of any (and mixed) payload lengths get the fastcrc checksum."""
    payloads = [p + b"\x01" for p in payloads]  # a non-zero last byte: no further truncation
    payloads = [p[: DEBUG_ARRAY.unpacker.size] for p in payloads]
    assume(all(p[-1] != 0 for p in payloads))
    seq, sysid, compid = ids
    codec = CODECS[DEBUG_ARRAY]
    padded = b"".join(p.ljust(DEBUG_ARRAY.unpacker.size, b"\0") for p in payloads)
    rec = np.frombuffer(padded, dtype=codec._payload_dtype)
    fields = {name: rec[name].copy() for name in codec.field_names}
    frames = codec.pack(fields, sysid=sysid, compid=compid, seq=seq).frames()
    msgid = DEBUG_ARRAY.id.to_bytes(3, "little")
    for frame, payload in zip(frames, payloads, strict=True):
        header = bytes([0xFD, len(payload), 0, 0, seq, sysid, compid]) + msgid
        crc = crc16.mcrf4xx(header[1:] + payload + bytes([DEBUG_ARRAY.crc_extra]))
        assert frame == header + payload + crc.to_bytes(2, "little")


def test_uniform_width_hint_survives_select_and_concat() -> None:
    """Batches built from equal-length frames stay on the fast path and stay correct."""
    codec = CODECS[SETPOINT]
    a = codec.pack({"x": np.arange(3.0), "coordinate_frame": 1}, sysid=np.array([1, 2, 3]))
    b = codec.pack({"x": 1.0}, sysid=np.array([4, 5]))  # truncated: another frame length
    mixed = FrameBatch.concat([a, b, a.select(np.array([], dtype=np.int64))])
    assert mixed.frames() == a.frames() + b.frames()
    assert codec.parse(mixed).sysid.tolist() == [1, 2, 3, 4, 5]
    same = FrameBatch.concat([a, a.select(np.array([2]))])
    assert codec.parse(same).valid.all() and codec.parse(same).sysid.tolist() == [1, 2, 3, 3]


def _assert_same_parse(got: ParsedBatch, want: TableParse) -> None:
    """The codec's parse equals the table parse: validity, rows and field bits."""
    assert got.valid.tolist() == want.valid.tolist()
    assert got.payload_len == want.payload_len
    assert got.rows.shape == want.rows.shape and np.array_equal(got.rows, want.rows)
    assert list(got.fields) == list(want.fields)
    for name, values in want.fields.items():
        value = np.ascontiguousarray(got.fields[name])
        assert value.dtype == values.dtype and value.shape == values.shape, name
        assert value.tobytes() == np.ascontiguousarray(values).tobytes(), name  # NaN bits too


@RELAXED
@given(data=st.data())
def test_compiled_passes_equal_the_table_paths(data: st.DataObject) -> None:
    """Packing and checking in compiled loops gives the table paths' bytes and verdicts."""
    msg_class = data.draw(st.sampled_from(MESSAGES))
    case = data.draw(cases(msg_class, max_frames=10))
    table = TABLE_CODECS[msg_class]
    ids = {"sysid": np.array(case.sysid), "compid": np.array(case.compid), "seq": case.seq[0]}
    with np.errstate(invalid="ignore"):  # casting a signalling NaN to float32 warns
        fast = CODECS[msg_class].pack(_codec_fields(case), **ids)
        slow = table.pack(_codec_fields(case), **ids)
    assert fast.frames() == slow.frames()
    assert uniform_width(fast) == uniform_width(slow)
    buf = fast.buf.copy()
    for pos in data.draw(st.lists(st.integers(0, len(buf) - 1), max_size=4)):
        buf[pos] ^= 1 << data.draw(st.integers(0, 7))
    corrupted = FrameBatch(buf, fast.offsets)
    got, want = CODECS[msg_class].parse(corrupted), table.parse(corrupted)
    assert got.valid.tolist() == want.valid.tolist()
    _assert_same_parse(got, want)


@st.composite
def _damaged(draw: st.DrawFn, frame: bytes, crc_extra: int) -> bytes:
    """`frame` with one defect: a flipped bit, cut short, junk appended (possibly longer
    than a row), another len byte, or re-framed to a shorter payload with a good CRC."""
    kind = draw(st.sampled_from(["flip", "cut", "pad", "len", "reframe"]))
    out = bytearray(frame)
    if kind == "flip":
        out[draw(st.integers(0, len(out) - 1))] ^= 1 << draw(st.integers(0, 7))
    elif kind == "cut":
        del out[draw(st.integers(0, len(out) - 1)) :]
    elif kind == "pad":
        out += draw(st.binary(min_size=1, max_size=300))
    elif kind == "len":
        out[1] = draw(st.integers(0, 255))
    else:  # a valid frame whose payload is not truncated as a sender would
        plen = draw(st.integers(0, len(out) - HEADER_LEN - CRC_LEN))
        out = out[: HEADER_LEN + plen] + bytes(CRC_LEN)
        out[1] = plen
        return _with_crc(out, crc_extra)
    return bytes(out)


@st.composite
def mixed_batches(draw: st.DrawFn) -> tuple[type, FrameBatch]:
    """Frames of differing lengths: packed ones (other message types among them), some
    damaged, in any order."""
    msg_class, batch = draw(packed_batches())
    frames = batch.frames()
    if draw(st.booleans()):
        other = draw(st.sampled_from(MESSAGES))
        frames += _pack(draw(cases(other, max_frames=3))).frames()
    for i in draw(st.lists(st.integers(0, len(frames) - 1), max_size=4, unique=True)):
        frames[i] = draw(_damaged(frames[i], msg_class.crc_extra))
    frames = [frames[i] for i in draw(st.permutations(range(len(frames))))]
    if len(set(map(len, frames))) == 1:
        frames.append(frames[0] + b"\x00")  # one more length (also after cuts to nothing)
    return msg_class, FrameBatch.from_frames(frames)


@RELAXED
@given(mixed=mixed_batches())
def test_mixed_length_parse_equals_the_table_parse(mixed: tuple[type, FrameBatch]) -> None:
    """Frames of differing lengths, damaged or not: the compiled check gives the table
    method's verdicts, and both give the same zero-padded rows and field values."""
    msg_class, batch = mixed
    assert uniform_width(batch) == -1
    _assert_same_parse(CODECS[msg_class].parse(batch), TABLE_CODECS[msg_class].parse(batch))


def test_garbage_parses_as_the_table_parse() -> None:
    """Random bytes cut into random frames parse to the table method's rows and verdicts."""
    for batch in _garbage(11, count=100):
        for msg_class, codec in CODECS.items():
            _assert_same_parse(codec.parse(batch), TABLE_CODECS[msg_class].parse(batch))


def test_select_of_mixed_lengths_by_index_and_mask() -> None:
    """select keeps the frames asked for, in order, for batches of differing lengths."""
    codec = CODECS[LOCAL_POS]
    batch = codec.pack(
        {"x": np.array([1.0, 0.0, 3.0, 0.0]), "vz": np.array([0, 0, 0, 2.0])}, sysid=1
    )
    frames = batch.frames()
    assert uniform_width(batch) == -1
    assert batch.select([3, 0, -1]).frames() == [frames[3], frames[0], frames[3]]
    assert batch.select(np.array([True, False, True, False])).frames() == [frames[0], frames[2]]
    assert batch.select([]).frames() == []
    with pytest.raises(IndexError):
        batch.select([4])
    with pytest.raises(IndexError):
        batch.select(np.array([True, False]))
