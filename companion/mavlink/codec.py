"""MAVLink 2 codec: pymavlink used only to parse bytes into messages and pack messages into bytes.

A :class:`MavCodec` holds the state of one *logical link*: the parser's partial-frame buffer for incoming
bytes (so use one codec per stream peer: per TCP connection, per UDP source address - :class:`PeerCodecs`
does that bookkeeping), the outgoing sequence number of the local system, and the optional MAVLink 2
signing key. It never raises on bad input: garbage, bad CRCs, bad signatures and unknown message ids are
counted in :class:`CodecStats` and dropped.

Where this differs from bare pymavlink, on purpose:

- ``encode`` advances the sequence number (``msg.pack`` alone does not) and keeps the signing timestamp
  at or after wall time, so a receiver started later does not reject our frames as a stale stream.
- After a frame fails its CRC / flags check, the parser rescans from the byte after its start marker, so a
  corrupted length byte cannot swallow the valid frames behind it (pymavlink discards the whole span).
  Frames with an unknown message id are consumed whole (their CRC cannot be checked without the dialect).
- Signatures are verified *before* the stream's replay timestamp is recorded; pymavlink records first,
  so one forged frame with a far-future timestamp would lock the real sender out.
"""

from __future__ import annotations

import hashlib
import struct
import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from typing import Any

from companion.mavlink.dialect import MAVLinkMessage, mavlink
from companion.mavlink.fastframe import decode_frame

# MAVLink 2 signing timestamps count 10 us units since 2015-01-01 00:00:00 UTC.
_SIGNING_EPOCH_S = 1420070400
_NEW_STREAM_SLACK = 6000 * 1000  # a new stream may start at most 60 s behind our clock (as pymavlink)
_SIGNATURE_TIMESTAMP = struct.Struct("<IH")
MAX_REASONS = 64  # distinct reasons kept per codec; the rest counted as "other"
_RESCAN_REASONS = ("invalid MAVLink CRC", "invalid incompat_flags", "invalid MAVLink message length")


@dataclass(slots=True)
class CodecStats:
    """Counters of what the parser saw (monotonic, never reset by the codec)."""

    messages: int = 0
    bytes_in: int = 0
    bad_data: int = 0  # garbage runs / truncated / bad CRC frames
    bad_signature: int = 0  # signed with another key, replayed, or unsigned while signing is required
    unknown_id: int = 0
    last_error: str = ""
    by_reason: dict[str, int] = field(default_factory=dict)

    def count(self, reason: str) -> None:
        if reason not in self.by_reason and len(self.by_reason) >= MAX_REASONS:
            reason = "other"  # reasons quote what a peer sent (lengths, ids): a bounded table
        self.by_reason[reason] = self.by_reason.get(reason, 0) + 1
        self.last_error = reason

    def add(self, other: CodecStats) -> None:
        """Accumulate ``other`` into this one (for totals over several codecs)."""
        self.messages += other.messages
        self.bytes_in += other.bytes_in
        self.bad_data += other.bad_data
        self.bad_signature += other.bad_signature
        self.unknown_id += other.unknown_id
        for reason, n in other.by_reason.items():
            key = reason if reason in self.by_reason or len(self.by_reason) < MAX_REASONS else "other"
            self.by_reason[key] = self.by_reason.get(key, 0) + n
        if other.last_error:
            self.last_error = other.last_error


def signing_timestamp(now_s: float | None = None) -> int:
    """MAVLink 2 signing timestamp (units of 10 us since 2015-01-01) for wall time ``now_s``."""
    t = time.time() if now_s is None else now_s
    return int((t - _SIGNING_EPOCH_S) * 100_000)


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte signing key MAVProxy/QGC derive from a passphrase (SHA-256 of the text)."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


