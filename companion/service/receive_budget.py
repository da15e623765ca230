"""The receive budget: how much wall time parsing strangers' garbage may take (a burst cannot starve the
planning and guidance timers).

Datagrams of whole frames back to back, and everything from an address a fleet vehicle speaks from (a
*trusted source*: its holder's (endpoint, peer)), are always parsed. Malformed datagrams from anyone else
get at most ``budget_s`` of parsing per ``window_s`` of wall time (``perf_counter``); the rest is shed
unparsed (``shed_datagrams``, ``shed_bytes``), and a datagram over ``max_bytes`` is never parsed. A
stream chunk (TCP, serial) that is not whole frames from an untrusted source is parsed in pieces of
``STREAM_PIECE_BYTES`` under the same budget; the pieces after the budget ran out are shed (the stream
parser resynchronises on the next frame).

**Per-source rate budget** (:class:`SourceRates`) on what comes over a network or a serial line; not on
in-process ``memory`` links (the companion's own parts, and the tlog replay, which feeds as fast as it can).
Every untrusted source is a token bucket of bytes of wall time: each datagram or stream chunk costs its
length + ``overhead_bytes`` (the per-datagram work does not depend on size); at most ``source_bytes_s``
a second with bursts of ``source_burst_bytes``; all the untrusted sources of *fleet* links together get
``strangers_bytes_s`` (a flood spread over many addresses; GCS and attach links are not in this pool).
Drop policy: drop newest - a datagram that finds its bucket (or the pool) empty is dropped unparsed,
counted in ``rate_limited`` / ``rate_limited_bytes``. The table holds at most ``max_sources`` sources;
a new one evicts the oldest created (``rate_sources_evicted``; it comes back with a full bucket, which
the pool still caps). Trusted sources are never limited.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Hashable
from dataclasses import dataclass

from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.framing import frame_size

#: (id(endpoint), peer address): where a message came from
Source = tuple[int, Hashable]

WINDOW_S = 0.05  # the budget's window of wall time
BUDGET_S = 0.01  # parsing garbage from strangers: at most this much per window
MAX_DATAGRAM_BYTES = 16_384  # MAVLink over UDP fits an MTU; a bigger datagram is not parsed
STREAM_PIECE_BYTES = 2_048  # an untrusted stream chunk is parsed this much at a time under the budget


@dataclass(frozen=True, slots=True)
class SourceRates:
    """The per-source rate budget (module docstring); bytes per wall second."""

    source_bytes_s: float = 128 * 1024.0  # about 1,500 single-frame datagrams a second
    source_burst_bytes: float = 256 * 1024.0
    strangers_bytes_s: float = 512 * 1024.0
    strangers_burst_bytes: float = 1024 * 1024.0
    overhead_bytes: int = 64
    max_sources: int = 1_024


def one_frame(data: bytes) -> bool:
    """Is ``data`` exactly one MAVLink frame by its header (v2 unsigned / signed, v1)? (no CRC check)"""
    return len(data) >= 8 and frame_size(data) == len(data)


def whole_frames(data: bytes) -> bool:
    """Is ``data`` whole frames back to back by their headers (what a router packs into a datagram)?"""
    i, n = 0, len(data)
    while i + 3 <= n:
        size = frame_size(data, i)
        if size is None:
            return False
        i += size
    return i == n


class ReceiveBudget:
    """See the module docstring. ``counts`` and ``warn(key, text, *args)`` are the ingest's."""

    def __init__(
        self,
        counts: Counter[str],
        warn: Callable[..., None],
        *,
        window_s: float = WINDOW_S,
        budget_s: float = BUDGET_S,
        max_bytes: int = MAX_DATAGRAM_BYTES,
    ) -> None:
        self.counts = counts
        self._warn = warn
        self.window_s = window_s
        self.budget_s = budget_s
        self.max_bytes = max_bytes
        self._t0 = 0.0  # start of the current window (perf_counter s)
        self.spent_s = 0.0  # garbage parsing charged in the current window
        # where each expected vehicle speaks from (its holder's source): never shed; one per system id
        self._trusted: dict[int, Source] = {}
        self.trusted_sources: set[Source] = set()
        #: the per-source rate budget; None = no rate limit
        self.rates: SourceRates | None = SourceRates()
        self._buckets: dict[Source, list[float]] = {}  # source -> [tokens (bytes), perf_counter s]
        self._pool = [0.0, -1.0]  # the fleet links' strangers together (filled at first use)

    def trust(self, sysid: int, source: Source) -> None:
        """``source`` is where expected vehicle ``sysid`` speaks from now (bounded: system ids are 8 bits)."""
        old = self._trusted.get(sysid)
        if old == source:
            return
        self._trusted[sysid] = source
        self.trusted_sources = set(self._trusted.values())
        if old is not None:
            self.counts["trusted_source_moved"] += 1

    def trusted(self, sysid: int) -> Source | None:
        return self._trusted.get(sysid)

    def admit(self, t_in: float, size: int) -> bool:
        """May ``size`` bytes of malformed input from an untrusted source be parsed now (``t_in``:
        perf_counter s)? No counting: the caller sheds what is refused (:meth:`shed`)."""
        if t_in - self._t0 >= self.window_s:
            self._t0, self.spent_s = t_in, 0.0
        return size <= self.max_bytes and self.spent_s < self.budget_s

    def shed(self, size: int, what: str = "datagram") -> None:
        self.counts["shed_datagrams"] += 1
        self.counts["shed_bytes"] += size
        self._warn(
            "shed_datagrams", "receive budget spent: dropped a %d-byte %s (not whole frames)", size, what
        )

    def parse_charged(
        self, codec: MavCodec, data: bytes, t_start: float, *, datagram: bool
    ) -> tuple[list[MAVLinkMessage], float]:
        """Parse admitted untrusted ``data`` (``codec.decode_datagram`` for a datagram, else the stream's
        ``codec.decode``); if it proves garbage (no message, or the codec counted bad data) the wall time
        since ``t_start`` (perf_counter s) is charged to the budget. Returns the messages and the
        perf_counter s when parsing ended."""
        bad = codec.stats.bad_data
        msgs = codec.decode_datagram(data) if datagram else codec.decode(data)
        t_done = time.perf_counter()
        if not msgs or codec.stats.bad_data != bad:
            self.spent_s += t_done - t_start
        return msgs, t_done

    def parse_stream(self, codec: MavCodec, data: bytes, t_in: float) -> list[MAVLinkMessage]:
        """Parse an untrusted stream chunk (not whole frames) ``STREAM_PIECE_BYTES`` at a time while the
        budget lasts; the rest is shed."""
        msgs: list[MAVLinkMessage] = []
        t = t_in
        for i in range(0, len(data), STREAM_PIECE_BYTES):
            piece = data[i : i + STREAM_PIECE_BYTES]
            if not self.admit(t, len(piece)):
                self.shed(len(data) - i, "stream chunk")
                break
            got, t = self.parse_charged(codec, piece, t, datagram=False)
            msgs.extend(got)
        return msgs

    # --- the per-source rate budget -----------------------------------------------------------------------
    def take(self, source: Source, t_in: float, size: int, fleet: bool) -> str:
        """Charge ``size`` bytes from untrusted ``source`` (``fleet``: on a fleet link); '' when it may be
        parsed, else why it is dropped ('source' or 'strangers', counted)."""
        r = self.rates
        if r is None:
            return ""
        cost = size + r.overhead_bytes
        b = self._buckets.get(source)
        if b is None:
            if len(self._buckets) >= r.max_sources:
                del self._buckets[next(iter(self._buckets))]  # the oldest created
                self.counts["rate_sources_evicted"] += 1
            b = self._buckets[source] = [r.source_burst_bytes, t_in]
        tokens = min(r.source_burst_bytes, b[0] + (t_in - b[1]) * r.source_bytes_s)
        b[1] = t_in
        why = "" if tokens >= cost else "source"
        pool = self._pool
        if fleet:
            if pool[1] < 0.0:
                pool[0], pool[1] = r.strangers_burst_bytes, t_in
            pool[0] = min(r.strangers_burst_bytes, pool[0] + (t_in - pool[1]) * r.strangers_bytes_s)
            pool[1] = t_in
            if not why and pool[0] < cost:
                why = "strangers"
        if why:
            b[0] = tokens
            self.counts["rate_limited"] += 1
            self.counts["rate_limited_bytes"] += size
            return why
        b[0] = tokens - cost
        if fleet:
            pool[0] -= cost
        return ""

    def sources(self) -> int:
        """Untrusted sources in the rate table now (bounded by ``rates.max_sources``)."""
        return len(self._buckets)
