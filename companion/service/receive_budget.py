"""The receive budget: how much wall time parsing strangers' garbage may take (a burst cannot starve the
planning and guidance timers).

Datagrams of whole frames back to back, and everything from an address a fleet vehicle speaks from (a
*trusted source*: its holder's (endpoint, peer)), are always parsed. Malformed datagrams from anyone else
get at most ``budget_s`` of parsing per ``window_s`` of wall time (``perf_counter``); the rest is shed
unparsed (``shed_datagrams``, ``shed_bytes``), and a datagram over ``max_bytes`` is never parsed.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Hashable

from companion.mavlink.framing import frame_size

#: (id(endpoint), peer address): where a message came from
Source = tuple[int, Hashable]

WINDOW_S = 0.05  # the budget's window of wall time
BUDGET_S = 0.01  # parsing garbage from strangers: at most this much per window
MAX_DATAGRAM_BYTES = 16_384  # MAVLink over UDP fits an MTU; a bigger datagram is not parsed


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
        """May a malformed datagram from an untrusted source be parsed now (``t_in``: perf_counter s)?"""
        if t_in - self._t0 >= self.window_s:
            self._t0, self.spent_s = t_in, 0.0
        if size <= self.max_bytes and self.spent_s < self.budget_s:
            return True
        self.counts["shed_datagrams"] += 1
        self.counts["shed_bytes"] += size
        self._warn("shed_datagrams", "receive budget spent: dropped a %d-byte datagram (not one frame)", size)
        return False

    def charge(self, spent_s: float) -> None:
        """Parsing that turned out to be garbage took ``spent_s`` of wall time."""
        self.spent_s += spent_s
