"""MAVLink 2 signing (`cosim.mavlink.signing`) against pymavlink, the oracle: frames we sign
are the bytes pymavlink signs and its parser accepts them; frames it signs pass our
`Verifier`; tampered, unsigned, replayed and stale frames are refused with their reason."""

from __future__ import annotations

import hashlib
import itertools
import random
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mav
from pymavlink.generator.mavcrc import x25crc

from cosim.mavlink.codec import FrameBatch
from cosim.mavlink.messages import DEBUG_ARRAY, HEARTBEAT, LOCAL_POSITION, SETPOINT
from cosim.mavlink.signing import (
    BAD_SIGNATURE,
    EPOCH_2015_UNIX_S,
    MALFORMED,
    NEW_STREAM_MAX_AGE_10US,
    NOT_V2,
    REPLAYED,
    TICKS_PER_S,
    UNSIGNED,
    Signer,
    SigningError,
    Verifier,
    load_key,
    timestamp_10us,
    unsigned,
)

KEY = hashlib.sha256(b"swarm key").digest()
OTHER_KEY = hashlib.sha256(b"another key").digest()
T0 = 300_000_000_000  # a signing timestamp in 2024 (10 µs ticks since 2015)
T0_UNIX_S = EPOCH_2015_UNIX_S + T0 / TICKS_PER_S


def fixed_clock(unix_s: float = T0_UNIX_S):
    """A clock that never moves."""
    return lambda: unix_s


def sender(sysid: int = 1, compid: int = 1, key: bytes | None = None, ts: int = T0):
    """A pymavlink encoder; signing (link id 0, first timestamp `ts`) when `key` is given."""
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.link_id = 0
        m.signing.timestamp = ts
    return m


def receiver(key: bytes | None, now_10us: int = T0) -> mav.MAVLink:
    """A pymavlink parser; with `key`, refusing what it cannot verify (as `setup_signing`
    with no `allow_unsigned_callback`), its own clock at `now_10us`."""
    m = mav.MAVLink(None)
    if key is not None:
        m.signing.secret_key = key
        m.signing.timestamp = now_10us
    return m


def parse(rx: mav.MAVLink, frame: bytes):
    """The message pymavlink decodes from `frame`, or None if it refuses it."""
    try:
        msgs = rx.parse_buffer(frame)
    except mav.MAVError:
        return None
    assert msgs is not None and len(msgs) == 1
    return msgs[0]


def sample_messages(m: mav.MAVLink) -> list:
    """One message of each type the swarm speaks, plus a short (truncated) one."""
    return [
        m.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0x81, 0, 4),
        m.local_position_ned_encode(1234, 1.5, -2.25, -30.0, 0.5, 0.25, 0.0),
        m.set_position_target_local_ned_encode(
            99, 2, 191, mav.MAV_FRAME_LOCAL_NED, 0xC00, 1, 2, -3, 0.1, 0.2, 0, 0.3, 0.4, 0, 0, 0
        ),
        m.debug_float_array_encode(5, b"BEACON", 7, [1.0, 2.0, 3.0, 4.0, 5.0] + [0.0] * 53),
        m.heartbeat_encode(0, 0, 0, 0, 0),  # payload truncated to one byte
    ]


def unsigned_frames(sysid: int = 1, compid: int = 1) -> list[bytes]:
    m = sender(sysid, compid)
    return [msg.pack(m) for msg in sample_messages(m)]


def local_position_frames(n: int) -> list[bytes]:
    m = sender(1, 1)
    return [
        m.local_position_ned_encode(i, 0.1 * i, -0.2 * i, -30.0, 1.0, -1.0, 0.0).pack(m)
        for i in range(n)
    ]


def fields(msg) -> dict:
    d = msg.to_dict()
    d.pop("mavpackettype")
    return d


# ----------------------------------------------------------------------------- our signing


def test_frames_we_sign_are_the_bytes_pymavlink_signs():
    signer = Signer(KEY, link_id=0, clock=fixed_clock(0.0))  # clock before 2015: reads 0
    signer.timestamp_10us = T0 - 1
    ours = signer.sign_many(unsigned_frames())
    m = sender(key=KEY, ts=T0)
    theirs = [msg.pack(m) for msg in sample_messages(m)]
    assert ours == theirs


