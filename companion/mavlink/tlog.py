"""Telemetry logs in the standard ``.tlog`` format that MAVProxy, mavlogdump and MAVExplorer read.

Each record is an 8-byte big-endian timestamp (microseconds since the Unix epoch, wall time unless the
caller passes its own) followed by one raw MAVLink frame, as it went over the wire except that signatures
are stripped and SETUP_SIGNING is never written (the signing spec: logs must not hold what a key can be
attacked from). Stamps never step back: the pending records are written in stamp order, and a record
older than one already written gets that one's stamp.
An existing file is never overwritten silently: :class:`TlogWriter` refuses it unless ``overwrite=True``
(``--force``) or ``append=True``.

Flush policy of :class:`TlogWriter`: records collect in memory and are written to the file (the OS page
cache, which survives a crash of this process) at most ``flush_interval_s`` (default 1 s) after the first
unwritten record - by a timer, so a record is on disk within the interval even if nothing else is ever
written - when ``max_buffer_bytes`` (256 KiB) are pending, and on :meth:`~TlogWriter.close`. A crash loses
at most the last interval. ``fsync=True`` also forces each flush to the device (slower; blocks the caller).
The timer is the running asyncio loop's (``call_later``) when there is one, else a daemon thread's.

:func:`read_tlog` streams a log back as ``(t_unix_s, message)``: a truncated last record (a crash mid-write)
ends the iteration cleanly, and a damaged record is skipped by rescanning for the next valid frame; both are
counted in :class:`TlogReadStats`.
"""

from __future__ import annotations

import asyncio
import os
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO

from companion.errors import InputError
from companion.mavlink.base import log, os_reason
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import MAVLinkMessage, mavlink

_STAMP = struct.Struct(">Q")
_V2, _V1 = 0xFD, 0xFE
_SIGNED = 0x01
_SIG_LEN = 13
_SETUP_SIGNING = mavlink.MAVLINK_MSG_ID_SETUP_SIGNING


def unsigned_frame(frame: bytes) -> bytes | None:
    """``frame`` as it goes in a log: a signed MAVLink 2 frame without its 13-byte signature (flag cleared,
    CRC recomputed), SETUP_SIGNING (it carries the key) None; anything else unchanged. A signed frame of
    an unknown id (its CRC cannot be recomputed) is None too."""
    if len(frame) < 12 or frame[0] != _V2:
        return frame
    mid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
    if mid == _SETUP_SIGNING:
        return None
    if not frame[2] & _SIGNED:
        return frame
    cls = mavlink.mavlink_map.get(mid)
    if cls is None:
        return None
    body = bytearray(frame[: 10 + frame[1]])
    body[2] &= ~_SIGNED & 0xFF
    crc = mavlink.x25crc(body[1:])
    crc.accumulate(struct.pack("B", cls.crc_extra))
    return bytes(body) + struct.pack("<H", crc.crc)


@dataclass(slots=True)
class TlogStats:
    records: int = 0
    bytes_written: int = 0
    flushes: int = 0
    errors: int = 0  # failed writes (disk full, ...); their records are lost and counted in dropped
    dropped: int = 0
    last_error: str = ""
    signatures_stripped: int = 0
    withheld: int = 0  # SETUP_SIGNING (the key) and signed frames of unknown ids: never logged
    clock_held: int = 0  # records stamped with the previous stamp because the clock went back


