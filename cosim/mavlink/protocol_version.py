"""PROTOCOL_VERSION (message 300), which pymavlink 2.4.50 lacks, in pymavlink's own form.

MAVLink's common.xml defines it (the MAVLink versions a system speaks, and hashes of the
definitions and library it was built with); pymavlink's generated dialects of 2.4.50
do not carry it, so neither can pack nor decode it. `MAVLink_protocol_version_message`
is written as mavgen writes a message class (pymavlink/dialects/v20/common.py): packed
by any pymavlink `MAVLink` object, and decoded by one once `register`ed in its
dialect's `mavlink_map`. Its CRC extra, 217, is what pymavlink's generator computes
from the XML definition (tests/test_qgc_connect.py checks it).

Wire order (fields sorted by type size, as MAVLink orders them): version, min_version,
max_version (uint16), spec_version_hash, library_version_hash (uint8[8]).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from types import ModuleType
from typing import ClassVar

from pymavlink.dialects.v20.common import MAVLink_message

MAVLINK_MSG_ID_PROTOCOL_VERSION = 300
HASH_LEN = 8  # spec_version_hash, library_version_hash: uint8[8]


class MAVLink_protocol_version_message(MAVLink_message):  # noqa: N801 (pymavlink's naming)
    """Version and capability of protocol version. This message can be requested with
    MAV_CMD_REQUEST_MESSAGE and is used as part of the handshaking to establish which
    MAVLink version should be used on the network."""

    id = MAVLINK_MSG_ID_PROTOCOL_VERSION
    msgname = "PROTOCOL_VERSION"
    fieldnames: ClassVar[list[str]] = ["version", "min_version", "max_version",
                                       "spec_version_hash", "library_version_hash"]  # fmt: skip
    ordered_fieldnames: ClassVar[list[str]] = fieldnames
    fieldtypes: ClassVar[list[str]] = ["uint16_t", "uint16_t", "uint16_t", "uint8_t", "uint8_t"]
    fielddisplays_by_name: ClassVar[dict[str, str]] = {}
    fieldenums_by_name: ClassVar[dict[str, str]] = {}
    fieldunits_by_name: ClassVar[dict[str, str]] = {}
    native_format = bytearray(b"<HHHBB")
    orders: ClassVar[list[int]] = [0, 1, 2, 3, 4]
    lengths: ClassVar[list[int]] = [1, 1, 1, HASH_LEN, HASH_LEN]
    array_lengths: ClassVar[list[int]] = [0, 0, 0, HASH_LEN, HASH_LEN]
    crc_extra = 217
    unpacker = struct.Struct(f"<HHH{HASH_LEN}B{HASH_LEN}B")
    instance_field = None
    instance_offset = -1

    def __init__(
        self,
        version: int,
        min_version: int,
        max_version: int,
        spec_version_hash: Sequence[int],
        library_version_hash: Sequence[int],
    ) -> None:
        cls = MAVLink_protocol_version_message
        MAVLink_message.__init__(self, cls.id, cls.msgname)
        self._fieldnames = cls.fieldnames
        self._instance_field = cls.instance_field
        self._instance_offset = cls.instance_offset
        self.version = version
        self.min_version = min_version
        self.max_version = max_version
        self.spec_version_hash = spec_version_hash
        self.library_version_hash = library_version_hash

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        """The frame of this message, numbered and addressed by the `MAVLink` object mav."""
        payload = self.unpacker.pack(
            self.version,
            self.min_version,
            self.max_version,
            *self.spec_version_hash[:HASH_LEN],
            *self.library_version_hash[:HASH_LEN],
        )
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


def register(dialect: ModuleType) -> None:
    """Make a pymavlink dialect module (e.g. `pymavlink.dialects.v20.common`) decode
    PROTOCOL_VERSION: its parsers look messages up in the module's `mavlink_map`."""
    dialect.mavlink_map[MAVLINK_MSG_ID_PROTOCOL_VERSION] = MAVLink_protocol_version_message
