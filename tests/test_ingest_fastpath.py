"""The ingest hot path: one-frame datagram decoding, batched UDP reads, the send FIFO, the service's receive.

Every fast path here must give exactly what the general path gives: the datagram decoder is checked against
the stream parser (message fields, header, raw bytes, counters) over every message of the dialect and over
damaged input; the batched UDP reader against plain sockets.
"""

from __future__ import annotations

import asyncio
import math
import socket
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mavlink_support import fields_of, wait_for

from companion.mavlink.codec import MavCodec, PeerCodecs
from companion.mavlink.dialect import MAVLinkMessage, mavlink
from companion.mavlink.endpoints import Address, UdpInEndpoint, UdpOutEndpoint, open_endpoint
from companion.mavlink.fastframe import decode_frame

M = mavlink
ALL_TYPES: list[type[MAVLinkMessage]] = sorted(M.mavlink_map.values(), key=lambda c: c.id)


def message_of(cls: type[MAVLinkMessage]) -> st.SearchStrategy[MAVLinkMessage]:
    """Arbitrary field values for ``cls``, small values common (MAVLink 2 truncates trailing zero bytes)."""
    return fields_of(cls, zeros=True).map(lambda f: cls(**f))


any_message = st.sampled_from(ALL_TYPES).flatmap(message_of)


def frame_of(msg: MAVLinkMessage, sysid: int = 7, v1: bool = False) -> bytes:
    if v1:
        mav = M.MAVLink(None, srcSystem=sysid, srcComponent=1)
        return bytes(msg.pack(mav, force_mavlink1=True))
    return MavCodec(sysid, 1).encode(msg)


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


def assert_identical(a: MAVLinkMessage, b: MAVLinkMessage) -> None:
    """Same type, header, raw bytes, payload, CRC, signing flag and every attribute (NaN == NaN)."""
    assert type(a) is type(b)
    assert vars(a.get_header()) == vars(b.get_header())
    assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
    assert a.get_payload() == b.get_payload() and a.get_crc() == b.get_crc()
    assert a.get_signed() == b.get_signed()
    va, vb = vars(a), vars(b)
    assert va.keys() == vb.keys()
    for name in va:
        if name != "_header":
            assert type(va[name]) is type(vb[name]), name
            assert _same(va[name], vb[name]), name


def stats_of(c: MavCodec) -> tuple[Any, ...]:
    s = c.stats
    return (s.messages, s.bytes_in, s.bad_data, s.bad_signature, s.unknown_id, s.last_error, s.by_reason)


def check_datagrams(datagrams: list[bytes]) -> None:
    """decode_datagram on one codec == decode + reset on another, datagram by datagram."""
    fast, ref = MavCodec(255, 190), MavCodec(255, 190)
    for d in datagrams:
        got = fast.decode_datagram(d)
        want = ref.decode(d)
        ref.reset()
        assert len(got) == len(want)
        for a, b in zip(got, want, strict=True):
            assert_identical(a, b)
        assert stats_of(fast) == stats_of(ref)


# --- the one-frame datagram decoder ---------------------------------------------------------------


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda c: c.msgname)
@settings(max_examples=5, deadline=None)
@given(data=st.data())
def test_datagram_decoder_equals_the_stream_parser_for_every_message(
    cls: type[MAVLinkMessage], data: st.DataObject
) -> None:
    msg = data.draw(message_of(cls))
    frames = [frame_of(msg)]
    if cls.id < 256:
        frames.append(frame_of(msg, v1=True))
    check_datagrams(frames)
    for f in frames:
        fast = decode_frame(f)
        if sum(cls.lengths) == len(cls.lengths):  # no arrays: the fast decoder answers, as pymavlink does
            assert fast is not None
            assert_identical(fast, M.MAVLink(None).decode(bytearray(f)))
        else:
            assert fast is None


_damage = st.sampled_from(["flip", "truncate", "extend", "garbage_before", "garbage_after", "two", "random"])


@settings(max_examples=300, deadline=None)
@given(msgs=st.lists(any_message, min_size=1, max_size=4), how=st.lists(_damage, min_size=1, max_size=4),
       where=st.integers(0, 10_000), junk=st.binary(min_size=1, max_size=40))  # fmt: skip
