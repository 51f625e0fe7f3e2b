"""MAVLink 2 message signing: sign what an endpoint sends, refuse what it must not act on.

A signed MAVLink 2 frame has incompat flag 0x01 set and 13 bytes after its checksum:
link id (1 byte), timestamp (6 bytes little-endian, units of 10 µs since 2015-01-01 00:00
UTC, strictly increasing per stream) and signature, the first 6 bytes of
SHA-256(secret key (32 bytes) + frame from the 0xFD magic through link id and timestamp).
pymavlink (`MAVLink.check_signature`, `MAVLink_message.sign_packet`) and the C library
(`mavlink_signature_check`) are the references; the tests hold this module to pymavlink.

- `load_key`: the 32-byte secret from a file: raw bytes, or a passphrase hashed with
  SHA-256 as MAVProxy's `signing setup PASSPHRASE` does.
- `Signer`: turns unsigned frames (as `BatchCodec` packs them) into signed ones with
  timestamps that never repeat or decrease, even when the clock stalls or steps back.
- `Verifier`: accepts a frame or names why not ("unsigned", "bad signature", "replayed
  or old timestamp", "not MAVLink 2", "malformed") and counts the reasons.
- `unsigned`: a signed frame with its signature removed, for `BatchCodec.parse`, which
  refuses any incompat flag.

The checksum is never recomputed from scratch: CRC-16/MCRF4XX is affine over GF(2), so
flipping the flag bit changes it by a constant that depends only on the payload length
(`_FLAG_CRC_DELTA`). Signing and unsigning therefore need neither the message's CRC_EXTRA
nor a CRC pass, work for any message id, and keep a corrupt checksum corrupt (the
receiver still drops the frame) instead of laundering it into a valid one.

Differences from pymavlink, on purpose: the signature is checked before the timestamp and
a stream's timestamp is recorded only when the whole frame is accepted (pymavlink records
it before comparing signatures, so one forged frame with a far-future timestamp would
make every later genuine frame of that stream look replayed); the C library does the same.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import time
from collections import Counter
from collections.abc import Callable, Iterable
from pathlib import Path

from cosim.mavlink.wire import (
    CRC_LEN,
    HEADER_LEN,
    IFLAG_SIGNED,
    MAGIC_V1,
    MAGIC_V2,
    SIGNATURE_LEN,
)

__all__ = [
    "BAD_SIGNATURE",
    "EPOCH_2015_UNIX_S",
    "KEY_LEN",
    "MALFORMED",
    "NEW_STREAM_MAX_AGE_10US",
    "NOT_V2",
    "REPLAYED",
    "TICKS_PER_S",
    "UNSIGNED",
    "Signer",
    "SigningError",
    "Verifier",
    "load_key",
    "timestamp_10us",
    "unsigned",
]

log = logging.getLogger(__name__)

KEY_LEN = 32  # bytes of secret key
EPOCH_2015_UNIX_S = 1_420_070_400  # 2015-01-01 00:00 UTC, the signing timestamps' epoch
TICKS_PER_S = 100_000  # signing timestamps count 10 µs ticks
#: a stream seen for the first time is refused if its timestamp is older than this
#: (60 s) behind the verifier's reference time (pymavlink and the C library: 6000*1000)
NEW_STREAM_MAX_AGE_10US = 60 * TICKS_PER_S
_TIMESTAMP_MAX_10US = (1 << 48) - 1  # 6 bytes on the wire
_SIG_LEN = 6  # bytes of truncated SHA-256 at the end of the signature block
_TAIL_LEN = 7  # link id + timestamp: the signed part of the signature block

# the reasons `Verifier.check` gives for refusing a frame
UNSIGNED = "unsigned"
BAD_SIGNATURE = "bad signature"
REPLAYED = "replayed or old timestamp"
NOT_V2 = "not MAVLink 2"
MALFORMED = "malformed"


class SigningError(ValueError):
    """A signing key that cannot be used, or a frame that cannot be signed; one line."""


# ----------------------------------------------------------------------------- keys


def load_key(path: Path) -> bytes:
    """The 32-byte secret key in `path`.

    A file of exactly 32 bytes is the raw key. Any other file is a passphrase: its bytes
    with surrounding whitespace (newline included) stripped, hashed with SHA-256, as
    MAVProxy's `signing setup PASSPHRASE` derives its key. Beware that a 31-character
    passphrase plus a newline is also 32 bytes long and is then read as a raw key.

    Raises `SigningError` (one line naming the file) for an unreadable or empty file and
    for a passphrase that is empty once stripped.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SigningError(f"signing key {path}: cannot read it ({exc.strerror})") from None
    if not data:
        raise SigningError(f"signing key {path}: the file is empty")
    if len(data) == KEY_LEN:
        return data
    passphrase = data.strip()
    if not passphrase:
        raise SigningError(f"signing key {path}: the passphrase is empty (only whitespace)")
    return hashlib.sha256(passphrase).digest()


