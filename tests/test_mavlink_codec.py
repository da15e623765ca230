"""MavCodec: property tests (hypothesis) for round trips, stream splitting, bad input and signing."""

from __future__ import annotations

import itertools
import math
import struct
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mavlink_support import fields_of

from companion.mavlink.codec import MavCodec, PeerCodecs, key_from_passphrase, signing_timestamp
from companion.mavlink.dialect import MAVLinkMessage, mavlink

M = mavlink
MESSAGES: list[type[MAVLinkMessage]] = [
    M.MAVLink_heartbeat_message,
    M.MAVLink_global_position_int_message,
    M.MAVLink_set_position_target_global_int_message,
    M.MAVLink_position_target_global_int_message,
    M.MAVLink_command_long_message,
    M.MAVLink_command_int_message,
    M.MAVLink_command_ack_message,
    M.MAVLink_mission_item_int_message,
    M.MAVLink_param_request_list_message,
    M.MAVLink_param_request_read_message,
    M.MAVLink_param_set_message,
    M.MAVLink_param_value_message,
    M.MAVLink_statustext_message,
    M.MAVLink_named_value_float_message,
    M.MAVLink_timesync_message,
    M.MAVLink_ping_message,
    M.MAVLink_gps_raw_int_message,
    M.MAVLink_attitude_message,
    M.MAVLink_vfr_hud_message,
    M.MAVLink_sys_status_message,
    M.MAVLink_home_position_message,
    M.MAVLink_extended_sys_state_message,
    M.MAVLink_system_time_message,
    M.MAVLink_request_data_stream_message,
    M.MAVLink_autopilot_version_message,
]

def same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


def assert_same_message(sent: MAVLinkMessage, got: MAVLinkMessage) -> None:
    assert got.get_msgId() == sent.get_msgId()
    for name in sent.fieldnames:
        assert same(getattr(sent, name), getattr(got, name)), name


any_message = st.sampled_from(MESSAGES).flatmap(lambda cls: fields_of(cls).map(lambda f: cls(**f)))


@pytest.mark.parametrize("cls", MESSAGES, ids=lambda c: c.msgname)
@given(data=st.data())
def test_pack_parse_round_trip_for_arbitrary_field_values(
    cls: type[MAVLinkMessage], data: st.DataObject
) -> None:
    fields = data.draw(fields_of(cls))
    sysid, compid = data.draw(st.integers(1, 255)), data.draw(st.integers(0, 255))
    tx, rx = MavCodec(sysid, compid), MavCodec(255, 190)
    sent = cls(**fields)
    frame = tx.encode(sent)
    (got,) = rx.decode(frame)
    assert_same_message(sent, got)
    header = got.get_header()
    assert (header.srcSystem, header.srcComponent, header.seq) == (sysid, compid, 0)
    assert rx.stats.messages == 1 and rx.stats.bad_data == 0


def test_sequence_number_advances_and_wraps() -> None:
    tx, rx = MavCodec(3, 1), MavCodec(255, 190)
    hb = M.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)
    seqs = [rx.decode(tx.encode(hb))[0].get_header().seq for _ in range(300)]
    assert seqs == [i % 256 for i in range(300)]
    assert rx.decode(tx.encode_as(hb, 3, 191))[0].get_header().srcComponent == 191
    assert tx.seq == 301 % 256


@given(msgs=st.lists(any_message, min_size=1, max_size=12), cuts=st.lists(st.integers(0, 4000), max_size=30))
def test_frames_split_at_arbitrary_boundaries_parse_the_same(
    msgs: list[MAVLinkMessage], cuts: list[int]
) -> None:
    tx = MavCodec(7, 1)
    stream = b"".join(tx.encode(m) for m in msgs)
    whole = MavCodec(255, 190).decode(stream)
    rx = MavCodec(255, 190)
    bounds = sorted({0, len(stream), *(c for c in cuts if c < len(stream))})
    pieces = [m for a, b in itertools.pairwise(bounds) for m in rx.decode(stream[a:b])]
    assert [bytes(m.get_msgbuf()) for m in pieces] == [bytes(m.get_msgbuf()) for m in whole]
    assert len(pieces) == len(msgs) and rx.stats.bad_data == 0
    for sent, got in zip(msgs, pieces, strict=True):
        assert_same_message(sent, got)