def test_pymavlink_with_our_key_accepts_our_frames_and_decodes_them_equal():
    plain_rx, rx = receiver(None), receiver(KEY)
    frames = unsigned_frames(sysid=7, compid=191)
    signed = Signer(KEY, link_id=3, clock=fixed_clock()).sign_many(frames)
    for frame, signed_frame in zip(frames, signed, strict=True):
        msg = parse(rx, signed_frame)
        assert msg is not None
        assert fields(msg) == fields(parse(plain_rx, frame))
        assert (msg.get_srcSystem(), msg.get_srcComponent()) == (7, 191)
        assert msg.get_signed() and msg.get_link_id() == 3
    assert rx.signing.goodsig_count == len(frames) and rx.signing.badsig_count == 0


def test_pymavlink_with_another_key_refuses_our_frames():
    rx = receiver(OTHER_KEY)
    for frame in Signer(KEY, clock=fixed_clock()).sign_many(unsigned_frames()):
        assert parse(rx, frame) is None
    assert rx.signing.badsig_count == len(unsigned_frames())


def test_sign_and_sign_many_agree():
    frames = unsigned_frames()
    one_by_one = Signer(KEY, link_id=9, clock=fixed_clock())
    batch = Signer(KEY, link_id=9, clock=fixed_clock())
    assert [one_by_one.sign(f) for f in frames] == batch.sign_many(frames)
    assert one_by_one.timestamp_10us == batch.timestamp_10us
    assert batch.sign_many([]) == []


def test_pymavlink_accepts_a_long_batch_of_our_frames_in_order():
    rx = receiver(KEY, now_10us=timestamp_10us(time.time()))
    signed = Signer(KEY).sign_many(local_position_frames(1000))
    msgs = [parse(rx, f) for f in signed]
    assert all(msgs) and [m.time_boot_ms for m in msgs] == list(range(1000))


def test_signing_does_not_repair_a_corrupt_checksum():
    frame = bytearray(unsigned_frames()[1])
    frame[-1] ^= 0x5A
    signed = Signer(KEY, clock=fixed_clock()).sign(bytes(frame))
    with pytest.raises(mav.MAVError, match="CRC"):
        receiver(KEY).parse_buffer(signed)
    assert unsigned(signed) == bytes(frame)


def test_checksum_update_equals_a_full_recomputation_for_every_payload_length():
    """Flipping the flag changes the CRC by a per-length constant: checked against
    CRC-16/MCRF4XX recomputed with CRC_EXTRA, on random frames of every length."""
    rng = random.Random(7)
    signer = Signer(KEY, clock=fixed_clock())
    for plen in range(256):
        extra = rng.randrange(256)
        head = bytes([0xFD, plen, 0, 0]) + rng.randbytes(6 + plen)
        frame = head + x25crc(head[1:] + bytes([extra])).crc.to_bytes(2, "little")
        body = signer.sign(frame)[:-13]
        flagged = bytearray(head)
        flagged[2] = 0x01
        assert body == bytes(flagged) + x25crc(flagged[1:] + bytes([extra])).crc.to_bytes(
            2, "little"
        )


@pytest.mark.parametrize(
    ("frame", "match"),
    [
        (sender().heartbeat_encode(1, 2, 3, 4, 5).pack(sender(), force_mavlink1=True), "MAVLink 1"),
        (Signer(KEY, clock=fixed_clock()).sign(unsigned_frames()[0]), "already signed"),
        (unsigned_frames()[1][:-1], "payload length"),
        (b"\xfd\x01", "not a MAVLink 2"),
        (b"", "not a MAVLink 2"),
    ],
    ids=["mavlink1", "signed", "truncated", "short", "empty"],
)
def test_sign_refuses_frames_it_cannot_sign(frame, match):
    signer = Signer(KEY, clock=fixed_clock())
    with pytest.raises(SigningError, match=match):
        signer.sign(frame)
    with pytest.raises(SigningError, match=match):
        signer.sign_many([unsigned_frames()[0], frame])
    assert signer.timestamp_10us == 0  # a refused batch uses no timestamp


def test_signer_refuses_a_bad_key_or_link_id():
    with pytest.raises(SigningError, match="31 bytes"):
        Signer(KEY[:31])
    with pytest.raises(SigningError, match="link id"):
        Signer(KEY, link_id=256)