def _check_key(key: bytes) -> bytes:
    """`key` as bytes, if it is 32 bytes long."""
    key = bytes(key)
    if len(key) != KEY_LEN:
        raise SigningError(f"signing key: {len(key)} bytes, expected {KEY_LEN}")
    return key


# ----------------------------------------------------------------------------- time


def timestamp_10us(unix_s: float) -> int:
    """Signing timestamp of the Unix time `unix_s`: 10 µs ticks since 2015-01-01 UTC.

    Clamped to the 6-byte range (0 before 2015).
    """
    ticks = int((unix_s - EPOCH_2015_UNIX_S) * TICKS_PER_S)
    return min(max(ticks, 0), _TIMESTAMP_MAX_10US)


# ----------------------------------------------------------------------------- checksum


def _crc16_zero_init(data: bytes) -> int:
    """CRC-16/MCRF4XX register after `data` from state 0: the linear part of the checksum."""
    crc = 0
    for b in data:
        tmp = b ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def _flag_crc_deltas() -> tuple[int, ...]:
    """Per payload length: XOR that flipping incompat bit 0x01 applies to the checksum.

    The checksum runs over bytes 1 .. 9+len of the frame and then CRC_EXTRA: 10+len
    bytes, the flags being the second. Two inputs of one length differ in checksum by the
    zero-init CRC of their difference: a 0x01 at index 1 followed by 8+len zero bytes.
    """
    return tuple(_crc16_zero_init(b"\x00\x01" + bytes(8 + plen)) for plen in range(256))


_FLAG_CRC_DELTA = _flag_crc_deltas()


def _flip_flag_crc(frame: bytearray, plen: int) -> None:
    """Toggle the signed flag of `frame` in place and update its checksum to match."""
    end = HEADER_LEN + plen
    frame[2] ^= IFLAG_SIGNED
    crc = (frame[end] | (frame[end + 1] << 8)) ^ _FLAG_CRC_DELTA[plen]
    frame[end] = crc & 0xFF
    frame[end + 1] = crc >> 8


def unsigned(frame: bytes) -> bytes:
    """`frame` without its signature block: flag 0x01 cleared, checksum updated.

    For `BatchCodec.parse`, which refuses incompat flags. A frame that is not signed is
    returned unchanged; a corrupt checksum stays corrupt. Strip only frames a `Verifier`
    accepted (or, without a key, any frame, as PX4 then ignores signatures). A pymavlink
    parser is better fed the signed frame as is: with a key it verifies the signature
    itself, and without one it accepts signed frames unverified.
    """
    n = len(frame)
    if n < HEADER_LEN + CRC_LEN or frame[0] != MAGIC_V2 or not frame[2] & IFLAG_SIGNED:
        return bytes(frame)
    plen = frame[1]
    if n != HEADER_LEN + plen + CRC_LEN + SIGNATURE_LEN:
        raise SigningError(f"signed frame of {n} bytes with payload length {plen}")
    out = bytearray(frame[: n - SIGNATURE_LEN])
    _flip_flag_crc(out, plen)
    return bytes(out)


# ----------------------------------------------------------------------------- signing


