"""The garbage burst of ``companion bench reliability``: random datagrams at the service during a run at x1,
and what the tlog and the kernel say about the guidance stream around it.

* :func:`burst_attack` sends the burst from another process and measures the event loop's longest stall,
  the receive path's CPU per 50 ms of wall time and the service socket's kernel receive queue;
* :func:`guidance_gaps` reads the gaps in the companion's guidance (tlog stamps);
* :func:`relay_fixes` reads whether the relay's fixes (which trigger the guidance) were read late or lost.
"""

from __future__ import annotations

import asyncio
import itertools
import os
import time
from pathlib import Path
from typing import Any

from companion.bench.reliability import GUIDANCE_TYPES, Attack

_BURST = """
import os, socket, sys, time
host, port, total, size = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
time.sleep(max(0.0, float(sys.argv[5]) - time.time()))
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sent = 0
while sent < total:
    s.sendto(os.urandom(size), (host, port))
    sent += size
"""


def burst_attack(mb: float, at_wall_s: float, datagram_bytes: int = 1400) -> Attack:
    """At ``at_wall_s`` wall seconds, another process (started at once, so that no fork happens in the
    measured window) sends ``mb`` MB of random datagrams as fast as it can; meanwhile a 5 ms ticker
    measures how late the event loop runs (its longest stall)."""

    async def attack(svc: Any, addr: tuple[str, int], stats: dict[str, Any]) -> None:
        import sys

        t0 = time.perf_counter()
        burst_at = t0 + at_wall_s
        lags: list[tuple[float, float]] = []
        proc = None
        # CPU time of the receive path per 50 ms of wall time: what the service itself spends (a stall
        # the OS scheduler adds on a busy machine does not count)
        ing = svc.ingest
        buckets: dict[int, float] = {}
        receive = ing.receive

        def timed(endpoint: Any, data: bytes, peer: Any) -> None:
            c = time.thread_time()
            receive(endpoint, data, peer)
            b = int((time.perf_counter() - t0) / 0.05)
            buckets[b] = buckets.get(b, 0.0) + time.thread_time() - c

        ing.receive = timed
        queue: list[tuple[float, int, int, float]] = []  # (wall s, kernel queue bytes, drops, thread CPU s)
        start_unix = time.time() + at_wall_s
        stats["burst_wall_unix_s"] = start_unix
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-c", _BURST, addr[0], str(addr[1]), str(int(mb * 1e6)), str(datagram_bytes),
            repr(start_unix), start_new_session=True,  # its own session: not the service's CPU share
        )  # fmt: skip
        try:
            while True:
                t = time.perf_counter()
                await asyncio.sleep(0.005)
                lags.append((t - t0, time.perf_counter() - t - 0.005))
                stats["loop_max_lag_s"] = max(lag for _, lag in lags)
                if at_wall_s - 0.1 <= t - t0 <= at_wall_s + 2.0:  # the service socket's kernel queue
                    q = udp_queue(addr[1])
                    if q is not None:
                        queue.append((t - t0 - at_wall_s, *q, time.thread_time()))
                if t >= burst_at:
                    stats.setdefault("load_average_1min", os.getloadavg()[0])  # at the burst
                    stats["loop_max_lag_burst_s"] = max(lag for tt, lag in lags if tt >= at_wall_s - 0.1)
                    before = [lag for tt, lag in lags if tt < at_wall_s]
                    stats["loop_max_lag_before_s"] = max(before, default=0.0)
        finally:
            ing.receive = receive
            first = int(at_wall_s / 0.05)
            stats["receive_cpu_max_per_50ms_burst_s"] = max(
                (v for b, v in buckets.items() if b >= first), default=0.0
            )
            stats["receive_cpu_max_per_50ms_before_s"] = max(
                (v for b, v in buckets.items() if b < first), default=0.0
            )
            if queue:
                top = max(queue, key=lambda q: q[1])
                stats["kernel_queue_max_bytes"] = top[1]
                stats["kernel_queue_max_at_s"] = top[0]
                stats["kernel_queue_empty_at_s"] = next(
                    (q[0] for q in queue if q[0] > top[0] and q[1] == 0), None
                )  # when the service had read everything the burst had queued
                stats["kernel_drops"] = queue[-1][2] - queue[0][2]
                busy = [q for q in queue if q[1] > 0]
                if len(busy) >= 2:  # while the queue was not empty: the loop thread's CPU / wall time
                    wall = max(1e-9, busy[-1][0] - busy[0][0])
                    stats["drain_cpu_share"] = (busy[-1][3] - busy[0][3]) / wall
                stats["kernel_queue"] = [[round(a, 4), b] for a, b, _, _ in queue[::4]]
            if proc is not None and proc.returncode is None:
                await asyncio.wait_for(proc.wait(), 30)

    return attack