# ----------------------------------------------------------------------------- timestamps


def signed_timestamp(frame: bytes) -> int:
    return int.from_bytes(frame[-12:-6], "little")


def test_timestamps_follow_the_clock_in_10us_units_since_2015():
    now = [T0_UNIX_S]
    signer = Signer(KEY, clock=lambda: now[0])
    assert signed_timestamp(signer.sign(unsigned_frames()[0])) == timestamp_10us(now[0])
    now[0] += 2.5
    assert signed_timestamp(signer.sign(unsigned_frames()[0])) == timestamp_10us(now[0])
    assert timestamp_10us(EPOCH_2015_UNIX_S + 1.0) == 100_000
    assert timestamp_10us(0.0) == 0


def test_timestamps_strictly_increase_when_the_clock_stalls_or_goes_back():
    now = [T0_UNIX_S]
    signer = Signer(KEY, clock=lambda: now[0])
    stamps = []
    for step_s in [0.0, 0.0, -5.0, -3600.0, 0.0, 0.00001, -1.0]:
        now[0] += step_s
        stamps.append(signed_timestamp(signer.sign(unsigned_frames()[0])))
        stamps += map(signed_timestamp, signer.sign_many(unsigned_frames()))
    assert all(b > a for a, b in itertools.pairwise(stamps))
    rx = receiver(KEY)  # pymavlink accepts the whole sequence from one stream
    now[0] = T0_UNIX_S
    signer = Signer(KEY, clock=lambda: now[0])
    for step_s in [0.0, -10.0, 0.0]:
        now[0] += step_s
        assert all(parse(rx, f) for f in signer.sign_many(unsigned_frames()))


def test_signer_observe_keeps_its_timestamps_ahead_of_a_peer():
    signer = Signer(KEY, clock=fixed_clock())
    signer.observe(T0 + 10**6)
    assert signed_timestamp(signer.sign(unsigned_frames()[0])) == T0 + 10**6 + 1
    signer.observe(5)  # never goes back
    assert signed_timestamp(signer.sign(unsigned_frames()[0])) == T0 + 10**6 + 2


# ----------------------------------------------------------------------------- verifying


def pymavlink_signed(sysid: int = 1, compid: int = 1, key: bytes = KEY, ts: int = T0):
    m = sender(sysid, compid, key=key, ts=ts)
    return [msg.pack(m) for msg in sample_messages(m)]


def test_verifier_accepts_frames_pymavlink_signs():
    verifier = Verifier(KEY, clock=fixed_clock())
    frames = (
        pymavlink_signed(1, 1)
        + pymavlink_signed(2, 191)
        + Signer(KEY).sign_many(unsigned_frames(3, 1))
    )
    assert [verifier.check(f) for f in frames] == [None] * len(frames)
    assert verifier.accepted == len(frames) and not verifier.counts


def test_verifier_accepts_frames_pymavlink_signs_with_its_real_clock():
    m = sender(key=KEY, ts=timestamp_10us(time.time()))  # what setup_signing starts from
    verifier = Verifier(KEY)  # time.time
    assert all(verifier.check(msg.pack(m)) is None for msg in sample_messages(m))


def tamper(frame: bytes, index: int) -> bytes:
    out = bytearray(frame)
    out[index] ^= 0x01
    return bytes(out)


@pytest.mark.parametrize(
    "alter",
    [
        lambda f: tamper(f, 12),  # a payload byte
        lambda f: tamper(f, 5),  # the system id
        lambda f: tamper(f, -19),  # the checksum
        lambda f: tamper(f, -13),  # the link id
        lambda f: tamper(f, -8),  # the timestamp
        lambda f: tamper(f, -1),  # the signature
        lambda f: pymavlink_signed(key=OTHER_KEY)[1],  # another key
    ],
    ids=["payload", "sysid", "crc", "link_id", "timestamp", "signature", "wrong_key"],
)
def test_tampered_or_foreign_frames_have_a_bad_signature(alter):
    verifier = Verifier(KEY, clock=fixed_clock())
    frame = pymavlink_signed()[1]
    assert verifier.check(alter(frame)) == BAD_SIGNATURE
    assert verifier.counts == {BAD_SIGNATURE: 1} and verifier.accepted == 0
    assert verifier.check(frame) is None  # the refusal left no trace on the stream