@settings(max_examples=300)
@given(garbage=st.binary(max_size=2000), chunk=st.integers(1, 300))
def test_arbitrary_garbage_never_raises(garbage: bytes, chunk: int) -> None:
    rx = MavCodec(255, 190)
    for i in range(0, len(garbage), chunk):
        rx.decode(garbage[i : i + chunk])
    assert rx.stats.bytes_in == len(garbage)


@given(msgs=st.lists(any_message, min_size=1, max_size=6), junk=st.binary(min_size=1, max_size=300))
def test_garbage_between_frames_is_counted_and_frames_survive(
    msgs: list[MAVLinkMessage], junk: bytes
) -> None:
    junk = junk.replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00")  # no start markers inside the junk
    tx, rx = MavCodec(7, 1), MavCodec(255, 190)
    frames = [tx.encode(m) for m in msgs]
    got = rx.decode(junk + junk.join(frames) + junk)
    assert [bytes(m.get_msgbuf()) for m in got] == frames
    assert rx.stats.bad_data >= 1 and rx.stats.last_error == "Bad prefix"


@given(msgs=st.lists(any_message, min_size=2, max_size=8), data=st.data())
def test_bit_flip_loses_the_hit_frame_only_counted_and_never_invents_one(
    msgs: list[MAVLinkMessage], data: st.DataObject
) -> None:
    tx, rx = MavCodec(7, 1), MavCodec(255, 190)
    frames = [tx.encode(m) for m in msgs]
    hit = data.draw(st.integers(0, len(frames) - 1))
    pos = data.draw(st.integers(0, len(frames[hit]) - 1))
    damaged = bytearray(frames[hit])
    damaged[pos] ^= 1 << data.draw(st.integers(0, 7))
    # Trailing filler: a flipped length byte may make the frame wait for bytes that a stream would bring.
    stream = b"".join(frames[:hit]) + bytes(damaged) + b"".join(frames[hit + 1 :]) + bytes(300)
    got = [bytes(m.get_msgbuf()) for m in rx.decode(stream)]
    assert frames[hit] not in got  # CRC-16 catches every single-bit error
    assert got[:hit] == frames[:hit]
    rest = iter(frames[hit + 1 :])
    assert all(any(g == f for f in rest) for g in got[hit:])  # an in-order subsequence: nothing invented
    assert rx.stats.bad_data + rx.stats.unknown_id >= 1


def test_truncated_frame_is_held_then_completed_or_dropped() -> None:
    tx, rx = MavCodec(7, 1), MavCodec(255, 190)
    frame = tx.encode(M.MAVLink_system_time_message(123, 456))
    assert rx.decode(frame[:-3]) == []
    assert len(rx.decode(frame[-3:])) == 1
    assert rx.decode(frame[:-3]) == []
    rx.reset()  # e.g. the TCP connection dropped mid-frame
    assert len(rx.decode(frame)) == 1 and rx.stats.bad_data == 0


def test_corrupted_length_byte_does_not_swallow_the_next_frames() -> None:
    tx, rx = MavCodec(7, 1), MavCodec(255, 190)
    frames = [tx.encode(M.MAVLink_system_time_message(i, i)) for i in range(1, 31)]
    bad = bytearray(frames[1])
    bad[1] = 200  # claims a 200-byte payload: pymavlink alone would discard the next ~10 frames with it
    stream = frames[0] + bytes(bad) + b"".join(frames[2:])
    got = [m for i in range(0, len(stream), 16) for m in rx.decode(stream[i : i + 16])]
    assert [m.time_unix_usec for m in got] == [1, *range(3, 31)]
    assert rx.stats.bad_data >= 1 and "invalid MAVLink CRC" in rx.stats.by_reason


def test_unknown_message_id_is_counted() -> None:
    tx, rx = MavCodec(7, 1), MavCodec(255, 190)
    frame = bytearray(tx.encode(M.MAVLink_system_time_message(1, 2)))
    frame[7:10] = (0xEEEEEE).to_bytes(3, "little")  # a message id no dialect defines
    assert rx.decode(bytes(frame)) == []
    assert rx.stats.unknown_id == 1