def udp_queue(port: int) -> tuple[int, int] | None:
    """(receive queue bytes, drops) of the IPv4 UDP socket bound to local ``port``, from /proc/net/udp
    (Linux), or None."""
    try:
        text = Path("/proc/net/udp").read_text()
    except OSError:
        return None
    for line in text.splitlines()[1:]:
        f = line.split()
        if len(f) > 12 and int(f[1].rsplit(":", 1)[1], 16) == port:
            return int(f[4].split(":")[1], 16), int(f[-1])
    return None


def guidance_gaps(tlog: str, own: tuple[int, int], t_from: float, t_to: float) -> dict[str, Any]:
    """Gaps (wall s, tlog stamps) between the companion's guidance messages within [t_from, t_to] unix s."""
    from companion.mavlink.tlog import read_tlog

    ts = [
        t
        for t, m in read_tlog(tlog)
        if t_from <= t <= t_to
        and m.get_srcSystem() == own[0]
        and m.get_srcComponent() == own[1]
        and m.get_type() in GUIDANCE_TYPES
    ]
    pairs = list(itertools.pairwise(ts))
    gaps = sorted(b - a for a, b in pairs)
    if not gaps:
        return {"guidance_in_window": len(ts)}
    return {
        "guidance_in_window": len(ts),
        "gap_max_end_unix_s": max(pairs, key=lambda ab: ab[1] - ab[0])[1],  # when the longest gap ended
        "gap_median_s": gaps[len(gaps) // 2],
        "gap_max_s": gaps[-1],
        "gap_excess_s": gaps[-1] - gaps[len(gaps) // 2],
    }


def relay_fixes(tlog: str, relay: int, t_from: float, t_to: float, t_base: float) -> dict[str, Any]:
    """The relay's GLOBAL_POSITION_INTs in [t_from, t_to] unix s (tlog stamps = when the service read them):
    how late each was read against its own ``time_boot_ms`` (the offset read - boot time, minus the least
    offset of the relay's fixes before ``t_base``: queueing in the sockets and the loop, and the sim's own
    lateness), and how many of the relay's datagrams never arrived (gaps in its MAVLink sequence numbers).
    A guidance gap over the fix period with no late or lost fix is the service's; otherwise it is the
    relay's fixes."""
    from companion.mavlink.tlog import read_tlog

    base: list[float] = []
    fixes: list[tuple[float, float]] = []  # (read unix s, offset s)
    lost, last_seq, first_lost = 0, None, None
    for t, m in read_tlog(tlog):
        if m.get_srcSystem() != relay or m.get_srcComponent() != 1 or t > t_to:
            continue
        if t >= t_from:
            seq = m.get_seq()
            if last_seq is not None and (seq - last_seq) % 256 > 1:
                lost += (seq - last_seq) % 256 - 1
                first_lost = first_lost if first_lost is not None else t
            last_seq = seq
        if m.get_type() != "GLOBAL_POSITION_INT":
            continue
        off = t - int(m.time_boot_ms) / 1e3
        if t < t_base:
            base.append(off)
        if t >= t_from:
            fixes.append((t, off))
    if not base or not fixes:
        return {"relay_fixes": len(fixes)}
    floor = min(base)
    late = [off - floor for _, off in fixes]
    worst = max(range(len(late)), key=late.__getitem__)
    return {
        "relay_fixes": len(fixes),
        "relay_fix_late_max_s": late[worst],
        "relay_fix_late_max_at_s": fixes[worst][0] - t_base,  # wall s after t_base (the burst)
        "relay_fix_late_median_s": sorted(late)[len(late) // 2],
        "relay_datagrams_lost": lost,
        "relay_first_lost_at_s": None if first_lost is None else first_lost - t_base,
    }
