# ruff: noqa: RUF012  (pymavlink reads these layout tables as class attributes)
"""PROTOCOL_VERSION (message 300), which pymavlink's generated dialects leave out.

MAVLink's minimal.xml defines PROTOCOL_VERSION (the answer to MAV_CMD_REQUEST_PROTOCOL_VERSION
and to MAV_CMD_REQUEST_MESSAGE 300: which MAVLink versions a system speaks), but pymavlink
2.4 generates no class for it, so neither its parser nor `fleet_wire.decoder` would take such
a frame for a message. This module defines the class from the XML definition (uint16 version,
min_version, max_version; uint8[8] spec_version_hash, library_version_hash; CRC_EXTRA 217,
22 bytes, as mavlink's C headers) and registers it in the dialect `fleet_wire.mavlink.mav`,
once, on import: `fleet_wire.decoder` imports it before building its layouts, so every
reader of the fleet (and pymavlink's parser in the same process) decodes it.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Any

from pymavlink.dialects.v20 import common as _mav

MAVLINK_MSG_ID_PROTOCOL_VERSION = 300


class MAVLink_protocol_version_message(_mav.MAVLink_message):  # type: ignore[misc]  # noqa: N801
    """Version and capability of the protocol (minimal.xml, message 300)."""

    id = MAVLINK_MSG_ID_PROTOCOL_VERSION
    msgname = "PROTOCOL_VERSION"
    fieldnames = [
        "version",
        "min_version",
        "max_version",
        "spec_version_hash",
        "library_version_hash",
    ]
    ordered_fieldnames = fieldnames
    fieldtypes = ["uint16_t", "uint16_t", "uint16_t", "uint8_t", "uint8_t"]
    fielddisplays_by_name: dict[str, str] = {}
    fieldenums_by_name: dict[str, str] = {}
    fieldunits_by_name: dict[str, str] = {}
    native_format = bytearray(b"<HHHBB")
    orders = [0, 1, 2, 3, 4]
    lengths = [1, 1, 1, 8, 8]
    array_lengths = [0, 0, 0, 8, 8]
    crc_extra = 217
    unpacker = struct.Struct("<HHH8B8B")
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
        _mav.MAVLink_message.__init__(self, self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field = self.instance_field
        self._instance_offset = self.instance_offset
        self.version = version
        self.min_version = min_version
        self.max_version = max_version
        self.spec_version_hash = spec_version_hash
        self.library_version_hash = library_version_hash

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(
            self.version,
            self.min_version,
            self.max_version,
            *self.spec_version_hash,
            *self.library_version_hash,
        )
        packed: bytes = self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)
        return packed


if MAVLINK_MSG_ID_PROTOCOL_VERSION not in _mav.mavlink_map:
    _mav.mavlink_map[MAVLINK_MSG_ID_PROTOCOL_VERSION] = MAVLink_protocol_version_message
    _mav.MAVLINK_MSG_ID_PROTOCOL_VERSION = MAVLINK_MSG_ID_PROTOCOL_VERSION
    _mav.MAVLink_protocol_version_message = MAVLink_protocol_version_message