# --- signing ------------------------------------------------------------------------------------------

KEY = key_from_passphrase("relay-companion")
OTHER = key_from_passphrase("somebody else")


@given(msg=any_message)
def test_signed_round_trip(msg: MAVLinkMessage) -> None:
    tx, rx = MavCodec(7, 1, signing_key=KEY), MavCodec(255, 190, signing_key=KEY)
    (got,) = rx.decode(tx.encode(msg))
    assert_same_message(msg, got)
    assert got._signed is True
    assert rx.stats.bad_signature == 0


def test_wrong_key_and_unsigned_are_rejected_and_counted() -> None:
    hb = M.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)
    rx = MavCodec(255, 190, signing_key=KEY)
    assert rx.decode(MavCodec(7, 1, signing_key=OTHER).encode(hb)) == []
    assert rx.decode(MavCodec(8, 1).encode(hb)) == []
    assert rx.stats.bad_signature == 2 and rx.stats.messages == 0
    lenient = MavCodec(
        255, 190, signing_key=KEY, allow_unsigned=lambda msg_id: msg_id == M.MAVLINK_MSG_ID_HEARTBEAT
    )
    assert len(lenient.decode(MavCodec(8, 1).encode(hb))) == 1
    assert (
        lenient.decode(
            MavCodec(8, 1).encode(M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        )
        == []
    )
    assert lenient.stats.bad_signature == 1


def test_replayed_signed_frame_is_rejected() -> None:
    tx, rx = MavCodec(7, 1, signing_key=KEY), MavCodec(255, 190, signing_key=KEY)
    frame = tx.encode(M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    assert len(rx.decode(frame)) == 1
    assert rx.decode(frame) == []
    assert rx.stats.bad_signature == 1


def test_forged_future_timestamp_does_not_lock_out_the_real_sender() -> None:
    hb = M.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)
    forger = MavCodec(7, 1, signing_key=OTHER)
    forger._mav.signing.timestamp = 2**48 - 10  # far future, same (link, system, component) stream
    rx = MavCodec(255, 190, signing_key=KEY)
    assert rx.decode(forger.encode(hb)) == []
    assert len(rx.decode(MavCodec(7, 1, signing_key=KEY).encode(hb))) == 1


def test_signing_timestamp_keeps_up_with_wall_time() -> None:
    tx = MavCodec(7, 1, signing_key=KEY)
    tx._mav.signing.timestamp = signing_timestamp() - 10 * 60 * 100_000  # created ten minutes ago
    frame = tx.encode(M.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3))
    low, high = struct.unpack_from("<IH", frame, len(frame) - 12)
    assert low + (high << 32) >= signing_timestamp() - 100_000  # within a second of now
    assert len(MavCodec(255, 190, signing_key=KEY).decode(frame)) == 1  # a fresh receiver accepts it


def test_signing_key_must_be_32_bytes() -> None:
    with pytest.raises(ValueError, match="32 bytes"):
        MavCodec(1, 1, signing_key=b"short")


# --- per-peer codecs ----------------------------------------------------------------------------------


def test_peer_codecs_keep_partial_frames_apart_and_are_bounded() -> None:
    a, b = MavCodec(1, 1), MavCodec(2, 1)
    fa = a.encode(M.MAVLink_system_time_message(1, 1))
    fb = b.encode(M.MAVLink_system_time_message(2, 2))
    codecs = PeerCodecs(max_peers=2)
    assert codecs.decode(fa[:10], ("10.0.0.1", 1)) == []
    assert codecs.decode(fb[:7], ("10.0.0.2", 1)) == []
    (ma,) = codecs.decode(fa[10:], ("10.0.0.1", 1))
    (mb,) = codecs.decode(fb[7:], ("10.0.0.2", 1))
    assert (ma.get_srcSystem(), mb.get_srcSystem()) == (1, 2)
    codecs.decode(fa, "third")  # evicts the oldest codec; its counters are kept in the totals
    assert codecs.peers() == [("10.0.0.2", 1), "third"]
    assert codecs.totals().messages == 3
