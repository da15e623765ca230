"""Ingest micro-benchmark parts: a GLOBAL_POSITION_INT blaster and a udpin receive-path measurement.

:func:`blast` is the load generator, run in its own process: a plain blocking UDP socket sending
pre-encoded frames as fast as it can (or at ``rate_hz``). It is not the code under test.

:func:`measure_ingest` is the code under test, exactly the service's receive path: a ``udpin``
:class:`~companion.mavlink.udp.UdpInEndpoint` whose synchronous sink decodes every datagram with a per-peer
:class:`~companion.mavlink.codec.PeerCodecs` - no queue, no task hop. It reports messages decoded per wall
second *and per CPU second of the receiving process* (the one-core figure, honest on a shared machine).
"""

from __future__ import annotations

import asyncio
import multiprocessing
import socket
import time
from dataclasses import asdict, dataclass
from typing import Any

from companion.mavlink.codec import MavCodec, PeerCodecs
from companion.mavlink.dialect import mavlink
from companion.mavlink.endpoints import Address, UdpInEndpoint, parse_endpoint


def position_frames(n: int = 256, system_id: int = 1) -> list[bytes]:
    """``n`` distinct GLOBAL_POSITION_INT frames (moving position, advancing seq) from ``system_id``."""
    codec = MavCodec(system_id, 1)
    return [
        codec.encode(
            mavlink.MAVLink_global_position_int_message(
                i * 200,
                473977420 + 37 * i,
                85455940 - 11 * i,
                500_000,
                120_000,
                1500,
                -300,
                0,
                (i * 7) % 36000,
            )
        )
        for i in range(n)
    ]


def blast(
    host: str, port: int, *, duration_s: float, rate_hz: float | None = None, system_id: int = 1
) -> int:
    """Send GLOBAL_POSITION_INT datagrams to ``host:port`` for ``duration_s`` wall seconds; how many sent.

    ``rate_hz=None`` sends flat out. Send errors (ENOBUFS, ECONNREFUSED) are skipped: this is load.
    """
    frames = position_frames(256, system_id)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect((host, port))
    send = sock.send
    sent = 0
    start = time.perf_counter()
    end = start + duration_s
    try:
        while (now := time.perf_counter()) < end:
            due = sent + len(frames) if rate_hz is None else int((now - start) * rate_hz)
            while sent < due:
                try:  # noqa: SIM105 - contextlib.suppress costs a context manager per datagram
                    send(frames[sent & 0xFF])
                except OSError:
                    pass
                sent += 1
            if rate_hz is not None:
                time.sleep(0.0005)
    finally:
        sock.close()
    return sent


@dataclass(frozen=True, slots=True)
class IngestResult:
    """One measurement window of :func:`measure_ingest`."""

    window_s: float  # wall seconds measured (after warm-up)
    messages: int  # messages decoded in the window
    cpu_s: float  # CPU seconds the receiving process used in the window
    msgs_per_s: float  # messages / window_s
    msgs_per_cpu_s: float  # messages / cpu_s: the single-core ingest capacity
    datagrams_sent: int  # by all blasters over their whole run
    datagrams_received: int  # by the endpoint over the whole run
    bad_data: int
    senders: int

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


SPAWN_WAIT_S = 60.0  # wall s the senders may take to start before the window opens anyway


async def measure_ingest(
    duration_s: float = 3.0, *, warmup_s: float = 0.5, senders: int = 1, host: str = "127.0.0.1"
) -> IngestResult:
    """Blast a udpin endpoint from ``senders`` processes and measure the decode rate of this process."""
    codecs = PeerCodecs(255, 190)
    decode = codecs.decode_datagram  # as the service decodes UDP: one datagram, nothing carried over
    count = 0

    def sink(data: bytes, peer: Address) -> None:
        nonlocal count
        count += len(decode(data, peer))

    ep = UdpInEndpoint(parse_endpoint(f"udpin:{host}:0"))
    await ep.start(sink)
    assert ep.local_address is not None
    port = ep.local_address[1]
    ctx = multiprocessing.get_context("spawn")
    loop = asyncio.get_running_loop()
    total_s = warmup_s + duration_s + 0.5
    with ctx.Pool(senders) as pool:
        jobs = [
            pool.apply_async(blast, (host, port), {"duration_s": total_s, "system_id": 1 + k})
            for k in range(senders)
        ]
        # the window opens a warm-up after the first datagram, however long the senders took to spawn (a busy
        # machine takes seconds), so it never measures an idle socket
        deadline = loop.time() + SPAWN_WAIT_S
        while ep.stats.rx_datagrams == 0 and loop.time() < deadline:  # noqa: ASYNC110 - polls a counter
            await asyncio.sleep(0.01)
        await asyncio.sleep(warmup_s)
        n0, c0, t0 = count, time.process_time(), loop.time()
        await asyncio.sleep(duration_s)
        n1, c1, t1 = count, time.process_time(), loop.time()
        sent = 0
        for job in jobs:
            sent += await loop.run_in_executor(None, job.get)
    await ep.close()
    window, cpu = t1 - t0, max(c1 - c0, 1e-9)
    return IngestResult(
        window_s=window,
        messages=n1 - n0,
        cpu_s=cpu,
        msgs_per_s=(n1 - n0) / window,
        msgs_per_cpu_s=(n1 - n0) / cpu,
        datagrams_sent=sent,
        datagrams_received=ep.stats.rx_datagrams,
        bad_data=codecs.totals().bad_data,
        senders=senders,
    )
