"""tlog writer and reader: round trip, pymavlink compatibility, flush policy, crash leftovers."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from companion.errors import InputError
from companion.mavlink.codec import MavCodec, key_from_passphrase
from companion.mavlink.dialect import MAVLinkMessage, mavlink
from companion.mavlink.tlog import TlogWriter, read_tlog, unsigned_frame

T0 = 1_700_000_000.0  # a plausible wall-clock epoch time [s]


def sample_messages() -> list[MAVLinkMessage]:
    return [
        mavlink.MAVLink_heartbeat_message(1, 3, 81, 4, 4, 3),
        mavlink.MAVLink_global_position_int_message(
            1000, 473977420, 85455940, 500000, 20000, 100, -50, 10, 9000
        ),
        mavlink.MAVLink_statustext_message(6, b"relay: plan updated"),
        mavlink.MAVLink_named_value_float_message(1234, b"p_conn", 0.875),
        mavlink.MAVLink_set_position_target_global_int_message(
            5, 2, 1, 6, 0b110111111000, 473977000, 85455000, 120.0, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        mavlink.MAVLink_command_ack_message(176, 0),
    ]


def write_sample(path: Path, codec: MavCodec | None = None, repeat: int = 5) -> list[tuple[float, bytes]]:
    codec = codec or MavCodec(1, 1)
    written: list[tuple[float, bytes]] = []
    with TlogWriter(path) as w:
        for k in range(repeat):
            for j, msg in enumerate(sample_messages()):
                t = T0 + k + j * 0.125
                frame = codec.encode(msg)
                w.write(frame, t)
                written.append((t, frame))
    return written


def test_round_trip_preserves_frames_and_timestamps(tmp_path: Path) -> None:
    path = tmp_path / "flight.tlog"
    written = write_sample(path)
    reader = read_tlog(path)
    got = [(t, bytes(m.get_msgbuf())) for t, m in reader]
    assert got == written
    assert reader.stats.records == len(written) and not reader.stats.truncated
    assert path.stat().st_size == sum(8 + len(f) for _, f in written)


def test_pymavlink_reads_our_tlog_like_mavlogdump(tmp_path: Path) -> None:
    path = tmp_path / "flight.tlog"
    written = write_sample(path, MavCodec(1, 1, signing_key=key_from_passphrase("k")))
    mlog = mavutil.mavlink_connection(str(path))
    seen = []
    while True:  # mavlogdump's loop
        m = mlog.recv_match()
        if m is None:
            break
        if m.get_type() != "BAD_DATA":
            seen.append((round(m._timestamp, 6), bytes(m.get_msgbuf())))
    mlog.close()
    # signatures are stripped from logs (the signing spec); the frames are otherwise the same, valid ones
    assert seen == [(round(t, 6), unsigned_frame(f)) for t, f in written]
    assert all(f[2] & 0x01 for _, f in written) and not any(f[2] & 0x01 for _, f in seen)
    ours = [m for _, m in read_tlog(path)]
    assert [m.get_type() for m in ours][:6] == [m.get_type() for m in sample_messages()]
    assert ours[2].text == "relay: plan updated" and ours[3].value == pytest.approx(0.875)


def test_truncated_last_record_does_not_prevent_reading_the_rest(tmp_path: Path) -> None:
    path = tmp_path / "crash.tlog"
    written = write_sample(path)
    full = path.read_bytes()
    for cut in (3, 8 + 4, len(written[-1][1])):  # inside the frame, inside its header, in the timestamp
        path.write_bytes(full[: len(full) - cut])
        reader = read_tlog(path)
        got = [bytes(m.get_msgbuf()) for _, m in reader]
        assert got == [f for _, f in written[:-1]]
        assert reader.stats.truncated


def test_damaged_record_in_the_middle_is_skipped(tmp_path: Path) -> None:
    path = tmp_path / "damaged.tlog"
    written = write_sample(path)
    data = bytearray(path.read_bytes())
    offset = sum(8 + len(f) for _, f in written[:7])
    data[offset + 8 + 5] ^= 0x40  # one bit of record 7's frame
    data[offset + 8 + 1] ^= 0x10  # and its length byte
    path.write_bytes(bytes(data))
    reader = read_tlog(path)
    got = [bytes(m.get_msgbuf()) for _, m in reader]
    assert got == [f for i, (_, f) in enumerate(written) if i != 7]
    assert reader.stats.skipped_bytes > 0


def test_flush_interval_puts_an_abandoned_record_on_disk(tmp_path: Path) -> None:
    path = tmp_path / "abandoned.tlog"
    w = TlogWriter(path, flush_interval_s=0.2)
    w.write(MavCodec(1, 1).encode(sample_messages()[1]), T0)
    assert path.stat().st_size == 0  # buffered, not yet written
    time.sleep(0.5)  # no close, no further write: the timer flushes
    assert path.stat().st_size > 0
    assert [m.get_type() for _, m in read_tlog(path)] == ["GLOBAL_POSITION_INT"]
    w.close()  # only so the test leaks no file descriptor


async def test_flush_interval_on_the_event_loop(tmp_path: Path) -> None:
    path = tmp_path / "loop.tlog"
    w = TlogWriter(path, flush_interval_s=0.1)
    w.write(MavCodec(1, 1).encode(sample_messages()[0]), T0)
    assert path.stat().st_size == 0
    await asyncio.sleep(0.3)
    assert [m.get_type() for _, m in read_tlog(path)] == ["HEARTBEAT"]
    assert w.stats.flushes == 1
    w.close()


def test_killed_process_loses_at_most_the_last_flush_interval(tmp_path: Path) -> None:
    path = tmp_path / "killed.tlog"
    script = f"""