def test_datagram_decoder_equals_the_stream_parser_on_damaged_datagrams(
    msgs: list[MAVLinkMessage], how: list[str], where: int, junk: bytes
) -> None:
    out: list[bytes] = []
    for msg, kind in zip(msgs, how * 4, strict=False):
        f = frame_of(msg)
        i = where % len(f)
        if kind == "flip":
            f = f[:i] + bytes([f[i] ^ 0x5A]) + f[i + 1 :]
        elif kind == "truncate":
            f = f[:i]
        elif kind == "extend":
            f = f + junk
        elif kind == "garbage_before":
            f = junk + f
        elif kind == "garbage_after":
            f = f + b"\xfd" + junk
        elif kind == "two":
            f = f + frame_of(msg, sysid=9)
        else:
            f = junk
        out.append(f)
        out.append(frame_of(msg))  # a clean frame after each damaged one: nothing may carry over
        fast = decode_frame(f)
        if fast is not None:  # it answered: then pymavlink accepts the frame and decodes the same message
            assert_identical(fast, M.MAVLink(None).decode(bytearray(f)))
    check_datagrams(out)


def test_datagram_decoder_unknown_id_and_signing_take_the_general_path() -> None:
    hb = M.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)
    f = bytearray(frame_of(hb))
    f[7:10] = (0x0ABCDE).to_bytes(3, "little")  # a message id this dialect does not have
    check_datagrams([bytes(f), frame_of(hb)])
    # a sender with a newer dialect: extension bytes this dialect does not know (decoded and ignored)
    gpi = frame_of(M.MAVLink_global_position_int_message(1, 2, 3, 4, 5, 6, 7, 8, 0x0909))  # no zeros to trim
    longer = bytearray(gpi[:-2]) + b"\x01\x02\x03"
    longer[1] += 3
    crc = M.x25crc(bytes(longer[1:]) + bytes([M.MAVLink_global_position_int_message.crc_extra])).crc
    longer += crc.to_bytes(2, "little")
    fast = decode_frame(bytes(longer))
    assert fast is not None and fast.hdg == 0x0909
    assert_identical(fast, M.MAVLink(None).decode(bytearray(longer)))
    check_datagrams([bytes(longer)])
    key = bytes(range(32))
    tx = MavCodec(3, 1, signing_key=key)
    rx_fast, rx_ref = MavCodec(255, 190, signing_key=key), MavCodec(255, 190, signing_key=key)
    frames = [tx.encode(hb) for _ in range(3)]
    frames.append(frames[0])  # a replay: rejected by both
    frames.append(frame_of(hb))  # unsigned: rejected by both
    for d in frames:
        got, want = rx_fast.decode_datagram(d), rx_ref.decode(d)
        rx_ref.reset()
        assert [m.get_header().seq for m in got] == [m.get_header().seq for m in want]
    assert stats_of(rx_fast) == stats_of(rx_ref)
    assert rx_fast.stats.messages == 3 and rx_fast.stats.bad_signature == 2


def test_peer_codecs_decode_datagram_keeps_one_codec_per_peer() -> None:
    codecs = PeerCodecs(255, 190)
    hb = frame_of(M.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3))
    assert len(codecs.decode_datagram(hb[:10], "a")) == 0  # truncated: forgotten, not kept
    assert len(codecs.decode_datagram(hb, "a")) == 1
    assert len(codecs.decode_datagram(hb + hb, "b")) == 2
    assert codecs.peers() == ["a", "b"] and codecs.totals().messages == 3


# --- batched UDP reads -------------------------------------------------------------------------------


@pytest.mark.parametrize("max_batch", [1, 7, 256])
async def test_udpin_reads_a_burst_in_order_from_several_peers(max_batch: int) -> None:
    got: list[tuple[bytes, Address]] = []
    server = await open_endpoint("udpin:127.0.0.1:0", lambda d, p: got.append((d, p)), max_batch=max_batch)
    assert isinstance(server, UdpInEndpoint) and server.local_address is not None
    senders = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3)]
    try:
        for s in senders:
            s.connect(server.local_address)
        n = 300
        for i in range(n):  # blocking sends while the loop is not reading: a backlog of 900 datagrams
            senders[i % 3].send(b"%d" % i)
        await wait_for(lambda: len(got) == n, timeout_s=3.0)
        assert [int(d) for d, _ in got] == list(range(n))
        names = [s.getsockname() for s in senders]
        assert [p for _, p in got[:3]] == names
        assert server.peers() == names
        assert server.stats.rx_datagrams == n
        assert server.stats.rx_bytes == sum(len(d) for d, _ in got)
    finally:
        for s in senders:
            s.close()
        await server.close()