class TlogWriter:
    """Append MAVLink frames to ``path`` as a .tlog (see the module docstring for the flush policy)."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        flush_interval_s: float = 1.0,
        max_buffer_bytes: int = 256 * 1024,
        fsync: bool = False,
        append: bool = False,
        overwrite: bool = False,
        now: Callable[[], float] = time.time,
    ) -> None:
        self.path = Path(path)
        if not append and not overwrite and self.path.exists():
            raise InputError(f"{self.path}: tlog exists; not overwritten (use --force, or another name)")
        mode = "ab" if append else "wb"
        try:
            self._file: IO[bytes] | None = open(self.path, mode, buffering=0)  # noqa: SIM115
        except OSError as exc:
            raise InputError(f"{self.path}: cannot open tlog for writing: {os_reason(exc)}") from exc
        self._interval_s = flush_interval_s
        self._max_buffer = max_buffer_bytes
        self._fsync = fsync
        self._now = now
        self._records: list[tuple[int, bytes]] = []  # (stamp us, frame) not yet written
        self._buf_bytes = 0
        self._lock = threading.Lock()
        self._timer: asyncio.TimerHandle | threading.Timer | None = None
        self._last_us = 0
        self._appended_us: int | None = None  # the stamp of the last record appended
        self.stats = TlogStats()

    def write(self, frame: bytes, t_unix_s: float | None = None) -> None:
        """Log one raw frame stamped ``t_unix_s`` (default: now). Never raises once the file is open."""
        t = self._now() if t_unix_s is None else t_unix_s
        self._append(frame, max(0, int(t * 1e6)))

    def write_after_last(self, frame: bytes) -> None:
        """Log ``frame`` with the stamp of the record logged just before it (now if none): the stamp-order
        sort keeps it right after that record, ahead of later ones of that stamp (a frame about what was
        done while handling that record, :mod:`companion.service.marks`)."""
        self._append(frame, None)

    def _append(self, frame: bytes, stamp_us: int | None) -> None:
        clean = unsigned_frame(frame) if frame[:1] == b"\xfd" else frame
        with self._lock:
            if stamp_us is None:  # after the last record (under the lock: another thread may be logging)
                stamp_us = self._appended_us
                stamp_us = stamp_us if stamp_us is not None else max(0, int(self._now() * 1e6))
            if self._file is None:
                self.stats.dropped += 1
                return
            if clean is None:
                self.stats.withheld += 1
                return
            if clean is not frame:
                self.stats.signatures_stripped += 1
            self._appended_us = stamp_us
            self._records.append((stamp_us, clean))
            self._buf_bytes += 8 + len(clean)
            if self._buf_bytes >= self._max_buffer:
                self._flush_locked()
            elif self._timer is None:
                self._schedule()

    def write_message(self, msg: MAVLinkMessage, t_unix_s: float | None = None) -> None:
        """Log a message as the bytes it was received or packed as (``msg.get_msgbuf()``)."""
        self.write(bytes(msg.get_msgbuf()), t_unix_s)

    def _schedule(self) -> None:
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            timer = threading.Timer(self._interval_s, self.flush)
            timer.daemon = True
            timer.start()
            self._timer = timer
        else:
            self._timer = loop.call_later(self._interval_s, self.flush)

    def _serialize(self) -> bytes:
        """The pending records in stamp order (stable: equal stamps keep their order). Callers stamp with
        the time each frame was received or sent, and a frame received with others in one datagram is
        logged after what its processing sent: sorting keeps the true times and makes the file monotone.
        Only a record older than one already on disk gets that one's stamp (``clock_held``)."""
        self._records.sort(key=lambda r: r[0])
        out = bytearray()
        last = self._last_us
        for stamp_us, frame in self._records:
            if stamp_us < last:
                self.stats.clock_held += 1
            last = max(last, stamp_us)
            out += _STAMP.pack(last)
            out += frame
        self._last_us = last
        return bytes(out)

    def flush(self) -> None:
        """Write everything pending to the file now."""
        with self._lock:
            self._flush_locked()

    def _flush_locked(self) -> None:
        timer, self._timer = self._timer, None
        if timer is not None:
            timer.cancel()
        if not self._records or self._file is None:
            return
        data, records = self._serialize(), len(self._records)
        self._records = []
        self._buf_bytes = 0
        try:
            view = memoryview(data)
            while view:
                n = self._file.write(view)
                view = view[n or 0 :]
            if self._fsync:
                os.fsync(self._file.fileno())
        except OSError as exc:
            self.stats.errors += 1
            self.stats.dropped += records
            self.stats.last_error = os_reason(exc)
            log.error("%s: tlog write failed, %d records lost: %s", self.path, records, self.stats.last_error)
            return
        self.stats.records += records
        self.stats.bytes_written += len(data)
        self.stats.flushes += 1

    def close(self) -> None:
        """Flush and close; later writes are counted as dropped. Idempotent."""
        with self._lock:
            self._flush_locked()
            f, self._file = self._file, None
        if f is not None:
            f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


@dataclass(slots=True)
class TlogReadStats:
    records: int = 0  # messages yielded
    unknown_id: int = 0  # well-formed records of message ids the dialect does not know (skipped)
    skipped_bytes: int = 0  # bytes of damaged records passed over while rescanning
    truncated: bool = False  # the file ended inside a record (a crash mid-write)


def _frame_length(buf: bytes | bytearray, i: int) -> int:
    """Length of the frame starting at ``buf[i]`` (needs 3 bytes), 0 if no frame starts there."""
    magic = buf[i]
    if magic == _V2:
        return 12 + buf[i + 1] + (13 if buf[i + 2] & 0x01 else 0)
    if magic == _V1:
        return 8 + buf[i + 1]
    return 0


class TlogReader:
    """Iterate a .tlog as ``(t_unix_s, message)``; :attr:`stats` says what was skipped."""

    def __init__(self, path: str | os.PathLike[str], *, chunk_bytes: int = 1 << 20) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: no such tlog file")
        self._chunk = chunk_bytes
        self.stats = TlogReadStats()

    def __iter__(self) -> Iterator[tuple[float, MAVLinkMessage]]:
        codec = MavCodec(255, 190)
        st = self.stats
        buf = bytearray()
        i = 0
        try:
            f = open(self.path, "rb")  # noqa: SIM115
        except OSError as exc:
            raise InputError(f"{self.path}: cannot read tlog: {os_reason(exc)}") from exc
        with f:
            eof = False
            while True:
                if len(buf) - i < 8 + 280 + 13 and not eof:  # room for the largest record
                    del buf[:i]
                    i = 0
                    chunk = f.read(self._chunk)
                    eof = not chunk
                    buf += chunk
                if len(buf) - i < 11:
                    st.truncated = len(buf) > i
                    return
                n = _frame_length(buf, i + 8)
                if n == 0:
                    i += 1  # not a record start: rescan byte by byte
                    st.skipped_bytes += 1
                    continue
                if len(buf) - i < 8 + n:
                    if eof:
                        st.truncated = True
                        return
                    continue
                before = codec.stats.unknown_id
                codec.reset()
                msgs = codec.decode(bytes(buf[i + 8 : i + 8 + n]))
                if msgs:
                    st.records += 1
                    yield _STAMP.unpack_from(buf, i)[0] / 1e6, msgs[0]
                    i += 8 + n
                elif codec.stats.unknown_id > before:
                    st.unknown_id += 1
                    i += 8 + n
                else:
                    i += 1
                    st.skipped_bytes += 1


def read_tlog(path: str | os.PathLike[str]) -> TlogReader:
    """``for t_unix_s, msg in read_tlog("flight.tlog"): ...`` (see :class:`TlogReader`)."""
    return TlogReader(path)
