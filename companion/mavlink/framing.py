"""A MAVLink frame's length from its header alone (no CRC check): what the receive budget and the MAVSDK
gate use to split a datagram into frames without decoding it."""

from __future__ import annotations

V2_MAGIC, V1_MAGIC = 0xFD, 0xFE


def frame_size(data: bytes, i: int = 0) -> int | None:
    """Bytes of the frame starting at ``data[i]`` by its header (v2 unsigned / signed, v1); None when the
    byte there is no MAVLink magic or the header is cut short."""
    if i + 3 > len(data):
        return None
    magic = data[i]
    if magic == V2_MAGIC:
        return data[i + 1] + (25 if data[i + 2] & 0x01 else 12)
    if magic == V1_MAGIC:
        return data[i + 1] + 8
    return None