def test_unsigned_and_mavlink1_and_malformed_frames_are_refused():
    verifier = Verifier(KEY, clock=fixed_clock())
    m = sender()
    signed = pymavlink_signed()[1]
    bad_flags = bytearray(unsigned_frames()[0])
    bad_flags[2] = 0x02
    cases = {
        UNSIGNED: unsigned_frames(),
        NOT_V2: [msg.pack(m, force_mavlink1=True) for msg in sample_messages(m)[:3]],
        MALFORMED: [b"", b"\xfd\x09", b"\x55" * 30, signed[:-1], signed + b"\0", bytes(bad_flags)],
    }
    for reason, frames in cases.items():
        assert [verifier.check(f) for f in frames] == [reason] * len(frames)
    assert verifier.counts == {reason: len(frames) for reason, frames in cases.items()}
    assert verifier.accepted == 0


def test_the_same_frame_twice_is_a_replay():
    verifier = Verifier(KEY, clock=fixed_clock())
    frame = pymavlink_signed()[0]
    assert verifier.check(frame) is None
    assert verifier.check(frame) == REPLAYED
    assert verifier.counts == {REPLAYED: 1}


def test_a_streams_older_timestamp_is_refused_but_other_streams_are_their_own():
    verifier = Verifier(KEY, clock=fixed_clock())
    newer, older = pymavlink_signed(1, 1, ts=T0 + 100)[0], pymavlink_signed(1, 1, ts=T0)[0]
    assert verifier.check(newer) is None
    assert verifier.check(older) == REPLAYED
    assert verifier.check(pymavlink_signed(2, 1, ts=T0)[0]) is None  # another system
    assert verifier.check(pymavlink_signed(1, 2, ts=T0)[0]) is None  # another component
    linked = Signer(KEY, link_id=1, clock=fixed_clock())  # another link, same ids
    assert verifier.check(linked.sign(unsigned_frames(1, 1)[0])) is None
    assert verifier.stream_timestamps_10us[(0, 1, 1)] == T0 + 100


def test_pymavlink_refuses_the_same_old_and_replayed_frames():
    """The rules mirrored, seen from the oracle's side."""
    rx = receiver(KEY)
    newer, older = pymavlink_signed(1, 1, ts=T0 + 100)[0], pymavlink_signed(1, 1, ts=T0)[0]
    assert parse(rx, newer) is not None
    assert parse(rx, newer) is None and parse(rx, older) is None
    assert parse(receiver(KEY), pymavlink_signed(ts=T0 - NEW_STREAM_MAX_AGE_10US - 1)[0]) is None
    assert parse(receiver(KEY), pymavlink_signed(ts=T0 - NEW_STREAM_MAX_AGE_10US)[0]) is not None


def test_a_new_stream_more_than_60s_behind_the_clock_is_refused():
    verifier = Verifier(KEY, clock=fixed_clock())
    stale = pymavlink_signed(1, 1, ts=T0 - NEW_STREAM_MAX_AGE_10US - 1)[0]
    assert verifier.check(stale) == REPLAYED
    assert verifier.check(pymavlink_signed(2, 1, ts=T0 - NEW_STREAM_MAX_AGE_10US)[0]) is None


def test_a_new_stream_more_than_60s_behind_the_newest_accepted_is_refused():
    verifier = Verifier(KEY, clock=None)  # no clock: accepted timestamps are the reference
    assert verifier.check(pymavlink_signed(1, 1, ts=T0)[0]) is None
    assert verifier.check(pymavlink_signed(2, 1, ts=T0 - NEW_STREAM_MAX_AGE_10US - 1)[0]) == (
        REPLAYED
    )
    assert verifier.check(pymavlink_signed(3, 1, ts=T0 - NEW_STREAM_MAX_AGE_10US)[0]) is None
    assert verifier.newest_10us == T0