async def test_a_readiness_event_stops_at_its_time_bound_and_the_rest_follows_in_order() -> None:
    got: list[bytes] = []
    ticks = 0

    def sink(d: bytes, _p: Address) -> None:
        got.append(d)

    server = await open_endpoint("udpin:127.0.0.1:0", sink, max_wake_s=0.0)  # every check is past it
    assert isinstance(server, UdpInEndpoint) and server.local_address is not None
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.connect(server.local_address)
        n = 200
        for i in range(n):
            s.send(b"%d" % i)

        async def ticker() -> None:  # a timer between the passes: the loop was not held by one reader
            nonlocal ticks
            while len(got) < n:
                ticks += 1
                await asyncio.sleep(0)

        task = asyncio.create_task(ticker())
        await wait_for(lambda: len(got) == n, timeout_s=10.0)
        task.cancel()
    assert [int(d) for d in got] == list(range(n))
    assert server.stats.wake_bounded >= n // 16 - 1  # 15 datagrams a pass
    assert ticks >= server.stats.wake_bounded // 2
    await server.close()


async def test_close_with_datagrams_waiting_delivers_none_of_them() -> None:
    got: list[bytes] = []
    server = await open_endpoint("udpin:127.0.0.1:0", lambda d, p: got.append(d))
    assert isinstance(server, UdpInEndpoint) and server.local_address is not None
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for i in range(5):
            s.sendto(b"%d" % i, server.local_address)  # queued in the kernel; the loop has not run yet
        await server.close()
        await asyncio.sleep(0.05)
    assert got == [] and server.stats.rx_datagrams == 0
    assert not server.send(b"x", ("127.0.0.1", 9)) and server.stats.tx_dropped == 1
    await server.close()  # idempotent


def test_bad_batch_size_is_refused_naming_the_url() -> None:
    from companion.errors import EndpointError
    from companion.mavlink.endpoints import create_endpoint

    with pytest.raises(EndpointError, match=r"udpin:127\.0\.0\.1:0: max_batch must be >= 1"):
        create_endpoint("udpin:127.0.0.1:0", max_batch=0)


# --- the send FIFO -----------------------------------------------------------------------------------


class StallingSocket:
    """A real socket whose first ``stall`` sends say 'would block' (a full kernel buffer on demand)."""

    def __init__(self, sock: socket.socket, stall: int) -> None:
        self.sock = sock
        self.stall = stall

    def _maybe_stall(self) -> None:
        if self.stall > 0:
            self.stall -= 1
            raise BlockingIOError

    def send(self, data: bytes) -> int:
        self._maybe_stall()
        return self.sock.send(data)

    def sendto(self, data: bytes, addr: Any) -> int:
        self._maybe_stall()
        return self.sock.sendto(data, addr)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.sock, name)


async def test_udpout_queues_when_the_kernel_would_block_and_flushes_in_order() -> None:
    got: list[bytes] = []
    server = await open_endpoint("udpin:127.0.0.1:0", lambda d, p: got.append(d))
    assert isinstance(server, UdpInEndpoint) and server.local_address is not None
    client = await open_endpoint(f"udpout:127.0.0.1:{server.local_address[1]}", lambda d, p: None,
                                 max_tx_buffer_bytes=10)  # fmt: skip
    assert isinstance(client, UdpOutEndpoint)
    real = client._sock
    assert real is not None
    client._sock = StallingSocket(real, stall=2)  # type: ignore[assignment]
    try:
        assert client.send(b"aaaa")  # would block: queued (4 bytes)
        assert client.send(b"bbbb")  # behind it, in order (8 bytes)
        assert not client.send(b"cccc")  # 12 bytes > 10: dropped, newest first
        assert client.stats.tx_dropped == 1 and client.stats.tx_datagrams == 2
        # flushed when writable (the second try stalls once more)
        await wait_for(lambda: len(got) == 2, timeout_s=3.0)
        assert got == [b"aaaa", b"bbbb"]
        assert client.send(b"dddd")  # the FIFO is empty again: straight to the socket
        await wait_for(lambda: len(got) == 3, timeout_s=3.0)
        assert got[-1] == b"dddd" and client.stats.tx_datagrams == 3
    finally:
        client._sock = real
        await client.close()
        await server.close()


async def test_udpin_send_error_is_counted_not_raised() -> None:
    server = await open_endpoint("udpin:127.0.0.1:0", lambda d, p: None)
    try:
        assert not server.send(b"x", ("255.255.255.255", 9))  # EACCES: broadcast without SO_BROADCAST
        assert server.stats.errors == 1 and server.stats.tx_dropped == 1
        assert server.stats.last_error
    finally:
        await server.close()