class _MAVLink(mavlink.MAVLink):  # type: ignore[misc]  # pymavlink is untyped for mypy here
    """pymavlink's parser with the signature checked before the replay timestamp is recorded."""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        signing = self.signing
        expected = hashlib.sha256(bytes(signing.secret_key) + bytes(msgbuf[:-6])).digest()[:6]
        if expected != bytes(msgbuf[-6:]):
            return False
        tlow, thigh = _SIGNATURE_TIMESTAMP.unpack_from(msgbuf, len(msgbuf) - 12)
        timestamp = tlow + (thigh << 32)
        stream = (msgbuf[-13], srcSystem, srcComponent)  # (link id, system, component)
        last = signing.stream_timestamps.get(stream)
        if last is not None:
            if timestamp <= last:
                return False  # replayed or reordered frame
        elif timestamp + _NEW_STREAM_SLACK < signing.timestamp:
            return False  # a "new" stream from more than a minute ago: a replay
        signing.stream_timestamps[stream] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True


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
        stream_table: dict[tuple[int, int, int], int] | None = None,
        timestamp: int | None = None,
    ) -> None:
        self._mav = _MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
        self.stats = CodecStats()
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError("MAVLink 2 signing key must be 32 bytes")
            s = self._mav.signing
            s.secret_key = signing_key
            s.link_id = link_id
            s.sign_outgoing = sign_outgoing
            s.timestamp = max(signing_timestamp(), timestamp or 0)
            if stream_table is not None:  # shared by several codecs: one replay table across links
                s.stream_timestamps = stream_table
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

    @property
    def signing_timestamp(self) -> int:
        """The last signing timestamp used or seen (10 us since 2015-01-01; 0 without a key)."""
        return int(self._mav.signing.timestamp) if self.signing else 0

    def signing_counts(self) -> dict[str, int]:
        """pymavlink's signing counters: ``good`` signatures, ``bad`` (wrong key, replayed, too old),
        ``allowed_unsigned`` (accepted by the allow-list), ``rejected`` (dropped: unsigned or bad)."""
        s = self._mav.signing
        return {
            "good": int(s.goodsig_count),
            "bad": int(s.badsig_count),
            "allowed_unsigned": int(s.unsigned_count),
            "rejected": int(s.reject_count),
        }

    @property
    def seq(self) -> int:
        """The sequence number the next encoded frame will carry (0..255)."""
        return int(self._mav.seq)

    def reset(self) -> None:
        """Forget a partial frame (e.g. after a stream reconnects); counters and signing state stay."""
        self._mav.buf = bytearray()
        self._mav.buf_index = 0
        self._mav.expected_length = mavlink.HEADER_LEN_V1 + 2

    def decode(self, data: bytes) -> list[MAVLinkMessage]:
        """Bytes -> the complete, valid messages they finish; everything else is counted and dropped."""
        st = self.stats
        st.bytes_in += len(data)
        mav = self._mav
        out: list[MAVLinkMessage] = []
        try:
            msg = mav.parse_char(data)
            while msg is not None:
                if isinstance(msg, mavlink.MAVLink_bad_data):
                    self._bad(msg)
                elif isinstance(msg, mavlink.MAVLink_unknown):
                    st.unknown_id += 1
                    st.count("unknown message id")
                else:
                    st.messages += 1
                    out.append(msg)
                msg = mav.parse_char(b"")
        except Exception as exc:  # pymavlink raises assorted types on pathological input
            st.bad_data += 1
            st.count(f"parser: {type(exc).__name__}")
            self.reset()
        return out

    def decode_datagram(self, data: bytes) -> list[MAVLinkMessage]:
        """One datagram (UDP, memory) -> its messages. Frames never span datagrams, so nothing carries over:
        a partial frame before or after is forgotten (a truncated frame cannot swallow the next datagram).

        A datagram that is exactly one whole unsigned frame, on a codec without a signing key, skips the
        byte-stream state machine: :func:`~companion.mavlink.fastframe.decode_frame` (messages without
        arrays) or else pymavlink's frame decoder (``MAVLink.decode``) builds the message. Anything else
        (several frames, garbage, a frame the decoders reject, signing) goes through :meth:`decode`, so
        counters and resync are exactly as there.
        """
        n = len(data)
        if self._mav.signing.secret_key is None and n >= 8:
            head = data[0]
            whole = n == data[1] + 12 and data[2] == 0 if head == 0xFD else head == 0xFE and n == data[1] + 8
            if whole:
                try:
                    msg = decode_frame(data) or self._mav.decode(bytearray(data))
                except Exception:  # a bad CRC, an unpack error: decode() below counts why
                    pass
                else:
                    st = self.stats
                    st.bytes_in += n
                    if isinstance(msg, mavlink.MAVLink_unknown):
                        st.unknown_id += 1
                        st.count("unknown message id")
                        return []
                    st.messages += 1
                    return [msg]
        self.reset()
        out = self.decode(data)
        self.reset()
        return out

    def _bad(self, msg: Any) -> None:
        st = self.stats
        reason = str(getattr(msg, "reason", "bad data"))
        if "signature" in reason.lower() or "unsigned" in reason.lower():
            st.bad_signature += 1
        else:
            st.bad_data += 1
        st.count(reason.split(" in msgID", maxsplit=1)[0].split(" 0x", maxsplit=1)[0][:60])
        data = bytes(msg.data)
        if len(data) > 1 and reason.startswith(_RESCAN_REASONS):
            mav = self._mav  # resync: put back everything after this frame's start marker
            mav.buf = bytearray(data[1:]) + mav.buf[mav.buf_index :]
            mav.buf_index = 0

    def _before_pack(self) -> None:
        s = self._mav.signing
        if s.sign_outgoing and s.secret_key is not None:
            s.timestamp = max(s.timestamp, signing_timestamp())

    def encode(self, msg: MAVLinkMessage) -> bytes:
        """Pack ``msg`` as this codec's system/component with the next sequence number (signed if keyed)."""
        self._before_pack()
        mav = self._mav
        frame = bytes(msg.pack(mav))
        mav.seq = (mav.seq + 1) & 0xFF
        return frame

    def encode_as(self, msg: MAVLinkMessage, system_id: int, component_id: int) -> bytes:
        """Pack on behalf of another component of this system (e.g. a sim vehicle's second component)."""
        mav = self._mav
        saved = mav.srcSystem, mav.srcComponent
        mav.srcSystem, mav.srcComponent = system_id, component_id
        try:
            return self.encode(msg)
        finally:
            mav.srcSystem, mav.srcComponent = saved


