"""MAVLink 2 codec: pymavlink used only to parse bytes into messages and pack messages into bytes.

A :class:`MavCodec` holds the state of one *logical link*: the parser's partial-frame buffer for incoming
bytes (so use one codec per stream peer: per TCP connection, per UDP source address), the outgoing sequence
number of the local system, and the optional MAVLink 2 signing key. It never raises on bad input: garbage,
bad CRCs, bad signatures and unknown message ids are counted in :class:`CodecStats` and dropped.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from companion.mavlink.dialect import MAVLinkMessage, mavlink

# MAVLink 2 signing timestamps count 10 us units since 2015-01-01 00:00:00 UTC.
_SIGNING_EPOCH_S = 1420070400


@dataclass(slots=True)
class CodecStats:
    """Counters of what the parser saw (monotonic, never reset by the codec)."""

    messages: int = 0
    bytes_in: int = 0
    bad_data: int = 0  # garbage / truncated / bad CRC frames
    bad_signature: int = 0  # signed with another key, or unsigned while signing is required
    unknown_id: int = 0
    last_error: str = ""
    by_reason: dict[str, int] = field(default_factory=dict)

    def count(self, reason: str) -> None:
        self.by_reason[reason] = self.by_reason.get(reason, 0) + 1
        self.last_error = reason


def signing_timestamp(now_s: float | None = None) -> int:
    """MAVLink 2 signing timestamp (units of 10 us since 2015-01-01) for wall time ``now_s``."""
    t = time.time() if now_s is None else now_s
    return int((t - _SIGNING_EPOCH_S) * 100_000)


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte signing key MAVProxy/QGC derive from a passphrase (SHA-256 of the text)."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


class MavCodec:
    """Parse and pack MAVLink 2 for one local system/component on one logical link.

    ``signing_key``: 32 bytes. With a key, outgoing frames are signed when ``sign_outgoing`` is true and
    incoming frames must carry a valid signature; unsigned incoming frames pass only if ``allow_unsigned``
    (called with the message id) returns True.
    """

    def __init__(
        self,
        system_id: int,
        component_id: int,
        *,
        signing_key: bytes | None = None,
        sign_outgoing: bool = True,
        link_id: int = 0,
        allow_unsigned: Callable[[int], bool] | None = None,
    ) -> None:
        self._mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
        self.stats = CodecStats()
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError("MAVLink 2 signing key must be 32 bytes")
            s = self._mav.signing
            s.secret_key = signing_key
            s.link_id = link_id
            s.sign_outgoing = sign_outgoing
            s.timestamp = signing_timestamp()
            if allow_unsigned is not None:
                s.allow_unsigned_callback = lambda _mav, msg_id: bool(allow_unsigned(msg_id))

    @property
    def system_id(self) -> int:
        return int(self._mav.srcSystem)

    @property
    def component_id(self) -> int:
        return int(self._mav.srcComponent)

    @property
    def signing(self) -> bool:
        return self._mav.signing.secret_key is not None

    def decode(self, data: bytes) -> list[MAVLinkMessage]:
        """Bytes -> the complete, valid messages they finish; everything else is counted and dropped."""
        self.stats.bytes_in += len(data)
        try:
            parsed = self._mav.parse_buffer(data)
        except Exception as exc:  # pymavlink raises assorted types on pathological input
            self.stats.bad_data += 1
            self.stats.count(f"parser: {type(exc).__name__}")
            self._mav.buf = bytearray()
            self._mav.buf_index = 0
            return []
        if not parsed:
            return []
        out: list[MAVLinkMessage] = []
        for msg in parsed:
            if isinstance(msg, mavlink.MAVLink_bad_data):
                reason = str(getattr(msg, "reason", "bad data"))
                if "signature" in reason.lower() or "unsigned" in reason.lower():
                    self.stats.bad_signature += 1
                else:
                    self.stats.bad_data += 1
                self.stats.count(reason.split(" in msgID", maxsplit=1)[0][:60])
            elif isinstance(msg, mavlink.MAVLink_unknown):
                self.stats.unknown_id += 1
                self.stats.count("unknown message id")
            else:
                self.stats.messages += 1
                out.append(msg)
        return out

    def encode(self, msg: MAVLinkMessage) -> bytes:
        """Pack ``msg`` as this codec's system/component with the next sequence number (signed if keyed)."""
        return bytes(msg.pack(self._mav))

    def encode_as(self, msg: MAVLinkMessage, system_id: int, component_id: int) -> bytes:
        """Pack on behalf of another component of this system (e.g. a sim vehicle's second component)."""
        mav = self._mav
        saved = mav.srcSystem, mav.srcComponent
        mav.srcSystem, mav.srcComponent = system_id, component_id
        try:
            return bytes(msg.pack(mav))
        finally:
            mav.srcSystem, mav.srcComponent = saved
