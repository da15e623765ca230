"""The network on the positions the vehicles reported: their fixes on a 2 s grid, scored as they come.

The live service and the tlog replay feed every fix through
:meth:`companion.service.host.FlightHost.on_fix` into a :class:`FixLog`, so the live report's
``on_fixes`` and a tlog replay's score of the same run count the same network on the same grid (the
profile replay scores its sim's truth and keeps no fixes). The
truth (a sim flying in-process) is another grid of other positions - GPS noise and a grid phase apart,
which flips the steps where a link is held at the radio range, as the relays do.

The grid: every ``step_s`` of service time where each scored vehicle (the trackers and the relays) is
known, each position interpolated between that vehicle's fixes either side of it. It is built in chunks
(whenever every vehicle has reported past the next grid points, at most every ``chunk_s``) and handed to
a sink: the live host counts the connected steps there and keeps nothing (memory stays flat on a long
flight); the tlog replay keeps the grid, for its ideal. A vehicle that stops reporting holds the grid
back (its interpolation needs its next fix); the others' fixes wait for it, at most ``max_pending`` per
vehicle, the oldest given up past that (``dropped`` counts them).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from companion.core.multirelay.network import connected_series_k
from companion.service.truth_score import Truth

SCORE_STEP_S = 2.0  # the grid the reported positions are scored on (the sim truth's period)
GridSink = Callable[[np.ndarray, dict[int, np.ndarray]], None]  # (t_s (G,), {sysid: (G, 2)})


class FixLog:
    """Fixes of ``sysids`` in, grid chunks out to each of ``sinks`` (see the module docstring)."""

    def __init__(self, sysids: Sequence[int], sinks: Sequence[GridSink], *, step_s: float = SCORE_STEP_S,
                 chunk_s: float = 60.0, max_pending: int = 10_000) -> None:  # fmt: skip
        self.sysids = list(dict.fromkeys(sysids))
        self.sinks = list(sinks)
        self.step_s, self.chunk_s, self.max_pending = step_s, chunk_s, max_pending
        self.dropped = 0
        self.grid_points = 0
        # bounded: a silent vehicle's wait drops the others' oldest fixes in O(1)
        self._fix: dict[int, deque[tuple[float, float, float]]] = {
            s: deque(maxlen=max_pending) for s in self.sysids
        }
        self._next_t: float | None = None  # the next grid point, once every vehicle has reported

    def add(self, sysid: int, t_s: float, x_m: float, y_m: float) -> None:
        fixes = self._fix.get(sysid)
        if fixes is None or (fixes and t_s <= fixes[-1][0]):  # not scored; out of order (rising times)
            return
        if len(fixes) == self.max_pending:
            self.dropped += 1  # the append below gives the oldest up
        fixes.append((t_s, x_m, y_m))
        if self._next_t is None:
            if all(self._fix.values()):
                first = max(f[0][0] for f in self._fix.values())
                self._next_t = math.ceil(first / self.step_s) * self.step_s
            return
        if t_s >= self._next_t + self.chunk_s:
            self.flush()

    def flush(self) -> None:
        """Hand over every grid point each vehicle has reported up to (the end of a run: all of them)."""
        if self._next_t is None or not self.sysids:
            return
        hi = min(f[-1][0] for f in self._fix.values())
        t = np.arange(self._next_t, hi + 1e-9, self.step_s)
        if t.size == 0:
            return
        pos = {}
        for s, fixes in self._fix.items():
            a = np.asarray(fixes)
            pos[s] = np.column_stack([np.interp(t, a[:, 0], a[:, 1]), np.interp(t, a[:, 0], a[:, 2])])
            keep = int(np.searchsorted(a[:, 0], t[-1], side="right")) - 1  # the last fix at or before t[-1]
            for _ in range(keep):
                fixes.popleft()
        self._next_t = float(t[-1]) + self.step_s
        self.grid_points += t.size
        for sink in self.sinks:
            sink(t, pos)


class GridKeeper:
    """A sink that keeps the grid (the tlog replay scores it with its ideal): :meth:`truth`."""

    def __init__(self) -> None:
        self._t: list[np.ndarray] = []
        self._pos: dict[int, list[np.ndarray]] = {}

    def __call__(self, t: np.ndarray, pos: dict[int, np.ndarray]) -> None:
        self._t.append(t)
        for s, p in pos.items():
            self._pos.setdefault(s, []).append(p)

    def truth(self, roles: Mapping[int, str]) -> Truth:
        if not self._t:
            return Truth(np.zeros(0), {}, dict(roles))
        pos = {s: np.concatenate(p) for s, p in self._pos.items()}
        return Truth(np.concatenate(self._t), pos, dict(roles))


class ConnectedCounter:
    """A sink that counts the connected 2 s steps of the k-relay network on the grid (the bench's rules:
    a step counts its start, the last grid point starts none) at the range and mode ``now()`` gives when
    a chunk arrives - an RLY_RANGE_M change applies from there on, where the truth score of the report
    uses the range in force at the end."""

    def __init__(self, trackers: Sequence[int], relays: Sequence[int], now: Callable[[], tuple[float, str]],
                 step_s: float = SCORE_STEP_S) -> None:  # fmt: skip
        self.trackers, self.relays, self.now, self.step_s = list(trackers), list(relays), now, step_s
        self.steps = 0
        self.connected_steps = 0
        self._last: bool | None = None  # the newest grid point's flag: its step is not over yet
        self.t_from_s: float | None = None
        self.t_to_s: float | None = None

    def __call__(self, t: np.ndarray, pos: dict[int, np.ndarray]) -> None:
        if not self.trackers or not self.relays:
            return
        range_m, mode = self.now()
        p = np.stack([pos[s] for s in self.trackers])
        conn = connected_series_k(p, np.stack([pos[s] for s in self.relays]), range_m, mode)
        flags = [self._last] if self._last is not None else []
        flags += [bool(c) for c in conn]
        self._last = flags.pop()
        self.steps += len(flags)
        self.connected_steps += sum(flags)
        self.t_from_s = float(t[0]) if self.t_from_s is None else self.t_from_s
        self.t_to_s = float(t[-1])

    def running(self) -> dict[str, float | None]:
        """The status payload's figures so far: connected and scored seconds on the fixes (None before the
        first step; up to a chunk, a minute of service time, behind)."""
        if not self.steps:
            return {"on_fixes_connected_s": None, "on_fixes_scored_s": None}
        return {"on_fixes_connected_s": self.connected_steps * self.step_s,
                "on_fixes_scored_s": self.steps * self.step_s}  # fmt: skip

    def as_dict(self, log: FixLog) -> dict[str, float | int | None]:
        """The report's ``on_fixes`` (``connected_s`` None before two grid points)."""
        return {"connected_s": self.connected_steps * self.step_s if self.steps else None,
                "scored_steps": self.steps, "t_from_s": self.t_from_s, "t_to_s": self.t_to_s,
                "fixes_dropped": log.dropped}  # fmt: skip


def counted_fixes(trackers: Sequence[int], relays: Sequence[int],
                  now: Callable[[], tuple[float, str]]) -> tuple[FixLog, ConnectedCounter]:  # fmt: skip
    """The live host's fix log and its counter (the report's ``on_fixes``: ``counter.as_dict(log)``)."""
    counter = ConnectedCounter(trackers, relays, now)
    return FixLog([*trackers, *relays], [counter]), counter