class PeerCodecs:
    """One parsing :class:`MavCodec` per remote peer, created on first data (frames may span chunks).

    At most ``max_peers`` codecs are kept; a new peer then replaces the least recently *created* one.
    ``codec_options`` (``signing_key=``, ``allow_unsigned=``) go to every codec.
    """

    def __init__(
        self, system_id: int = 255, component_id: int = 190, *, max_peers: int = 256, **codec_options: Any
    ) -> None:
        self._ids = (system_id, component_id)
        self._options = codec_options
        self._max_peers = max_peers
        self._codecs: dict[Hashable, MavCodec] = {}
        self.retired = CodecStats()  # counters of codecs already evicted or forgotten

    def codec(self, peer: Hashable) -> MavCodec:
        codec = self._codecs.get(peer)
        if codec is None:
            if len(self._codecs) >= self._max_peers:
                self.forget(next(iter(self._codecs)))
            codec = self._codecs[peer] = MavCodec(*self._ids, **self._options)
        return codec

    def decode(self, data: bytes, peer: Hashable) -> list[MAVLinkMessage]:
        codec = self._codecs.get(peer)
        if codec is None:
            codec = self.codec(peer)
        return codec.decode(data)

    def decode_datagram(self, data: bytes, peer: Hashable) -> list[MAVLinkMessage]:
        """:meth:`MavCodec.decode_datagram` with ``peer``'s codec (UDP: nothing carries over)."""
        codec = self._codecs.get(peer)
        if codec is None:
            codec = self.codec(peer)
        return codec.decode_datagram(data)

    def forget(self, peer: Hashable) -> None:
        codec = self._codecs.pop(peer, None)
        if codec is not None:
            self.retired.add(codec.stats)

    def peers(self) -> list[Hashable]:
        return list(self._codecs)

    def totals(self) -> CodecStats:
        total = CodecStats()
        total.add(self.retired)
        for codec in self._codecs.values():
            total.add(codec.stats)
        return total