import sys, time
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import mavlink
from companion.mavlink.tlog import TlogWriter
w = TlogWriter({str(path)!r})  # default policy: 1 s
w.write(MavCodec(1, 1).encode(mavlink.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3)))
print("written", flush=True)
time.sleep(60)
"""
    with subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True) as proc:
        try:
            assert proc.stdout is not None and proc.stdout.readline().strip() == "written"
            time.sleep(1.5)
        finally:
            proc.kill()  # SIGKILL: no close(), no atexit, nothing
    assert [m.get_type() for _, m in read_tlog(path)] == ["HEARTBEAT"]


def test_buffer_bound_flushes_at_once_and_writes_after_close_are_counted(tmp_path: Path) -> None:
    path = tmp_path / "big.tlog"
    frame = MavCodec(1, 1).encode(sample_messages()[1])
    w = TlogWriter(path, max_buffer_bytes=1000, flush_interval_s=60.0)
    for _ in range(40):
        w.write(frame, T0)
    assert 0 < path.stat().st_size < 40 * (8 + len(frame))  # flushed by size, not by the 60 s timer
    w.close()
    w.close()
    w.write(frame, T0)
    assert w.stats.dropped == 1 and w.stats.records == 40
    assert sum(1 for _ in read_tlog(path)) == 40


def test_open_errors_name_the_path(tmp_path: Path) -> None:
    missing_dir = tmp_path / "no" / "such" / "dir" / "x.tlog"
    with pytest.raises(InputError, match=r"x\.tlog: cannot open tlog for writing: No such file or directory"):
        TlogWriter(missing_dir)
    with pytest.raises(InputError, match="no such tlog file"):
        read_tlog(tmp_path / "absent.tlog")
    unreadable = tmp_path / "locked.tlog"
    unreadable.write_bytes(b"")
    os.chmod(unreadable, 0)
    if os.access(unreadable, os.R_OK):  # running as root: permissions do not apply
        return
    with pytest.raises(InputError, match="Permission denied"):
        list(read_tlog(unreadable))


def test_an_existing_tlog_is_never_overwritten_silently(tmp_path: Path) -> None:
    path = tmp_path / "flight.tlog"
    write_sample(path)
    size = path.stat().st_size
    with pytest.raises(InputError, match="exists"):
        TlogWriter(path)
    assert path.stat().st_size == size  # untouched
    with TlogWriter(path, overwrite=True) as w:  # --force
        w.write(MavCodec(1, 1).encode(sample_messages()[0]), T0)
    assert path.stat().st_size < size
    with TlogWriter(path, append=True) as w:
        w.write(MavCodec(1, 1).encode(sample_messages()[0]), T0 + 1)
    assert len(list(read_tlog(path))) == 2


def test_stamps_never_step_back(tmp_path: Path) -> None:
    """Within a flush the records go out in stamp order with their own stamps (a frame received in a
    datagram with others is logged after what its processing sent); across a flush an older record gets
    the last written stamp (counted)."""
    path = tmp_path / "f.tlog"
    codec = MavCodec(1, 1)
    stamps = [T0, T0 + 0.5, T0 + 0.469, T0 + 0.6, T0 + 0.1, T0 + 2.0]
    w = TlogWriter(path, flush_interval_s=60.0)
    for t in stamps:
        w.write(codec.encode(sample_messages()[0]), t)
    w.flush()
    w.write(codec.encode(sample_messages()[0]), T0 + 1.0)  # older than what is on disk
    w.close()
    got = [round(t - T0, 6) for t, _ in read_tlog(path)]
    assert got == [0.0, 0.1, 0.469, 0.5, 0.6, 2.0, 2.0]
    assert w.stats.clock_held == 1


def test_a_record_logged_after_the_last_keeps_its_place(tmp_path: Path) -> None:
    """``write_after_last``: stamped as the record logged just before it, so the stamp-order sort keeps it
    right there - after a frame of a datagram and before the next frame of the same datagram (same stamp),
    before what the handling sent later; with nothing logged yet, stamped now."""
    path = tmp_path / "f.tlog"
    codec = MavCodec(1, 1)
    hb, gpi, text = (codec.encode(m) for m in sample_messages()[:3])
    mark = MavCodec(1, 191).encode(mavlink.MAVLink_debug_vect_message(b"mark", 1, 0.0, 1.0, 0.0))
    w = TlogWriter(path, flush_interval_s=60.0, now=lambda: T0 - 5.0)
    w.write_after_last(mark)  # nothing logged yet: now
    w.write(hb, T0 + 0.5)  # one datagram of two frames, both stamped at its arrival
    w.write_after_last(mark)  # what handling the first frame did
    w.write(gpi, T0 + 0.5)
    w.write(text, T0 + 0.7)  # sent later
    w.flush()
    w.write_after_last(mark)  # after a flush: still the last record's stamp
    w.close()
    got = [(round(t - T0, 6), m.get_type()) for t, m in read_tlog(path)]
    assert got == [(-5.0, "DEBUG_VECT"), (0.5, "HEARTBEAT"), (0.5, "DEBUG_VECT"),
                   (0.5, "GLOBAL_POSITION_INT"), (0.7, "STATUSTEXT"), (0.7, "DEBUG_VECT")]  # fmt: skip
    assert w.stats.clock_held == 0


def test_setup_signing_is_never_logged_and_signatures_are_stripped(tmp_path: Path) -> None:
    path = tmp_path / "s.tlog"
    signed = MavCodec(1, 1, signing_key=key_from_passphrase("secret"))
    setup = mavlink.MAVLink_setup_signing_message(1, 1, list(b"K" * 32), 123)
    with TlogWriter(path) as w:
        w.write(signed.encode(setup), T0)
        w.write(MavCodec(1, 1).encode(setup), T0)
        w.write(signed.encode(sample_messages()[0]), T0 + 1)
    assert w.stats.withheld == 2 and w.stats.signatures_stripped == 1
    data = path.read_bytes()
    assert b"K" * 32 not in data
    (rec,) = list(read_tlog(path))
    assert rec[1].get_type() == sample_messages()[0].get_type() and not rec[1].get_signed()