class Signer:
    """Signs the unsigned MAVLink 2 frames one endpoint sends on one link.

    `key`: the 32-byte secret; `link_id`: the signature block's link id (0–255; a
    receiver keeps one timestamp per (link id, system id, component id) stream);
    `clock`: Unix time in seconds (inject one in tests).

    Each frame's timestamp is max(previous + 1, clock now): strictly increasing even when
    the clock stalls or steps back, and never behind a peer's newest accepted timestamp
    once `observe` has seen it (as pymavlink and the C library raise their own). Beyond
    100 000 frames per second the timestamps run ahead of the clock, by design.
    """

    def __init__(
        self, key: bytes, link_id: int = 0, clock: Callable[[], float] = time.time
    ) -> None:
        if not 0 <= link_id <= 255:
            raise SigningError(f"signing link id {link_id}: must be 0–255")
        self.key = _check_key(key)
        self.link_id = link_id
        self.clock = clock
        self.timestamp_10us = 0  # the last timestamp used (or observed)

    def observe(self, timestamp_10us: int) -> None:
        """Never sign with a timestamp at or below `timestamp_10us` (e.g. a peer's, accepted)."""
        self.timestamp_10us = max(self.timestamp_10us, timestamp_10us)

    def _first_timestamp(self, n: int) -> int:
        """First of `n` fresh consecutive timestamps (reserved by the caller on success)."""
        first = max(self.timestamp_10us + 1, timestamp_10us(self.clock()))
        if first + n - 1 > _TIMESTAMP_MAX_10US:
            raise SigningError("signing timestamp would overflow its 6 bytes")
        return first

    def sign(self, frame: bytes) -> bytes:
        """`frame` (unsigned MAVLink 2) signed: flag 0x01 set, checksum updated, 13 bytes
        appended. Raises `SigningError` for a MAVLink 1, already signed or malformed frame."""
        ts = self._first_timestamp(1)
        plen = _unsigned_plen(frame)
        body = bytearray(frame)
        _flip_flag_crc(body, plen)
        body += (self.link_id | (ts << 8)).to_bytes(_TAIL_LEN, "little")
        body += hashlib.sha256(self.key + body).digest()[:_SIG_LEN]
        self.timestamp_10us = ts
        return bytes(body)

    def sign_many(self, frames: Iterable[bytes]) -> list[bytes]:
        """Every frame of `frames` signed, in order, with consecutive timestamps.

        Reads the clock once: the same bytes as `sign` on each in turn if the clock does not
        move meanwhile. A malformed frame raises `SigningError` and uses no
        timestamp. About 1.3 µs per frame (SHA-256 is most of it).
        """
        frames = list(frames)
        first = ts = self._first_timestamp(len(frames))
        key, link_id, deltas, sha256 = self.key, self.link_id, _FLAG_CRC_DELTA, hashlib.sha256
        out = []
        for frame in frames:  # `_flip_flag_crc` and `sign`, inlined: this is the hot path
            plen = _unsigned_plen(frame)
            end = HEADER_LEN + plen
            body = bytearray(frame)
            body[2] |= IFLAG_SIGNED
            crc = (body[end] | (body[end + 1] << 8)) ^ deltas[plen]
            body[end] = crc & 0xFF
            body[end + 1] = crc >> 8
            body += (link_id | (ts << 8)).to_bytes(_TAIL_LEN, "little")
            body += sha256(key + body).digest()[:_SIG_LEN]
            out.append(bytes(body))
            ts += 1
        if out:
            self.timestamp_10us = first + len(out) - 1
        return out


def _unsigned_plen(frame: bytes) -> int:
    """Payload length of an unsigned, well-formed MAVLink 2 frame, else `SigningError`."""
    n = len(frame)
    if n < HEADER_LEN + CRC_LEN or frame[0] != MAGIC_V2:
        what = "a MAVLink 1 frame" if n and frame[0] == MAGIC_V1 else "not a MAVLink 2 frame"
        raise SigningError(f"cannot sign {what} ({n} bytes)")
    if frame[2] & IFLAG_SIGNED:
        raise SigningError("cannot sign a frame that is already signed")
    plen = frame[1]
    if n != HEADER_LEN + plen + CRC_LEN:
        raise SigningError(f"cannot sign a frame of {n} bytes with payload length {plen}")
    return plen


