"""Bounded time series in preallocated arrays, for what a run records for its report.

A run can last hours, so each series has a fixed capacity: when full, every other row is dropped and
the sampling stride doubles (the series keeps covering the whole run, ever more coarsely). The storage is
one float64 array allocated and written once at construction, so the process's memory does not move as
the series fills, thins and refills (Python lists of tuples did: each refill left the heap a little
higher, seen as RSS steps in an hour-long soak).
"""

from __future__ import annotations

from collections.abc import Hashable, Iterator

import numpy as np

__all__ = ["KeyedSeries", "Series", "p50_p99_max"]


def p50_p99_max(values: np.ndarray) -> dict[str, float | None]:
    """``{"p50", "p99", "max"}`` of ``values`` (all None when empty): the report's summary of a series."""
    if values.size == 0:
        return {"p50": None, "p99": None, "max": None}
    p50, p99 = np.percentile(values, (50, 99))
    return {"p50": float(p50), "p99": float(p99), "max": float(values.max())}


class Series:
    """Rows of ``n_cols`` floats, at most ``max_samples`` of them (see the module docstring)."""

    def __init__(self, max_samples: int, n_cols: int) -> None:
        self.max_samples = max(16, int(max_samples))
        # np.full writes every page now: the memory is resident from the start, not as the series fills
        self._a = np.full((self.max_samples, n_cols), np.nan)
        self._n = 0
        self.stride = 1
        self._calls = 0

    def __len__(self) -> int:
        return self._n

    def add(self, *values: float) -> None:
        self._calls += 1
        if (self._calls - 1) % self.stride:
            return
        self._a[self._n] = values
        self._n += 1
        if self._n >= self.max_samples:
            self._thin()

    def _thin(self) -> None:
        """Keep rows 0, 2, 4, ... in place. ``a[:k] = a[::2]`` in one go would make numpy copy the source
        first (the two overlap): a temporary of half the array at every thinning, which left the heap one
        step higher each time (an hour-long soak's RSS rose at 15, 30 and 60 min). Row i <- row 2i in
        chunks [lo, 2 lo): each chunk's source lies past it and past every row written before: no overlap."""
        kept = (self._n + 1) // 2
        lo = 1
        while lo < kept:
            hi = min(2 * lo, kept)
            self._a[lo:hi] = self._a[2 * lo : 2 * hi : 2]
            lo = hi
        self._a[kept:] = np.nan
        self._n = kept
        self.stride *= 2

    @property
    def array(self) -> np.ndarray:
        """The rows so far, ``(len, n_cols)``: a view, valid until the next :meth:`add`."""
        return self._a[: self._n]


class KeyedSeries(Series):
    """``(t_s, key, x_m, y_m)`` rows; keys (vehicle ids) are stored as indices into :attr:`keys`, at most
    ``max_keys`` distinct ones (a row with one more is dropped and counted in :attr:`dropped_keys`)."""

    def __init__(self, max_samples: int, max_keys: int = 256) -> None:
        super().__init__(max_samples, 4)
        self.max_keys = max_keys
        self.keys: list[Hashable] = []
        self._index: dict[Hashable, int] = {}
        self.dropped_keys = 0

    def add_keyed(self, t_s: float, key: Hashable, x_m: float, y_m: float) -> None:
        i = self._index.get(key)
        if i is None:
            if len(self.keys) >= self.max_keys:
                self.dropped_keys += 1
                return
            i = self._index[key] = len(self.keys)
            self.keys.append(key)
        self.add(t_s, float(i), x_m, y_m)

    def times_s(self) -> np.ndarray:
        return self.array[:, 0]

    def rows(self, lo: int = 0, hi: int | None = None) -> Iterator[tuple[float, Hashable, float, float]]:
        """The rows ``lo:hi`` as ``(t_s, key, x_m, y_m)``."""
        keys = self.keys
        for t, k, x, y in self.array[lo:hi].tolist():
            yield t, keys[int(k)], x, y

    def by_key(self, lo: int = 0, hi: int | None = None) -> dict[Hashable, np.ndarray]:
        """The rows ``lo:hi`` per key: key -> ``(n, 3)`` array of ``t_s, x_m, y_m`` (in time order)."""
        a = self.array[lo:hi]
        out: dict[Hashable, np.ndarray] = {}
        for i, key in enumerate(self.keys):
            sel = a[a[:, 1] == i]
            if len(sel):
                out[key] = sel[:, (0, 2, 3)]
        return out