def test_a_forged_frame_cannot_poison_a_stream():
    """pymavlink records a stream's timestamp before comparing signatures; we do not: a
    forged frame with a far-future timestamp leaves the genuine stream accepted."""
    verifier = Verifier(KEY, clock=fixed_clock())
    forged = pymavlink_signed(1, 1, key=OTHER_KEY, ts=(1 << 48) - 2)[0]
    assert verifier.check(forged) == BAD_SIGNATURE
    assert verifier.check(pymavlink_signed(1, 1, ts=T0)[0]) is None
    assert verifier.newest_10us == T0


def test_verifier_raises_its_signers_timestamps():
    signer = Signer(KEY, clock=fixed_clock())
    verifier = Verifier(KEY, clock=fixed_clock(), signer=signer)
    assert verifier.check(pymavlink_signed(ts=T0 + 5000)[0]) is None
    assert signed_timestamp(signer.sign(unsigned_frames()[0])) == T0 + 5001


def test_verifier_refuses_a_bad_key():
    with pytest.raises(SigningError, match="expected 32"):
        Verifier(b"short")


# ----------------------------------------------------------------------------- unsigned


def test_unsigned_frames_parse_with_the_batch_codec():
    frames = unsigned_frames()
    signed = Signer(KEY, clock=fixed_clock()).sign_many(frames)
    stripped = [unsigned(f) for f in signed]
    assert stripped == frames  # the frames pymavlink packs unsigned, byte for byte
    for codec, i in [(HEARTBEAT, 0), (LOCAL_POSITION, 1), (SETPOINT, 2), (DEBUG_ARRAY, 3)]:
        assert codec.parse(FrameBatch.from_frames([signed[i]])).valid.tolist() == [False]
        assert codec.parse(FrameBatch.from_frames([stripped[i]])).valid.tolist() == [True]
    parsed = LOCAL_POSITION.parse(FrameBatch.from_frames([stripped[1]]))
    assert parsed.fields["x"].tolist() == [1.5] and parsed.sysid.tolist() == [1]
    batch = FrameBatch.from_frames([unsigned(f) for f in pymavlink_signed()[:1]])
    assert HEARTBEAT.parse(batch).valid.all()


def test_unsigned_leaves_unsigned_frames_alone_and_accept_strips_accepted_ones():
    frame = unsigned_frames()[1]
    assert unsigned(frame) == frame
    verifier = Verifier(KEY, clock=fixed_clock())
    signed = pymavlink_signed()
    assert verifier.accept([frame, *signed, signed[0]]) == unsigned_frames()
    assert verifier.counts == {UNSIGNED: 1, REPLAYED: 1}
    assert Verifier.unsigned(signed[1]) == frame


# ----------------------------------------------------------------------------- keys


def test_load_key_reads_a_raw_32_byte_key(tmp_path: Path):
    raw = bytes(range(32))
    (tmp_path / "raw.key").write_bytes(raw)
    assert load_key(tmp_path / "raw.key") == raw
    (tmp_path / "blank.key").write_bytes(b" " * 32)  # 32 bytes are a key, whatever they are
    assert load_key(tmp_path / "blank.key") == b" " * 32


@pytest.mark.parametrize("text", [b"swarm key", b"swarm key\n", b"  swarm key \r\n\n"])
def test_load_key_hashes_a_passphrase_as_mavproxy(tmp_path: Path, text: bytes):
    path = tmp_path / "pass.txt"
    path.write_bytes(text)
    key = load_key(path)
    assert key == hashlib.sha256(b"swarm key").digest() == KEY
    rx = receiver(hashlib.sha256(b"swarm key").digest())  # as MAVProxy `signing setup`
    assert all(parse(rx, f) for f in Signer(key, clock=fixed_clock()).sign_many(unsigned_frames()))


@pytest.mark.parametrize(
    ("content", "problem"),
    [(None, "cannot read it"), (b"", "empty"), (b" \n\t\n", "passphrase is empty"), ("dir", "")],
    ids=["missing", "empty", "whitespace", "directory"],
)
def test_load_key_errors_are_one_line_naming_the_file(tmp_path: Path, content, problem: str):
    path = tmp_path / "signing.key"
    if content == "dir":
        path.mkdir()
    elif content is not None:
        path.write_bytes(content)
    with pytest.raises(SigningError) as info:
        load_key(path)
    message = str(info.value)
    assert "\n" not in message and str(path) in message and problem in message
    assert isinstance(info.value, ValueError)
