"""Serial endpoint (``serial:/dev/ttyUSB0:57600``, ``/dev/ttyACM0,115200``): pyserial opens and configures
the port, then its file descriptor is driven by the event loop (``add_reader`` / ``add_writer``, non-blocking
``os.read`` / ``os.write``) - no thread, nothing blocks the loop. POSIX only (a selector event loop).

Send policy (never blocks): bytes the device does not take at once wait in a buffer of at most
``max_tx_buffer_bytes`` (default 16 KiB, ~3 s at 57600 baud); a frame that would overflow it is dropped
whole (drop newest, counted in ``tx_dropped``), so the wire never carries a partial frame.

A read error or EOF (USB adapter unplugged, pty closed) is counted; the port is then re-opened with jittered
exponential backoff until :meth:`close`, counting each success in ``reconnects``.
"""

from __future__ import annotations

import asyncio
import contextlib
import os

import serial

from companion.errors import EndpointError
from companion.mavlink.base import (
    Address,
    Backoff,
    EndpointSpec,
    EndpointStats,
    Sink,
    SinkGuard,
    log,
    os_reason,
)

DEFAULT_TX_BUFFER_BYTES = 16 * 1024
_READ_SIZE = 4096


class SerialEndpoint:
    """A serial device; its one peer is the device path."""

    def __init__(
        self,
        spec: EndpointSpec,
        *,
        max_tx_buffer_bytes: int = DEFAULT_TX_BUFFER_BYTES,
        backoff: Backoff | None = None,
    ) -> None:
        self._spec = spec
        self._stats = EndpointStats()
        self._sink = SinkGuard(lambda d, p: None, self._stats, spec.url)
        self._max_tx = max_tx_buffer_bytes
        self._backoff = backoff or Backoff()
        self._port: serial.Serial | None = None
        self._fd = -1
        self._wbuf = bytearray()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._reopen_task: asyncio.Task[None] | None = None
        self._closing = False

    @property
    def spec(self) -> EndpointSpec:
        return self._spec

    @property
    def stats(self) -> EndpointStats:
        return self._stats

    @property
    def is_open(self) -> bool:
        return self._fd >= 0

    async def start(self, sink: Sink) -> None:
        self._sink = SinkGuard(sink, self._stats, self._spec.url)
        self._loop = asyncio.get_running_loop()
        self._closing = False
        self._open()

    def _open(self) -> None:
        spec = self._spec
        port = serial.Serial(baudrate=spec.baud, timeout=0, write_timeout=0)
        port.port = spec.device
        try:
            port.open()
        except (serial.SerialException, OSError, ValueError) as exc:
            reason = os_reason(exc)
            raise EndpointError(f"{spec.url}: cannot open serial device {spec.device}: {reason}") from exc
        self._port = port
        self._fd = port.fileno()
        os.set_blocking(self._fd, False)
        assert self._loop is not None
        self._loop.add_reader(self._fd, self._on_readable)
        if self._wbuf:
            self._loop.add_writer(self._fd, self._on_writable)

    def _on_readable(self) -> None:
        try:
            data = os.read(self._fd, _READ_SIZE)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._lost(os_reason(exc))
            return
        if not data:
            self._lost("end of file (device closed)")
            return
        self._stats.rx_datagrams += 1
        self._stats.rx_bytes += len(data)
        self._sink(data, self._spec.device)

    def _lost(self, reason: str) -> None:
        self._stats.error(f"serial device lost: {reason}")
        log.warning("%s: %s; re-opening", self._spec.url, reason)
        self._shut()
        if not self._closing and self._loop is not None:
            self._reopen_task = self._loop.create_task(self._reopen())

    def _shut(self) -> None:
        if self._fd >= 0 and self._loop is not None:
            self._loop.remove_reader(self._fd)
            self._loop.remove_writer(self._fd)
        self._fd = -1
        port, self._port = self._port, None
        if port is not None:
            with contextlib.suppress(OSError, serial.SerialException):
                port.close()

    async def _reopen(self) -> None:
        self._backoff.reset()
        while not self._closing:
            await asyncio.sleep(self._backoff.next_delay_s())
            try:
                self._open()
            except EndpointError as exc:
                self._stats.error(str(exc))
                continue
            self._stats.reconnects += 1
            log.info("%s: re-opened", self._spec.url)
            return

    def peers(self) -> list[Address]:
        return [self._spec.device]

    def send(self, data: bytes, peer: Address | None = None) -> bool:
        st = self._stats
        if self._fd < 0 or len(self._wbuf) + len(data) > self._max_tx:
            st.tx_dropped += 1
            return False
        if self._wbuf:  # already waiting for the device: keep the order
            self._wbuf += data
        else:
            try:
                n = os.write(self._fd, data)
            except (BlockingIOError, InterruptedError):
                n = 0
            except OSError as exc:
                st.tx_dropped += 1
                self._lost(os_reason(exc))
                return False
            if n < len(data):
                self._wbuf += data[n:]
                assert self._loop is not None
                self._loop.add_writer(self._fd, self._on_writable)
        st.tx_datagrams += 1
        st.tx_bytes += len(data)
        return True

    def _on_writable(self) -> None:
        try:
            n = os.write(self._fd, self._wbuf)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._lost(os_reason(exc))
            return
        del self._wbuf[:n]
        if not self._wbuf and self._loop is not None:
            self._loop.remove_writer(self._fd)

    async def close(self) -> None:
        self._closing = True
        task, self._reopen_task = self._reopen_task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._shut()
