"""A fast decoder for the common frame: one whole, unsigned MAVLink 1/2 frame of a message without arrays.

pymavlink's ``MAVLink.decode`` is generic: per frame it copies the buffer for the CRC, recomputes whether
the type has arrays, reorders the fields in a Python loop and scans every field for strings - about 8 us,
which at 20,000 messages per second is 16 % of a core. :func:`decode_frame` does the same steps with what
pymavlink's generated message classes already carry (``unpacker``, ``orders``, ``crc_extra``, the
constructor), planned once per message type, and builds the identical message object (fields, header,
``_msgbuf``, ``_payload``, ``_crc``, ``_signed``).

It only answers when it is sure: for anything else - a message id the dialect does not know, a type with
array fields, a bad CRC, a signed frame, a constructor that refuses the values, ``MAVLINK_IGNORE_CRC`` set
- it returns None and the caller uses pymavlink (tests check the results are identical over the whole
dialect and damaged input).
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable
from typing import Any

from companion.mavlink.dialect import MAVLinkMessage, mavlink

_V2, _V1 = 0xFD, 0xFE
_HEADER_V2 = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, id low, id high
_HEADER_V1 = struct.Struct("<BBBBBB")  # magic, len, seq, sys, comp, id
_CRC = struct.Struct("<H")
# pymavlink's own CRC-16/MCRF4XX (fastcrc's C function, a pymavlink dependency); None: not installed
_mcrf4xx: Callable[[bytes, int], int] | None = getattr(mavlink, "mcrf4xx", None)

# per message id: (class, unpacker, payload size, crc extra byte, field order or None, char field indices);
# only ids of the dialect are cached, so the table is bounded by the dialect's size
_Plan = tuple[type[MAVLinkMessage], struct.Struct, int, bytes, Callable[[Any], Any] | None, tuple[int, ...]]
_plans: dict[int, _Plan | None] = {}


def _plan(msg_id: int) -> _Plan | None:
    cls = mavlink.mavlink_map.get(msg_id)
    if cls is None or sum(cls.lengths) != len(cls.lengths):
        return None  # unknown id (pymavlink makes a MAVLink_unknown) or numeric arrays: pymavlink decodes
    order = list(cls.orders)
    getter = None if order == list(range(len(order))) else operator.itemgetter(*order)
    chars = tuple(i for i, t in enumerate(cls.fieldtypes) if t == "char")
    return cls, cls.unpacker, cls.unpacker.size, bytes([cls.crc_extra]), getter, chars


def decode_frame(data: bytes) -> MAVLinkMessage | None:
    """The message in ``data`` if it is exactly one valid unsigned frame of a plannable type, else None.

    Same result as ``pymavlink.MAVLink.decode(bytearray(data))`` whenever it answers.
    """
    n = len(data)
    crc16 = _mcrf4xx
    if n < 8 or crc16 is None or mavlink.MAVLINK_IGNORE_CRC:
        return None
    magic = data[0]
    if magic == _V2:
        if n != data[1] + 12 or data[2] != 0:
            return None
        _, mlen, incompat, compat, seq, sysid, compid, low, high = _HEADER_V2.unpack_from(data)
        msg_id = low | high << 16
        start = 10
    elif magic == _V1:
        if n != data[1] + 8:
            return None
        _, mlen, seq, sysid, compid, msg_id = _HEADER_V1.unpack_from(data)
        incompat = compat = 0
        start = 6
    else:
        return None
    try:
        plan = _plans[msg_id]
    except KeyError:
        if msg_id not in mavlink.mavlink_map:
            return None  # an id the dialect does not define: never cached (a peer picks 2^24 of them)
        plan = _plans[msg_id] = _plan(msg_id)
    if plan is None:
        return None
    cls, unpacker, size, crc_extra, order, chars = plan
    crc = _CRC.unpack_from(data, n - 2)[0]
    if crc16(crc_extra, crc16(data[1 : n - 2], 0xFFFF)) != crc:
        return None
    payload = data[start : n - 2]
    if len(payload) < size:
        payload += bytes(size - len(payload))  # MAVLink 2 trims trailing zeros
    fields: Any = unpacker.unpack(payload if len(payload) == size else payload[:size])
    if order is not None:
        fields = order(fields)
    if chars:
        fields = list(fields)
        for i in chars:
            fields[i] = fields[i].rstrip(b"\x00")
    try:
        msg = cls(*fields)
    except Exception:  # pymavlink reports it as bad data; let it
        return None
    buf = bytearray(data)
    msg._signed = False
    msg._msgbuf = buf
    msg._payload = buf[6 : n - 2]  # (sic) pymavlink's slice, kept identical
    msg._crc = crc
    msg._header = mavlink.MAVLink_header(msg_id, incompat, compat, mlen, seq, sysid, compid)
    return msg
