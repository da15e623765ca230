"""PROTOCOL_VERSION (id 300, common.xml), which pymavlink's generated dialects do not carry.

A GCS asks for it (``MAV_CMD_REQUEST_MESSAGE`` 300 or ``MAV_CMD_REQUEST_PROTOCOL_VERSION``) to learn that a
component speaks MAVLink 2; QGroundControl's C library decodes it. Fields (wire order): ``version``,
``min_version``, ``max_version`` (uint16, 100 x major + minor), ``spec_version_hash`` and
``library_version_hash`` (uint8[8], the first 8 bytes of the git hashes; zero = unknown). CRC extra 217.
"""

from __future__ import annotations

import struct

from companion.mavlink.dialect import mavlink as mav

MSG_ID = 300
CRC_EXTRA = 217
_PACK = struct.Struct("<HHH8s8s")


class ProtocolVersionMessage(mav.MAVLink_message):  # type: ignore[misc]  # pymavlink is untyped
    """PROTOCOL_VERSION, packable by a pymavlink ``MAVLink`` instance like the generated messages."""

    id = MSG_ID
    msgname = "PROTOCOL_VERSION"
    fieldnames = ("version", "min_version", "max_version", "spec_version_hash", "library_version_hash")
    crc_extra = CRC_EXTRA

    def __init__(self, version: int, min_version: int, max_version: int) -> None:
        mav.MAVLink_message.__init__(self, MSG_ID, "PROTOCOL_VERSION")
        self._fieldnames = list(self.fieldnames)
        self.version = version
        self.min_version = min_version
        self.max_version = max_version
        self.spec_version_hash = bytes(8)
        self.library_version_hash = bytes(8)

    def pack(self, mav_obj: object, force_mavlink1: bool = False) -> bytes:
        payload = _PACK.pack(
            self.version,
            self.min_version,
            self.max_version,
            self.spec_version_hash,
            self.library_version_hash,
        )
        return bytes(self._pack(mav_obj, CRC_EXTRA, payload, force_mavlink1=force_mavlink1))


def protocol_version_message() -> ProtocolVersionMessage:
    """MAVLink 2.0 only (the companion never sends MAVLink 1)."""
    return ProtocolVersionMessage(200, 200, 200)


def unpack(payload: bytes) -> tuple[int, int, int]:
    """(version, min, max) from a received payload (MAVLink 2 trims trailing zeros: pad them back)."""
    v, lo, hi, _s, _l = _PACK.unpack(payload.ljust(_PACK.size, b"\x00"))
    return int(v), int(lo), int(hi)