# ----------------------------------------------------------------------------- verifying


class Verifier:
    """Decides which received frames an endpoint with a signing key may act on.

    `key`: the 32-byte secret. `clock`: Unix time in seconds, or None to judge new
    streams by accepted timestamps alone. `signer`: this endpoint's own `Signer`, whose
    timestamps are then kept ahead of every accepted one (as pymavlink and the C library
    keep theirs), so peers that follow the same rule accept our new streams.

    A frame is accepted when it is MAVLink 2, signed, its signature matches and its
    timestamp is fresh for its stream (link id, system id, component id): strictly above
    the stream's last accepted one, or, for a stream not seen before, at most 60 s behind
    the reference time max(newest timestamp accepted on any stream, clock now) — the
    rule of pymavlink (whose reference is its own signing timestamp: setup time, raised by
    each frame it signs or accepts) and of the C library. Only accepted frames update
    this state, so refused frames (forged ones included) cannot disturb it.

    `counts` counts refusals by reason, `accepted` the frames accepted. Not thread-safe.
    """

    def __init__(
        self,
        key: bytes,
        clock: Callable[[], float] | None = time.time,
        signer: Signer | None = None,
    ) -> None:
        self.key = _check_key(key)
        self.clock = clock
        self.signer = signer
        self.counts: Counter[str] = Counter()
        self.accepted = 0
        self.newest_10us = 0  # the newest timestamp accepted on any stream
        self.stream_timestamps_10us: dict[tuple[int, int, int], int] = {}

    def check(self, frame: bytes) -> str | None:
        """None if `frame` is acceptable (and its timestamp is then recorded), else why not:
        "unsigned", "bad signature", "replayed or old timestamp", "not MAVLink 2" (a
        MAVLink 1 frame, which cannot be signed) or "malformed" (no 0xFD magic, a length
        that disagrees with the len byte, an unknown incompat flag)."""
        reason = self._judge(frame)
        if reason is None:
            self.accepted += 1
        else:
            self.counts[reason] += 1
            if log.isEnabledFor(logging.DEBUG):
                log.debug("refused frame (%s): %s", reason, bytes(frame[:HEADER_LEN]).hex())
        return reason

    def accept(self, frames: Iterable[bytes]) -> list[bytes]:
        """The acceptable frames of `frames`, in order, each `unsigned` (for `BatchCodec`)."""
        return [unsigned(f) for f in frames if self.check(f) is None]

    unsigned = staticmethod(unsigned)

    def _judge(self, frame: bytes) -> str | None:
        """The reason to refuse `frame`, or None after recording its timestamp."""
        n = len(frame)
        if n and frame[0] == MAGIC_V1:
            return NOT_V2
        if n < HEADER_LEN + CRC_LEN or frame[0] != MAGIC_V2:
            return MALFORMED
        flags = frame[2]
        signed_len = HEADER_LEN + frame[1] + CRC_LEN + SIGNATURE_LEN
        if flags & ~IFLAG_SIGNED & 0xFF:
            return MALFORMED
        if not flags & IFLAG_SIGNED:
            return UNSIGNED if n == signed_len - SIGNATURE_LEN else MALFORMED
        if n != signed_len:
            return MALFORMED
        expected = hashlib.sha256(self.key + frame[: n - _SIG_LEN]).digest()[:_SIG_LEN]
        if not hmac.compare_digest(expected, frame[n - _SIG_LEN :]):
            return BAD_SIGNATURE
        tail = n - SIGNATURE_LEN
        ts = int.from_bytes(frame[tail + 1 : tail + _TAIL_LEN], "little")
        stream = (frame[tail], frame[5], frame[6])
        last = self.stream_timestamps_10us.get(stream)
        if last is None:
            reference = self.newest_10us
            if self.clock is not None:
                reference = max(reference, timestamp_10us(self.clock()))
            if ts + NEW_STREAM_MAX_AGE_10US < reference:
                return REPLAYED
        elif ts <= last:
            return REPLAYED
        self.stream_timestamps_10us[stream] = ts
        if ts > self.newest_10us:
            self.newest_10us = ts
        if self.signer is not None:
            self.signer.observe(ts)
        return None
